"""The uncertainty measurement's runs (``runs``; ``python -m experiments.uncertainty_measure``)."""
