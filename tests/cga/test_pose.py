"""Poses <-> motors: the documented encoding, round trips, raw network outputs, gradients, real labels."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from cga_testing import (
    assert_close,
    assert_same_rotation,
    batch_shapes,
    canonical_reference,
    clifford_map,
    clifford_product,
    clifford_sandwich,
    full_to_motor,
    jitted,
    motor_reference,
    motor_to_full,
    only_dtypes,
    translator_reference,
    vector16,
)

import cga

encode = jitted(cga.motor_from_pose)


def decode(motor, lam):
    """``cga.pose_from_motor`` (jitted), always given coefficient arrays: a Motor and an array are two pytree
    structures, and so two compilations, of the same computation (one test checks that they agree)."""
    return jitted(cga.pose_from_motor)(motor.coeffs if isinstance(motor, cga.Motor) else motor, lam)


def _canonical(q) -> np.ndarray:
    """Unit quaternions in the documented canonical sign (that of the decoded poses), in NumPy."""
    q = np.asarray(q, np.float64)
    return canonical_reference(q / np.linalg.norm(q, axis=-1, keepdims=True))


def _position_scale(pose) -> float:
    return float(np.max(np.maximum(np.asarray(pose.lam, np.float64), np.abs(pose.position).max(initial=0))))


# --- the encoding ----------------------------------------------------------------------------------------


def test_motor_of_a_quarter_turn_at_distance_lam_has_the_hand_computed_coefficients(dtype):
    # t = (0, 0, lam): T = (1 + e34)/sqrt(2); q = 90 deg about z: R = (1 - e12)/sqrt(2);
    # T R = (1 - e12 + e34 - e34 e12)/2 and e34 e12 = e1234.
    c = np.sqrt(0.5)
    lam = dtype.type(7.0)
    m = encode(np.array([0.0, 0.0, 7.0], dtype), np.array([c, 0, 0, c], dtype), lam)
    assert_close(m, [0.5, -0.5, 0, 0, 0, 0, 0.5, -0.5], dtype, ulps=4)


@batch_shapes()
def test_motor_from_pose_is_the_documented_translator_times_rotor(sample, batch_shape):
    # T_t = (lam + t e4)/sqrt(lam^2 + |t|^2), R = w - x e23 + y e13 - z e12, multiplied by clifford; the
    # quaternion is given with an arbitrary positive norm (motor_from_pose normalises it).
    pose = sample.pose(batch_shape, max_ratio=3.0)
    scaled = pose.quaternion * sample.lam(batch_shape)[..., None]
    m = encode(pose.position, scaled, pose.lam)
    assert m.batch_shape == tuple(batch_shape)
    assert_close(m, motor_reference(*pose), sample.dtype)


@only_dtypes(np.float32)
@batch_shapes((2, 4))
def test_pose_from_motor_accepts_a_motor_or_its_coefficients(sample, batch_shape):
    pose = sample.pose(batch_shape)
    m = pose.motor()
    for a, b in zip(jitted(cga.pose_from_motor)(m, pose.lam), decode(np.asarray(m.coeffs), pose.lam)):
        assert_close(a, np.asarray(b, np.float64), sample.dtype, ulps=0)


# --- the decoding ----------------------------------------------------------------------------------------


@batch_shapes()
def test_pose_round_trip(sample, batch_shape):
    pose = sample.pose(batch_shape, max_ratio=3.0)
    position, quaternion = decode(pose.motor(), pose.lam)
    assert_close(position, pose.position, sample.dtype, scale=_position_scale(pose), ulps=256)
    assert_close(quaternion, _canonical(pose.quaternion), sample.dtype, ulps=256)


@pytest.mark.parametrize("max_ratio", [1.0, 10.0])
def test_lam_may_vary_over_a_batch_of_500_poses_near_and_far(sample, max_ratio):
    # lam log-uniform over 0.5..200 m per pose, |t| up to max_ratio * lam. Far from the origin (relative to
    # lam) the 1D-Up point nears the pole and the decoding loses digits: ~ (|t| / lam)^2 ulps.
    lam = sample.lam((500,))
    pose = sample.pose((500,), lam=lam, max_ratio=max_ratio)
    m = pose.motor()
    assert_close(m, motor_reference(*pose), sample.dtype)
    position, quaternion = decode(m, lam)
    error = np.linalg.norm(np.asarray(position, np.float64) - pose.position, axis=-1)
    bound = 64 * (1 + max_ratio**2) * np.finfo(sample.dtype).eps * np.maximum(lam, np.linalg.norm(pose.position, axis=-1))
    assert np.all(error <= bound), np.max(error / bound)
    assert_close(quaternion, _canonical(pose.quaternion), sample.dtype, ulps=64 * (1 + max_ratio**2))


@batch_shapes()
def test_decoded_quaternions_are_unit_with_non_negative_w(sample, batch_shape):
    _, q = decode(sample.even(batch_shape), sample.lam())
    assert np.all(np.asarray(q)[..., 0] >= 0)
    assert_close(np.linalg.norm(np.asarray(q, np.float64), axis=-1), np.ones(batch_shape), sample.dtype, ulps=8)


@batch_shapes()
def test_pose_from_motor_follows_the_papers_section_4_3(sample, batch_shape):
    # Step 1 (the projection) is cga.Motor.normalize, tested on its own; steps 2 and 3 here by clifford:
    # D = M e4 M~, t = lam D[e1..e3] / (1 + D[e4]), R = T_t~ M a pure rotor, q read off R.
    pose = sample.pose(batch_shape, max_ratio=3.0)
    raw = np.asarray(pose.motor().coeffs) + 0.1 * sample.even(batch_shape)
    m = motor_to_full(jitted(cga.Motor.normalize)(cga.Motor(raw)).coeffs)
    lam = np.asarray(pose.lam, np.float64)
    d = clifford_sandwich(m, vector16([0.0, 0, 0, 1]))
    t = lam * d[..., 1:4] / (1 + d[..., 4:5])
    r = full_to_motor(clifford_product(clifford_map(lambda x: ~x, translator_reference(t, lam)), m))
    np.testing.assert_allclose(r[..., [3, 5, 6, 7]], 0, atol=1e3 * np.finfo(sample.dtype).eps)  # no e14 e24 e34 e1234
    q = _canonical(np.stack([r[..., 0], -r[..., 4], r[..., 2], -r[..., 1]], axis=-1))
    position, quaternion = decode(raw, pose.lam)
    # The noise may send the origin far out (near the pole), where decoding loses ~ (|t| / lam)^2 ulps.
    ulps = 256 * (1 + (np.abs(t).max() / lam) ** 2)
    assert_close(position, t, sample.dtype, ulps=ulps)
    assert_close(quaternion, q, sample.dtype, ulps=ulps)


@batch_shapes()
def test_raw_outputs_are_decoded_through_their_nearest_motor(sample, batch_shape):
    lam = sample.lam()
    raw = sample.even(batch_shape)
    nearest = jitted(cga.Motor.normalize)(cga.Motor(raw))
    expected = [np.asarray(x, np.float64) for x in decode(nearest, lam)]
    ulps = 256 * (1 + (np.abs(expected[0]).max() / lam) ** 2)  # raw outputs may send the origin far out
    for a, b in zip(decode(raw, lam), expected):
        assert_close(a, b, sample.dtype, ulps=ulps)


@batch_shapes()
def test_decoding_ignores_positive_scale_and_sign(sample, batch_shape):
    pose = sample.pose(batch_shape, max_ratio=3.0)
    m = np.asarray(pose.motor().coeffs)
    reference = [np.asarray(x, np.float64) for x in decode(m, pose.lam)]
    for factor in (3.7, -1.0, -0.2):
        for a, b in zip(decode(factor * m, pose.lam), reference):
            assert_close(a, b, sample.dtype, ulps=256)


@batch_shapes()
def test_small_coefficient_noise_gives_a_nearby_pose(sample, batch_shape):
    pose = sample.pose(batch_shape, max_ratio=1.0)
    noisy = np.asarray(pose.motor().coeffs) + 1e-3 * sample.even(batch_shape)
    position, quaternion = decode(noisy, pose.lam)
    # A coefficient change of ~1e-3 moves the pose by ~1e-3 (times lam for the position), not more.
    assert np.all(np.linalg.norm(np.asarray(position, np.float64) - pose.position, axis=-1) < 2e-2 * float(pose.lam))
    assert np.all(np.abs(np.asarray(quaternion, np.float64) - _canonical(pose.quaternion)) < 2e-2)


# --- differentiability and transformations ---------------------------------------------------------------


def _pose_loss(coeffs, target_t, target_q):
    t, q = cga.pose_from_motor(coeffs, 10.0)
    return jnp.sum((t - target_t) ** 2) + jnp.sum((q - target_q) ** 2)


@pytest.mark.slow
@only_dtypes(np.float32)  # as training sees it; a gradient compiles slowly (seconds)
def test_gradient_of_a_pose_mse_is_finite_including_at_the_identity(sample):
    target_t, target_q = jnp.asarray([1.0, -2.0, 0.5], sample.dtype), jnp.asarray([1.0, 0, 0, 0], sample.dtype)
    grad = jax.jit(jax.grad(_pose_loss))
    identity = cga.Motor.identity((), sample.dtype).coeffs
    for coeffs in (identity, encode(target_t, target_q, sample.dtype.type(10.0)).coeffs, sample.even(())):
        g = np.asarray(grad(coeffs, target_t, target_q))
        assert g.dtype == sample.dtype and np.all(np.isfinite(g)), g
    assert np.abs(np.asarray(grad(identity, target_t, target_q))).max() > 0


@only_dtypes(np.float32)
def test_gradient_of_a_motor_mse_through_motor_from_pose_is_finite(sample):
    def loss(t, q):
        return jnp.sum((cga.motor_from_pose(t, q, 10.0).coeffs - cga.Motor.identity((), t.dtype).coeffs) ** 2)

    g_t, g_q = jax.jit(jax.grad(loss, argnums=(0, 1)))(jnp.zeros(3, sample.dtype), jnp.asarray([1.0, 0, 0, 0], sample.dtype))
    assert np.all(np.isfinite(np.asarray(g_t))) and np.all(np.isfinite(np.asarray(g_q)))


_mapped_round_trip = jax.jit(
    jax.vmap(lambda t, q, lam: cga.pose_from_motor(cga.motor_from_pose(t, q, lam), lam), in_axes=(0, 0, None))
)


@only_dtypes(np.float32)
@batch_shapes((2, 4))
def test_vmap_of_the_round_trip_is_the_batched_round_trip(sample, batch_shape):
    pose = sample.pose(batch_shape, max_ratio=3.0)
    batched = decode(encode(*pose), pose.lam)
    flat_t, flat_q = pose.position.reshape(-1, 3), pose.quaternion.reshape(-1, 4)
    for a, b in zip(_mapped_round_trip(flat_t, flat_q, pose.lam), batched):
        assert_close(a.reshape(b.shape), np.asarray(b, np.float64), sample.dtype, ulps=16, scale=_position_scale(pose))


# --- real labels and validation --------------------------------------------------------------------------


def _read_cambridge_labels(path):
    """Minimal reader of the official label format (3 header lines, then `image X Y Z W P Q R`)."""
    rows = [line.split() for line in path.read_text().splitlines()[3:] if line.strip()]
    values = np.array([[float(v) for v in row[1:]] for row in rows])
    return values[:, :3], values[:, 3:]


def test_real_shop_facade_labels_round_trip_through_motors(dtype, fixtures_dir):
    scene = fixtures_dir / "cambridge_landmarks" / "ShopFacade"
    parts = [_read_cambridge_labels(scene / f"dataset_{split}.txt") for split in ("train", "test")]
    t = np.concatenate([p[0] for p in parts])
    q_world_to_camera = np.concatenate([p[1] for p in parts])
    q = q_world_to_camera * np.array([1, -1, -1, -1])  # camera-to-world: the conjugate
    assert t.shape == (334, 3)
    for lam in (10.0, 200.0):
        cga.validate_pose(t, q, lam)
        position, quaternion = decode(encode(t.astype(dtype), q.astype(dtype), dtype.type(lam)), dtype.type(lam))
        scale = max(lam, np.abs(t).max())
        assert_close(position, t, dtype, ulps=1024, scale=scale)  # float64: ~1e-12 m; float32: ~1e-4 relative
        assert_same_rotation(quaternion, _canonical(q), dtype, ulps=256)


def test_validate_pose_accepts_good_poses(sample):
    pose = sample.pose((5,))
    assert cga.validate_pose(*pose) is None
    assert cga.validate_pose(pose.position, 2.0 * pose.quaternion, np.full(5, 3.0)) is None


@pytest.mark.parametrize(
    "position, quaternion, lam, message",
    [
        (np.array([[0.0, 0, 0], [1, np.nan, 0]]), np.ones((2, 4)), 10.0, r"position\[1, 1\] = nan: expected a finite value"),
        (np.zeros((2, 3)), np.array([[1.0, 0, 0, 0], [np.inf, 0, 0, 0]]), 10.0, r"quaternion\[1, 0\] = inf"),
        (np.zeros((3, 3)), np.array([[1.0, 0, 0, 0], [1, 0, 0, 0], [0, 0, 0, 0]]), 10.0, r"quaternion\[2\] has zero norm"),
        (np.zeros(3), np.array([1.0, 0, 0, 0]), 0.0, r"lam = 0.0: expected a finite value > 0"),
        (np.zeros((2, 3)), np.ones((2, 4)), np.array([1.0, -2.0]), r"lam\[1\] = -2.0"),
        (np.zeros((2, 2)), np.ones((2, 4)), 1.0, r"position: expected shape \(\*batch, 3\)"),
        (np.zeros((2, 3)), np.ones((2, 3)), 1.0, r"quaternion: expected shape \(\*batch, 4\)"),
        (np.zeros((2, 3)), np.ones((3, 4)), 1.0, "batch shapes do not broadcast"),
    ],
)
def test_validate_pose_names_the_bad_field_and_index(position, quaternion, lam, message):
    with pytest.raises(ValueError, match=message):
        cga.validate_pose(position, quaternion, lam)


def test_invalid_input_inside_jit_gives_nan_not_plausible_numbers(dtype):
    one, zero = np.ones(3, dtype), np.zeros(4, dtype)
    for t, q, lam in ((one, zero, 10.0), (one, np.ones(4, dtype), 0.0), (one, np.ones(4, dtype), -5.0)):
        assert np.all(np.isnan(np.asarray(encode(t, q, dtype.type(lam)).coeffs)))
    identity = np.eye(8, dtype=dtype)[0]
    for coeffs, lam in ((np.zeros(8, dtype), 10.0), (identity, 0.0), (identity, -1.0), (np.full(8, np.nan, dtype), 10.0)):
        for out in decode(coeffs, dtype.type(lam)):
            assert np.all(np.isnan(np.asarray(out))), (coeffs, lam)
