"""Baseline: learned homoscedastic uncertainty weighting (Kendall & Cipolla 2017) on the same backbone.

Usage: ``--config=configs/homoscedastic.py:kings`` (any key of ``configs/scenes.SCENES``; default kings).
Loss ``L_t exp(-s_t) + s_t + L_q exp(-s_q) + s_q`` with trainable s_t, s_q initialised to 0 and -3.
"""

from configs import scenes


def get_config(scene: str = "kings"):
    """Returns the homoscedastic-loss baseline config for ``scene``."""
    config = scenes.scene_config(scene or "kings")
    config.loss = "homoscedastic"
    config.model.head = "baseline"
    config.model.pretrained_weights = scenes.default.KERAS_NOTOP_WEIGHTS
    config.homoscedastic_init_s_t = 0.0
    config.homoscedastic_init_s_q = -3.0
    return config
