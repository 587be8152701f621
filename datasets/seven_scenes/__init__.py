"""Microsoft 7-Scenes (seven indoor scenes); importing this module registers ``seven_scenes``."""

from datasets.seven_scenes.seven_scenes_dataset_builder import Builder  # noqa: F401
