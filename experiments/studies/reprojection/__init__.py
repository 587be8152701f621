"""The reprojection loss's probe (``probe``; ``python -m experiments.reprojection_diagnosis``)."""
