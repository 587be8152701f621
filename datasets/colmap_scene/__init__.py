"""A user's own scene, reconstructed with COLMAP; importing this module registers ``colmap_scene``."""

from datasets.colmap_scene.colmap_scene_dataset_builder import Builder  # noqa: F401
