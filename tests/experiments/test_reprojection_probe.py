"""The reprojection probe (experiments.studies.reprojection.probe) against the geometry of a fronto-parallel patch:
with the rotation held off by theta, the loss is lowest with the camera moved sideways by depth tan(theta)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from experiments.studies.reprojection import probe as reprojection_probe


def _patch(depth: float, frames: int = 3) -> dict:
    """Cameras at the origin, camera-to-world identity (looking along +z), each seeing a 5 x 5 grid of
    points 1 m wide at ``depth`` metres."""
    grid = np.stack(np.meshgrid(np.linspace(-0.5, 0.5, 5), np.linspace(-0.5, 0.5, 5)), -1).reshape(-1, 2)
    points = np.concatenate([grid, np.full((len(grid), 1), depth)], 1)
    return {"position": np.zeros((frames, 3)), "orientation": np.tile([1.0, 0, 0, 0], (frames, 1)),
            "points": np.tile(points, (frames, 1, 1)), "points_valid": np.ones((frames, len(points))),
            "intrinsics": np.tile([100.0, 100.0, 50.0, 50.0], (frames, 1))}


def test_held_true_rotations_leave_the_best_centre_at_the_true_one():
    frames = _patch(10.0)
    (row,) = reprojection_probe.probe(frames, [0.0], clip_px=1000.0, min_depth=0.05, steps=300)
    assert row["median_shift_m"] < 1e-3 and row["median_loss_at_true_centre_px"] == 0.0


@pytest.mark.parametrize("depth", [4.0, 10.0])
def test_a_rotation_off_by_theta_moves_the_best_centre_by_depth_tan_theta(depth):
    frames = _patch(depth)
    theta = np.deg2rad(3.0)
    rotation = np.tile(Rotation.from_rotvec([0.0, theta, 0.0]).as_quat()[[3, 0, 1, 2]], (3, 1))
    centre = reprojection_probe.best_centres(frames, rotation, clip_px=1000.0, min_depth=0.05, steps=3000)
    shift = np.linalg.norm(centre, axis=1)
    assert shift == pytest.approx(np.full(3, depth * np.tan(theta)), rel=0.05)
    at_truth = reprojection_probe.frame_losses(frames, frames["position"], rotation, 1000.0, 0.05)
    at_best = reprojection_probe.frame_losses(frames, centre, rotation, 1000.0, 0.05)
    assert np.all(at_best < 0.2 * at_truth)  # moving the camera undoes most of the rotation's pixels


def test_turn_turns_by_the_angle():
    q = reprojection_probe.turn(np.tile([1.0, 0, 0, 0], (50, 1)), 6.0, seed=1)
    angles = Rotation.from_quat(q[:, [1, 2, 3, 0]]).magnitude()
    assert np.rad2deg(angles) == pytest.approx(np.full(50, 6.0))
