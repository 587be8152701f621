"""Baseline: Kendall and Cipolla's (CVPR 2017) geometric reprojection loss on the same backbone.

Usage: ``--config=configs/reprojection.py:<key>`` (a key of ``configs/scenes.SCENES``, or ``courtyard`` /
``room`` for the synthetic scenes; default kings), with ``--config.init_from_workdir=DIR``, a run trained
with another loss on the same scene and network: Kendall and Cipolla train this loss only after
initialising from a model trained with their learned-weights loss, since it does not converge from a
random start. The loss is the mean L1 pixel distance between the frame's visible 3D points projected with
the ground-truth and with the predicted pose (``posenet.losses``; clipping and minimum depth:
``config.reprojection_clip_px``, ``config.reprojection_min_depth``). The head stays the scene config's
(the motor head, decoded through ``cga.pose_from_motor``), so a CGA-PoseNet run is a valid start.
"""

from configs import scenes, synthetic

SYNTHETIC = {"courtyard": "synthetic_scene/courtyard", "room": "synthetic_scene/room"}


def get_config(scene: str = "kings"):
    """Returns the reprojection-loss config for ``scene``."""
    scene = scene or "kings"
    if scene in SYNTHETIC:
        config = synthetic.get_config()
        config.dataset = SYNTHETIC[scene]
    else:
        config = scenes.scene_config(scene)
    config.loss = "reprojection"
    return config
