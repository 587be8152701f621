"""Your own scene (``experiments.reconstruct``'s scene directory), with the demo's CPU recipe.

``python -m experiments.train --config=configs/own_scene.py:SCENE_DIR --workdir=runs/own``. The dataset is
``colmap_scene`` with ``manual_dir = SCENE_DIR`` and a ``data_dir`` of its model's own,
``SCENE_DIR/tfds/<fingerprint>`` (the model's fingerprint, from ``SCENE_DIR/reconstruction_report.json``;
``SCENE_DIR/tfds`` for a model made elsewhere), so that two scenes, or two reconstructions of one scene,
are never mixed; ``lam`` is the one ``experiments.lambda_analysis``' rule recommends for the scene's
registered poses, as ``reconstruct`` wrote it into the report. For a
GPU and full-size images, override ``--config.image_size=224 --config.model.width=1.0`` and the like.
"""

import json
import os

from configs import synthetic

DEFAULT_LAM = 10.0  # used when the scene directory has no report (a model made elsewhere)


def get_config(scene_dir: str = ""):
    """The demo recipe on ``colmap_scene`` at ``scene_dir`` (set later with ``--config.manual_dir`` when empty)."""
    config = synthetic.get_config()
    config.dataset = "colmap_scene"
    config.validation_fraction = 0.1
    config.lam = DEFAULT_LAM
    # The budget in steps, not epochs (a scene of 100 photos has 6 steps an epoch): the demo's 2184 steps,
    # its learning rate decaying smoothly to 0.16 of the start over them.
    config.num_train_steps = 2000
    config.num_epochs = 10_000
    config.optimizer.decay_steps = 2000
    config.optimizer.decay_rate = 0.16
    config.eval_every_epochs = 0  # evaluate the last weights (the demo's choice); no per-epoch validation
    config.checkpoint_every_steps = 500
    if scene_dir:
        config.manual_dir = scene_dir
        report = {}
        path = os.path.join(scene_dir, "reconstruction_report.json")
        if os.path.exists(path):
            with open(path) as f:
                report = json.load(f)
        fingerprint = report.get("fingerprint")
        config.data_dir = os.path.join(scene_dir, "tfds", *([fingerprint] if fingerprint else []))
        lam = report.get("lambda_analysis", {}).get("lam")
        config.lam = float(lam) if lam else DEFAULT_LAM
    return config
