"""The ``lam`` a user's scene gets: ``experiments.lambda_analysis``' rule on its registered poses."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from configs import default
from datasets import targets
from experiments import lambda_analysis


def point_depths(frames) -> tuple[float, float]:
    """The median and 90th-percentile depth (model units) of the points the frames
    (``datasets.colmap_scene.colmap_model.Frame``) observe."""
    depths = []
    for f in frames:
        if len(f.points):
            r = Rotation.from_quat(np.r_[f.orientation[1:], f.orientation[:1]]).as_matrix()
            depths.append(((f.points - f.position) @ r)[:, 2])
    values = np.concatenate(depths) if depths else np.array([1.0])
    values = values[values > 0]
    return float(np.median(values)), float(np.percentile(values, 90))


def recommended_lam(frames, depths: tuple[float, float]) -> dict:
    """``experiments.lambda_analysis``' rule on the registered poses (centred positions, the default grid and
    tolerance), with the distortion depths ``depths`` (model units)."""
    cfg = default.get_config().lambda_analysis
    position = np.array([f.position for f in frames])
    orientation = np.array([f.orientation for f in frames])
    norm = targets.PositionNormalization.from_positions(position, "center")
    result = lambda_analysis.distortion_and_coefficients(norm.encode(position), orientation, cfg.lams, depths,
                                                         cfg.forward_axis)
    return lambda_analysis.recommend(result, cfg.tolerance)
