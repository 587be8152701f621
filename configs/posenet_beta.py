"""Baseline: PoseNet's beta-weighted loss (Kendall et al. 2015) on the same backbone and settings.

Usage: ``--config=configs/posenet_beta.py:kings`` (any key of ``configs/scenes.SCENES``; default kings).
The network regresses position (3) and quaternion (4) with the "baseline" head; loss
``||t^ - t||_2 + beta ||q^ - q/|q| ||_2`` with the scene's beta (configs/scenes.py).
"""

from configs import scenes


def get_config(scene: str = "kings"):
    """Returns the PoseNet-beta baseline config for ``scene``."""
    config = scenes.scene_config(scene or "kings")
    config.loss = "posenet_beta"
    config.model.head = "baseline"
    config.model.pretrained_weights = scenes.default.KERAS_NOTOP_WEIGHTS
    return config
