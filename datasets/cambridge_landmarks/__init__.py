"""Cambridge Landmarks (six outdoor scenes); importing this module registers ``cambridge_landmarks``."""

from datasets.cambridge_landmarks.cambridge_landmarks_dataset_builder import Builder  # noqa: F401
