"""Config of the experiments tests: a width-0.1 Inception v3 at 75x75 on ``tiny_pose_scene``.

Importing this file registers the ``tiny_pose_scene`` builder, so it also works as
``--config=tests/experiments/tiny_config.py`` for ``python -m experiments.train`` in subprocesses.
Set ``--config.data_dir`` and ``--config.compilation_cache_dir`` per test session.
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import tiny_pose_scene  # noqa: E402,F401  (registers the builder)

from configs import default  # noqa: E402


def get_config():
    """12 steps: 36 training frames (after a 25 % validation split) / batch 8 = 4 steps x 3 epochs."""
    config = default.get_config()
    config.dataset = "tiny_pose_scene"
    config.lam = 10.0
    config.position_normalization = "center"
    config.image_size = 75
    config.batch_size = 8
    config.eval_batch_size = 8
    config.num_epochs = 3
    config.num_workers = 0
    config.validation_fraction = 0.25
    config.model.width = 0.1
    config.model.head = "pooled"
    config.model.pretrained_weights = ""
    config.optimizer.learning_rate = 1e-3
    config.optimizer.decay_steps = 0
    config.optimizer.decay_rate = 0.5
    config.optimizer.staircase = False
    config.optimizer.ema_decay = 0.9  # so that resume, sharding and reports cover the parameter average
    config.checkpoint_every_steps = 2
    config.checkpoint_keep = 10
    config.log_every_steps = 1
    config.progress_bar = False
    config.disable_most_optimizations = True
    return config
