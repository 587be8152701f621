"""Config of the refinement tests: the tiny network (``tiny_config``) on ``synthetic_scene/courtyard_small``
(every 6th frame of the rendered courtyard), validation on one walk, and a refinement that searches a
quarter of the small map (so that a barely trained network's prior still finds its place: the tests are
of the refinement, not of the prior). Also works as ``--config=tests/experiments/refine_config.py``.
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import tiny_config  # noqa: E402


def get_config():
    config = tiny_config.get_config()
    config.dataset = "synthetic_scene/courtyard_small"
    config.validation_mode = "sequences"
    config.validation_sequences = ("train_01",)
    config.num_epochs = 1
    config.num_train_steps = 6
    config.refinement.frames = 60  # a quarter of the map
    config.refinement.max_shift_fraction = 2.0
    config.refinement.max_turn_deg = 180.0
    return config
