"""``synthetic_scene`` TFDS builder (configs ``courtyard`` and ``room``): importing this package registers it."""

from datasets.synthetic_scene.synthetic_scene_dataset_builder import Builder

__all__ = ["Builder"]
