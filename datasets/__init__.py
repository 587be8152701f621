"""Pose datasets for cga-posenet: TFDS builders and the grain input pipeline.

Importing ``datasets`` registers the four builders with TFDS, so that
``tfds.builder("cambridge_landmarks/kings_college")``, ``tfds.builder("seven_scenes/chess")``,
``tfds.builder("synthetic_scene/courtyard")`` and ``tfds.builder("colmap_scene")`` (a user's own COLMAP
reconstruction, ``manual_dir`` = its scene directory) are found by name. All of them store the same features
(``datasets.features.pose_features``): raw camera-to-world poses, never motors.

The data path of a run, one job per module, in reading order: ``frames`` (the prepared dataset, its poses,
the train/validation/test selection), ``targets`` (position normalisation and motor labels for a given
``lam``), ``transforms`` (what an image becomes) and ``streams`` (the grain training and evaluation
batches).
"""

from datasets import cambridge_landmarks  # noqa: F401  (registers cambridge_landmarks)
from datasets import colmap_scene  # noqa: F401  (registers colmap_scene)
from datasets import seven_scenes  # noqa: F401  (registers seven_scenes)
from datasets import synthetic_scene  # noqa: F401  (registers synthetic_scene)
