"""The sequence smoother and the view average of experiments.inference.localizer, on hand-made motors."""

from __future__ import annotations

import pytest

import numpy as np
from scipy.spatial.transform import Rotation

import cga
from experiments.inference import estimate


def _walk(n: int, noise: float, seed: int = 0):
    """Motors of a camera walking a gentle arc (lam 10), with noisy copies: ``(true (n, 8), noisy (n, 8))``."""
    s = np.linspace(0.0, 1.0, n)
    position = np.stack([6 * np.sin(s), 4 * s, 0.1 * np.cos(3 * s)], axis=-1)
    xyzw = Rotation.from_euler("z", 0.5 * s[:, None]).as_quat()
    quaternion = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=-1)
    rng = np.random.default_rng(seed)
    true = np.asarray(cga.motor_from_pose(position, quaternion, 10.0).coeffs)
    noisy = np.array(cga.Motor(true + noise * rng.normal(size=true.shape)).normalize().coeffs)
    noisy[::3] *= -1  # M and -M are the same pose: the smoother must not care
    return true, noisy


def _position_errors(motors, true):
    t_hat, _ = cga.pose_from_motor(motors, 10.0)
    t, _ = cga.pose_from_motor(true, 10.0)
    return np.linalg.norm(np.asarray(t_hat) - np.asarray(t), axis=-1)


@pytest.mark.slow
def test_smoothing_a_noisy_walk_brings_it_closer_to_the_truth():
    true, noisy = _walk(60, 0.01)
    smoothed = estimate.smooth(noisy, 5)
    assert smoothed.shape == noisy.shape
    assert np.median(_position_errors(smoothed, true)) < 0.7 * np.median(_position_errors(noisy, true))


@pytest.mark.slow
def test_a_window_of_one_or_a_constant_walk_is_left_as_it_is():
    _, noisy = _walk(10, 0.01)
    np.testing.assert_array_equal(estimate.smooth(noisy, 1), noisy)
    constant = np.tile(noisy[4], (7, 1))
    np.testing.assert_allclose(np.abs(estimate.smooth(constant, 5)), np.abs(constant), atol=1e-6)


@pytest.mark.slow
def test_the_window_is_centred_and_truncated_at_the_ends():
    _, noisy = _walk(9, 0.05, seed=3)
    smoothed = estimate.smooth(noisy, 3)
    np.testing.assert_allclose(smoothed[4], np.asarray(cga.mean(noisy[3:6]).coeffs), atol=1e-6)
    np.testing.assert_allclose(smoothed[0], np.asarray(cga.mean(noisy[0:2]).coeffs), atol=1e-6)
    np.testing.assert_allclose(smoothed[-1], np.asarray(cga.mean(noisy[-2:]).coeffs), atol=1e-6)


@pytest.mark.slow
def test_views_are_averaged_per_image():
    _, noisy = _walk(8, 0.02)
    views = np.stack([noisy[:4], noisy[4:]])  # two "views" of four images
    averaged, sigmas = estimate.combine([views], lam=10.0, scale=1.0)  # one run, two views
    assert set(sigmas) == {"tta"}
    for k in range(4):
        np.testing.assert_allclose(averaged[k], np.asarray(cga.mean(views[:, k]).coeffs), atol=1e-6)
