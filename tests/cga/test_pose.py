"""Poses <-> motors: round trips, raw network outputs, differentiability, the real Shop Facade labels."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import cga


def _poses(n: int, lam: float, seed: int, max_ratio: float = 10.0):
    """Random poses with |t| spread uniformly up to max_ratio * lam."""
    rng = np.random.default_rng(seed)
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    t = direction * rng.uniform(0, max_ratio * lam, size=(n, 1))
    q = rng.normal(size=(n, 4))
    return t, q / np.linalg.norm(q, axis=-1, keepdims=True)


def _same_rotation(q1, q2, atol):
    np.testing.assert_allclose(np.abs(np.sum(np.asarray(q1) * np.asarray(q2), axis=-1)), 1.0, atol=atol)


@pytest.mark.parametrize("lam", [1.0, 10.0, 200.0, 1000.0])
def test_round_trip_float64_is_exact_to_1e_9_metres(x64, lam):
    t, q = _poses(500, lam, seed=int(lam))
    position, quaternion = cga.pose_from_motor(cga.motor_from_pose(t, q, lam), lam)
    assert np.abs(np.asarray(position) - t).max() < 1e-9
    _same_rotation(quaternion, q, atol=1e-12)


@pytest.mark.parametrize("lam", [1.0, 10.0, 200.0, 1000.0])
def test_round_trip_float32_is_within_1e_4_relative(lam):
    t, q = _poses(500, lam, seed=int(lam) + 1)
    position, quaternion = cga.pose_from_motor(cga.motor_from_pose(jnp.float32(t), jnp.float32(q), lam), lam)
    assert position.dtype == jnp.float32 and quaternion.dtype == jnp.float32
    err = np.linalg.norm(np.asarray(position, np.float64) - t, axis=-1)
    assert np.all(err < 1e-4 * np.maximum(1.0, np.linalg.norm(t, axis=-1)))
    _same_rotation(quaternion, q, atol=1e-5)


def test_returned_quaternions_are_unit_with_non_negative_w(x64):
    raw = np.random.default_rng(0).normal(size=(300, 8))
    _, q = cga.pose_from_motor(raw, 10.0)
    q = np.asarray(q)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-14)
    assert np.all(q[:, 0] >= 0)


def test_motor_from_pose_gives_unit_motors_with_the_papers_structure(x64):
    t, q = _poses(50, 10.0, seed=2)
    m = cga.motor_from_pose(t, q, 10.0)
    mm = np.asarray((m @ m.reverse()).coeffs)
    np.testing.assert_allclose(mm, np.broadcast_to(np.eye(8)[0], mm.shape), atol=1e-13)
    np.testing.assert_allclose(np.asarray(m.coeffs), np.asarray((cga.translator(t, 10.0) @ cga.rotor_from_quaternion(q)).coeffs), atol=1e-15)


def test_pose_from_motor_follows_the_papers_section_4_3_with_full_products(x64):
    lam = 10.0
    t, q = _poses(20, lam, seed=3)
    raw = np.asarray(cga.motor_from_pose(t, q, lam).coeffs) + 0.1 * np.random.default_rng(33).normal(size=(20, 8))
    m = cga.Motor(raw).normalize().to_multivector()
    e4 = np.zeros(16)
    e4[4] = 1
    d = cga.down(cga.geometric_product(cga.geometric_product(m, e4), cga.reverse(m)), lam)
    r = cga.geometric_product(cga.reverse(cga.translator(d, lam).to_multivector()), m)
    np.testing.assert_allclose(np.asarray(r)[:, [7, 9, 10, 15]], 0.0, atol=1e-12)  # a pure rotor
    position, quaternion = cga.pose_from_motor(raw, lam)
    np.testing.assert_allclose(np.asarray(position), np.asarray(d), atol=1e-11)
    _same_rotation(quaternion, cga.quaternion_from_rotor(cga.Motor.from_multivector(r)), atol=1e-12)


def test_raw_outputs_are_decoded_through_their_nearest_motor(x64):
    lam = 10.0
    raw = np.random.default_rng(4).normal(size=(100, 8))
    nearest = cga.Motor(raw).normalize()
    for a, b in zip(cga.pose_from_motor(raw, lam), cga.pose_from_motor(nearest, lam)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-10)


def test_decoding_ignores_positive_scale_and_sign(x64):
    lam = 10.0
    t, q = _poses(30, lam, seed=5)
    m = np.asarray(cga.motor_from_pose(t, q, lam).coeffs)
    reference = cga.pose_from_motor(m, lam)
    for variant in (3.7 * m, -m, -0.2 * m):
        for a, b in zip(cga.pose_from_motor(variant, lam), reference):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-9)


def test_small_coefficient_noise_gives_a_nearby_pose(x64):
    lam = 10.0
    t, q = _poses(100, lam, seed=6, max_ratio=1.0)
    m = np.asarray(cga.motor_from_pose(t, q, lam).coeffs)
    noisy = m + 1e-4 * np.random.default_rng(7).normal(size=m.shape)
    position, quaternion = cga.pose_from_motor(noisy, lam)
    assert np.abs(np.asarray(position) - t).max() < 1e-2
    _same_rotation(quaternion, q, atol=1e-6)


def test_gradient_of_a_pose_mse_is_finite_including_at_the_identity():
    target_t = jnp.asarray([1.0, -2.0, 0.5])
    target_q = jnp.asarray([1.0, 0.0, 0.0, 0.0])

    def loss(coeffs):
        t, q = cga.pose_from_motor(coeffs, 10.0)
        return jnp.sum((t - target_t) ** 2) + jnp.sum((q - target_q) ** 2)

    grad = jax.jit(jax.grad(loss))
    for coeffs in (cga.Motor.identity().coeffs, cga.motor_from_pose(target_t, target_q, 10.0).coeffs,
                   jnp.asarray(np.random.default_rng(10).normal(size=8), jnp.float32)):
        g = np.asarray(grad(coeffs))
        assert np.all(np.isfinite(g)), g
    assert np.abs(np.asarray(grad(cga.Motor.identity().coeffs))).max() > 0


def test_gradient_of_a_motor_mse_through_motor_from_pose_is_finite():
    def loss(t, q):
        return jnp.sum((cga.motor_from_pose(t, q, 10.0).coeffs - cga.Motor.identity().coeffs) ** 2)

    g_t, g_q = jax.grad(loss, argnums=(0, 1))(jnp.zeros(3), jnp.asarray([1.0, 0, 0, 0]))
    assert np.all(np.isfinite(np.asarray(g_t))) and np.all(np.isfinite(np.asarray(g_q)))


@settings(max_examples=8, deadline=None)
@given(
    batch=st.sampled_from([(), (1,), (3, 1, 2), (2, 3)]),
    lam=st.sampled_from([1.0, 10.0, 200.0]),
    seed=st.integers(0, 2**16),
)
def test_batch_shapes_are_preserved_under_jit_and_vmap(batch, lam, seed):
    rng = np.random.default_rng(seed)
    t = jnp.asarray(rng.normal(size=batch + (3,)) * lam, jnp.float32)
    q = jnp.asarray(rng.normal(size=batch + (4,)), jnp.float32)
    m = jax.jit(cga.motor_from_pose)(t, q, lam)
    assert m.batch_shape == batch
    position, quaternion = jax.jit(cga.pose_from_motor)(m, lam)
    assert position.shape == batch + (3,) and quaternion.shape == batch + (4,)
    np.testing.assert_allclose(np.asarray(position), np.asarray(t), atol=1e-4 * max(1.0, 3 * lam), rtol=1e-4)
    flat_t, flat_q = t.reshape(-1, 3), q.reshape(-1, 4)
    mapped = jax.vmap(lambda a, b: cga.pose_from_motor(cga.motor_from_pose(a, b, lam), lam)[0])(flat_t, flat_q)
    np.testing.assert_allclose(np.asarray(mapped).reshape(position.shape), np.asarray(position), atol=1e-6 * max(1.0, 3 * lam), rtol=1e-6)


def test_lam_may_vary_over_the_batch(x64):
    t, q = _poses(4, 10.0, seed=11)
    lam = np.array([1.0, 10.0, 100.0, 1000.0])
    position, _ = cga.pose_from_motor(cga.motor_from_pose(t, q, lam), lam)
    np.testing.assert_allclose(np.asarray(position), t, atol=1e-9)


def _read_cambridge_labels(path):
    """Minimal reader of the official label format (3 header lines, then `image X Y Z W P Q R`)."""
    rows = [line.split() for line in path.read_text().splitlines()[3:] if line.strip()]
    values = np.array([[float(v) for v in row[1:]] for row in rows])
    return values[:, :3], values[:, 3:]


@pytest.mark.parametrize("lam", [10.0, 200.0])
def test_real_shop_facade_labels_round_trip_through_motors(x64, fixtures_dir, lam):
    scene = fixtures_dir / "cambridge_landmarks" / "ShopFacade"
    parts = [_read_cambridge_labels(scene / f"dataset_{split}.txt") for split in ("train", "test")]
    t = np.concatenate([p[0] for p in parts])
    q_world_to_camera = np.concatenate([p[1] for p in parts])
    q = q_world_to_camera * np.array([1, -1, -1, -1])  # camera-to-world: the conjugate
    assert t.shape == (334, 3)
    cga.validate_pose(t, q, lam)
    position, quaternion = cga.pose_from_motor(cga.motor_from_pose(t, q, lam), lam)
    assert np.abs(np.asarray(position) - t).max() < 1e-9
    _same_rotation(quaternion, q / np.linalg.norm(q, axis=-1, keepdims=True), atol=1e-12)
    # and in float32, as training sees them
    p32, _ = cga.pose_from_motor(cga.motor_from_pose(jnp.float32(t), jnp.float32(q), lam), lam)
    assert np.abs(np.asarray(p32, np.float64) - t).max() < 1e-4 * max(1.0, np.abs(t).max())


def test_validate_pose_accepts_good_poses():
    t, q = _poses(5, 10.0, seed=12)
    assert cga.validate_pose(t, q, 10.0) is None
    cga.validate_pose(t, 2.0 * q, np.full(5, 3.0))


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


def test_invalid_input_inside_jit_gives_nan_not_plausible_numbers():
    f = jax.jit(cga.motor_from_pose)
    assert np.all(np.isnan(np.asarray(f(jnp.ones(3), jnp.zeros(4), 10.0).coeffs)))
    assert np.all(np.isnan(np.asarray(f(jnp.ones(3), jnp.ones(4), 0.0).coeffs)))
    assert np.all(np.isnan(np.asarray(f(jnp.ones(3), jnp.ones(4), -5.0).coeffs)))
    g = jax.jit(cga.pose_from_motor)
    for out in g(jnp.zeros(8), 10.0) + g(cga.Motor.identity().coeffs, -1.0):
        assert np.all(np.isnan(np.asarray(out)))
