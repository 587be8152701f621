"""The paper's point-cloud error (Figure 8) against hand values, and eval_step's ``point_sq_error``."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import cga
from posenet.metrics import point_cloud_error
from posenet.model import PoseNet
from posenet.reprojection import camera_points
from posenet.steps import create_train_state, eval_step

RNG = np.random.default_rng(7)
Q = np.array([0.8, -0.2, 0.4, 0.4]) / np.linalg.norm([0.8, -0.2, 0.4, 0.4])
T = np.array([1.5, -0.5, 2.0])
CAMERA = np.concatenate([RNG.uniform(-2, 2, (5, 2)), RNG.uniform(2, 6, (5, 1))], axis=1)  # camera frame


_point_cloud_error = jax.jit(point_cloud_error, static_argnums=5)  # compiled once per shape: quicker than eager
_apply = jax.jit(lambda t, q, points, lam: cga.motor_from_pose(t, q, lam).apply(points, lam))


def _world(camera, t, q):
    return np.asarray(camera) @ Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix().T + t


def _error(pred_t, pred_q, t, q, camera, lam, valid=None):
    """point_cloud_error (float64) of the predicted pose's motor, for points given in the true camera frame."""
    pred = cga.motor_from_pose(jnp.asarray(pred_t), jnp.asarray(pred_q), lam).coeffs
    valid = np.ones(len(camera)) if valid is None else valid
    return float(_point_cloud_error(pred, t, q, _world(camera, t, q), valid, lam))


@pytest.mark.slow
def test_moving_the_camera_frame_points_by_the_true_motor_gives_back_the_world_points(x64):
    world = _world(CAMERA, T, Q)
    camera = camera_points(jnp.asarray(world), jnp.asarray(T), jnp.asarray(Q))
    np.testing.assert_allclose(camera, CAMERA, atol=1e-12)
    # A camera at the origin: M is a rotor, which 1D-Up rotates exactly.
    at_origin = _apply(np.zeros(3), Q, CAMERA, 10.0)
    np.testing.assert_allclose(at_origin, _world(CAMERA, np.zeros(3), Q), atol=1e-12)
    # Elsewhere the translator moves points through the sphere: the world points to rounding for a large
    # lam; the 1D-Up distortion, of order |t| |c|^2 / lam^2 (here about 3 * 50 / 100 m), for a small one.
    far = _apply(T, Q, camera, 1e7)
    np.testing.assert_allclose(far, world, atol=1e-9)
    near = _apply(T, Q, camera, 10.0)
    assert np.max(np.linalg.norm(near - world, axis=-1)) > 0.1


def test_error_is_zero_at_the_ground_truth_and_ignores_sign_and_scale_of_the_motor(x64):
    world = _world(CAMERA, T, Q)
    m = cga.motor_from_pose(T, Q, 10.0).coeffs
    for pred in (m, -m, 2.7 * m):  # -M is the same pose; raw motors are normalised first
        assert float(_point_cloud_error(pred, T, Q, world, np.ones(5), 10.0)) == pytest.approx(0.0, abs=1e-20)


@pytest.mark.parametrize("t", [np.zeros(3), T])
def test_a_pure_translation_error_d_gives_squared_norm_of_d(x64, t):
    # Every point moves by d, so the mean squared distance is |d|^2, exactly up to the 1D-Up distortion
    # (relative size about |c|^2 / lam^2 < 1e-11 at lam = 1e5).
    d = np.array([0.3, -0.4, 1.2])
    value = _error(t + d, Q, t, Q, CAMERA, 1e5)
    assert value == pytest.approx(d @ d, rel=1e-8)


def test_a_rotation_about_the_camera_centre_gives_the_chord_of_each_point(x64):
    # Camera at the origin (M a pure rotor, so no distortion at any lam); the prediction is turned by theta
    # about the camera's own z axis: each point moves along a chord 2 sin(theta / 2) sqrt(X^2 + Y^2).
    theta = np.radians(3.0)
    turn = np.array([np.cos(theta / 2), 0.0, 0.0, np.sin(theta / 2)])
    pred_q = np.asarray(cga.quaternion_product(Q, turn))
    expected = np.mean(4 * np.sin(theta / 2) ** 2 * np.sum(CAMERA[:, :2] ** 2, axis=1))
    assert _error(np.zeros(3), pred_q, np.zeros(3), Q, CAMERA, 10.0) == pytest.approx(expected, rel=1e-9)
    # With the camera elsewhere and a large lam, the same value.
    assert _error(T, pred_q, T, Q, CAMERA, 1e5) == pytest.approx(expected, rel=1e-6)


@pytest.mark.slow
def test_padding_is_ignored_and_a_frame_without_points_is_nan():
    world = np.stack([_world(CAMERA, T, Q)] * 2).astype(np.float32)
    world[0, 3:] = np.nan  # padding
    valid = np.array([[1, 1, 1, 0, 0], [0, 0, 0, 0, 0]], np.float32)
    pred = cga.motor_from_pose(np.stack([T + 0.1, T]), np.stack([Q, Q]), 10.0).coeffs.astype(jnp.float32)
    value = np.asarray(_point_cloud_error(pred, np.stack([T, T]), np.stack([Q, Q]), world, valid, 10.0))
    assert np.isfinite(value[0]) and value[0] > 0 and np.isnan(value[1])
    alone = _point_cloud_error(pred[:1], T[None], Q[None], world[:1, :3], np.ones((1, 3)), 10.0)
    np.testing.assert_allclose(value[0], alone[0], rtol=1e-6)


@pytest.mark.slow
def test_vmap_agrees_with_the_batched_error():
    t = RNG.normal(size=(4, 3)).astype(np.float32)
    q = RNG.normal(size=(4, 4)).astype(np.float32)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    world = np.stack([_world(CAMERA, t[i], q[i]) for i in range(4)]).astype(np.float32)
    pred = cga.motor_from_pose(t + 0.2, q, 10.0).coeffs
    args = (pred, t, q, world, np.ones((4, 5), np.float32))
    batched = _point_cloud_error(*args, 10.0)  # (4,)
    mapped = jax.jit(jax.vmap(lambda *a: point_cloud_error(*a, 10.0)))(
        *[jnp.asarray(a).reshape((2, 2) + a.shape[1:]) for a in args])  # (2, 2)
    np.testing.assert_allclose(mapped.reshape(-1), batched, rtol=1e-5)
    assert np.all(np.asarray(batched) > 0)


@pytest.mark.slow
def test_eval_step_reports_the_point_error_when_the_batch_has_points(make_config, random_batch, tiny_backbone):
    batch = random_batch(batch=4, size=16)
    state = create_train_state(jax.random.key(0), make_config(loss="motor_mse"), batch["image"].shape,
                               model=PoseNet(backbone=tiny_backbone(), head="pooled"))
    step = jax.jit(eval_step)
    out = step(state, batch)
    expected = point_cloud_error(out["pred_motor"], batch["target_position"], batch["orientation"], batch["points"],
                                 batch["points_valid"], 10.0)
    assert out["point_sq_error"].shape == (4,)
    np.testing.assert_allclose(out["point_sq_error"], expected, rtol=1e-5)
    without = {k: v for k, v in batch.items() if k not in ("points", "points_valid", "intrinsics")}
    assert "point_sq_error" not in step(state, without)
