"""CGA-PoseNet on the paper's `stairs` scene (lam from Table 2); see configs/scenes.py and default.py."""

from configs import scenes


def get_config():
    """Returns the paper's setup for this scene."""
    return scenes.scene_config("stairs")
