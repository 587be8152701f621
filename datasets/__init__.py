"""Pose datasets for cga-posenet: TFDS builders and the grain input pipeline.

Importing ``datasets`` registers the three builders with TFDS, so that
``tfds.builder("cambridge_landmarks/kings_college")``, ``tfds.builder("seven_scenes/chess")`` and
``tfds.builder("synthetic_scene/courtyard")`` are found by name. All of them store the same features
(``datasets.features.pose_features``): raw camera-to-world poses, never motors. The training input
pipeline (``datasets.pipeline``) turns them into motor labels for a given ``lam``.
"""

from datasets import cambridge_landmarks  # noqa: F401  (registers cambridge_landmarks)
from datasets import seven_scenes  # noqa: F401  (registers seven_scenes)
from datasets import synthetic_scene  # noqa: F401  (registers synthetic_scene)
