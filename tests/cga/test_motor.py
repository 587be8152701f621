"""The Motor pytree: group axioms, the action on points, the projection onto motors, the canonical sign."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from cga_testing import (
    assert_close,
    batch_shapes,
    clifford_map,
    clifford_product,
    clifford_sandwich,
    full_to_motor,
    jitted,
    motor_reference,
    motor_to_full,
    only_dtypes,
    scipy_apply,
    up_reference,
    vector16,
)

import cga

ONE = np.eye(8)[0]
compose = jitted(cga.Motor.__matmul__)
apply = jitted(cga.Motor.apply)
inverse = jitted(cga.Motor.inverse)
reverse = jitted(cga.Motor.reverse)
normalize = jitted(cga.Motor.normalize)
canonical = jitted(cga.Motor.canonical)


def _clifford_norm(coeffs) -> np.ndarray:
    """``M M~`` by clifford, in motor order (``ONE`` exactly when ``M`` is a valid motor)."""
    full = motor_to_full(coeffs)
    return full_to_motor(clifford_map(lambda m: m * ~m, full))


def _apply_reference(coeffs, x, lam) -> np.ndarray:
    """``down(M up(x) M~)`` with 1D-Up as the stereographic projection and the sandwich by clifford."""
    moved = clifford_sandwich(motor_to_full(coeffs), vector16(up_reference(x, lam)))
    lam = np.asarray(lam, np.float64)[..., None]
    return lam * moved[..., 1:4] / (1.0 + moved[..., 4:5])


# --- the pytree and the identity -------------------------------------------------------------------------


def test_motor_is_a_pytree_with_one_leaf():
    m = cga.Motor.identity((2, 3))
    leaves, treedef = jax.tree_util.tree_flatten(m)
    assert len(leaves) == 1 and leaves[0].shape == (2, 3, 8)
    assert isinstance(jax.tree_util.tree_unflatten(treedef, leaves), cga.Motor)


@batch_shapes()
def test_identity_is_one_with_the_requested_batch_shape_and_dtype(dtype, batch_shape):
    m = cga.Motor.identity(batch_shape, dtype)
    assert m.batch_shape == batch_shape
    assert_close(m.coeffs, np.broadcast_to(ONE, batch_shape + (8,)), dtype, ulps=0)


@batch_shapes()
def test_identity_is_neutral_on_both_sides(sample, batch_shape):
    m = sample.motor(batch_shape)
    one = cga.Motor.identity(batch_shape, sample.dtype)
    expected = np.asarray(m.coeffs, np.float64)
    assert_close(compose(one, m), expected, sample.dtype, ulps=0)
    assert_close(compose(m, one), expected, sample.dtype, ulps=0)


# --- composition -----------------------------------------------------------------------------------------


@batch_shapes()
def test_composition_is_the_geometric_product(sample, batch_shape):
    # On general even elements (every coefficient in play), against clifford's product.
    a, b = sample.even(batch_shape), sample.even(batch_shape)
    expected = clifford_product(motor_to_full(a), motor_to_full(b))
    np.testing.assert_array_equal(np.delete(expected, [0, 5, 6, 7, 8, 9, 10, 15], axis=-1), 0)  # even x even is even
    assert_close(compose(cga.Motor(a), cga.Motor(b)), full_to_motor(expected), sample.dtype)


@batch_shapes()
def test_composition_is_associative(sample, batch_shape):
    a, b, c = (sample.motor(batch_shape) for _ in range(3))
    left, right = compose(compose(a, b), c), compose(a, compose(b, c))
    assert_close(left, np.asarray(right.coeffs, np.float64), sample.dtype)


@batch_shapes()
def test_motors_are_closed_under_composition(sample, batch_shape):
    c = compose(sample.motor(batch_shape), sample.motor(batch_shape)).coeffs
    assert_close(_clifford_norm(c), np.broadcast_to(ONE, batch_shape + (8,)), sample.dtype)


def test_composition_broadcasts_batch_axes(sample):
    # Shapes (3, 1) and (1, 4) cut from the usual batches (so their encoding is compiled already).
    a = cga.Motor(np.asarray(sample.motor((3,)).coeffs)[:, None])
    b = cga.Motor(np.asarray(sample.motor((2, 4)).coeffs)[:1])
    expected = full_to_motor(clifford_product(motor_to_full(a.coeffs), motor_to_full(b.coeffs)))
    assert_close(compose(a, b), expected, sample.dtype)  # (3, 4, 8)


def test_composition_rejects_non_motors():
    with pytest.raises(TypeError):
        cga.Motor.identity() @ jnp.ones(8)


# --- reverse and inverse ---------------------------------------------------------------------------------


@batch_shapes()
def test_reverse_is_the_clifford_reverse(sample, batch_shape):
    x = sample.even(batch_shape)
    assert_close(reverse(cga.Motor(x)), full_to_motor(clifford_map(lambda m: ~m, motor_to_full(x))), sample.dtype, ulps=0)


@batch_shapes()
def test_inverse_composes_to_the_identity_on_both_sides_for_general_even_elements(sample, batch_shape):
    x = cga.Motor(sample.even(batch_shape))
    one = np.broadcast_to(ONE, batch_shape + (8,))
    assert_close(compose(x, inverse(x)), one, sample.dtype, ulps=256)
    assert_close(compose(inverse(x), x), one, sample.dtype, ulps=256)


@batch_shapes()
def test_inverse_of_a_motor_is_its_reverse(sample, batch_shape):
    m = sample.motor(batch_shape)
    assert_close(inverse(m), np.asarray(reverse(m).coeffs, np.float64), sample.dtype)
    assert_close(compose(m, inverse(m)), np.broadcast_to(ONE, batch_shape + (8,)), sample.dtype)


# --- the action on points --------------------------------------------------------------------------------


@batch_shapes()
def test_apply_is_down_of_the_sandwich_of_up(sample, batch_shape):
    lam = sample.lam()
    m = sample.motor(batch_shape, lam)
    x = sample.position(batch_shape, lam, max_ratio=0.5)
    expected = _apply_reference(m.coeffs, x, lam)
    assert_close(apply(m, x, lam), expected, sample.dtype, ulps=1024)


@batch_shapes()
def test_apply_of_a_composition_is_the_composition_of_applies(sample, batch_shape):
    lam = sample.lam()
    a, b = sample.motor(batch_shape, lam, max_ratio=0.5), sample.motor(batch_shape, lam, max_ratio=0.5)
    x = sample.position(batch_shape, lam, max_ratio=0.5)
    expected = np.asarray(apply(a, apply(b, x, lam), lam), np.float64)
    assert_close(apply(compose(a, b), x, lam), expected, sample.dtype, ulps=1024)


@batch_shapes()
def test_apply_of_a_rotor_is_the_scipy_rotation(sample, batch_shape):
    lam = sample.lam()
    q = sample.quaternion(batch_shape)
    x = sample.position(batch_shape, lam, max_ratio=3.0)
    rotor = jitted(cga.rotor_from_quaternion)(q)
    assert_close(apply(rotor, x, lam), scipy_apply(q, x), sample.dtype, ulps=256)


@batch_shapes()
def test_apply_of_the_identity_fixes_points(sample, batch_shape):
    lam = sample.lam()
    x = sample.position(batch_shape, lam, max_ratio=3.0)
    assert_close(apply(cga.Motor.identity(batch_shape, sample.dtype), x, lam), x, sample.dtype, ulps=16)


def test_translator_moves_the_origin_exactly_but_distorts_far_points(x64):
    lam = np.float64(10.0)
    t = np.array([5.0, -2.0, 1.0])
    T = jitted(cga.translator)(t, lam)
    assert_close(apply(T, np.zeros(3), lam), t, np.float64)
    far = np.array([30.0, 0.0, 0.0])
    assert np.linalg.norm(np.asarray(apply(T, far, lam)) - (far + t)) > 1.0  # the 1D-Up distortion
    big = np.float64(1e4 * lam)  # with lam >> |x|, |t| the spherical motion approaches the Euclidean one
    np.testing.assert_allclose(np.asarray(apply(jitted(cga.translator)(t, big), far, big)), far + t, atol=1e-5)


def test_apply_broadcasts_points_against_motors(sample):
    lam = sample.lam()
    m = sample.motor((3,), lam)
    x = sample.position((4, 1), lam, max_ratio=0.5)
    out = apply(m, x, lam)  # (4, 3, 3): every point by every motor
    expected = _apply_reference(np.broadcast_to(np.asarray(m.coeffs), (4, 3, 8)), np.broadcast_to(x, (4, 3, 3)), lam)
    assert_close(out, expected, sample.dtype, ulps=1024)


# --- normalize: the nearest valid motor ------------------------------------------------------------------


@batch_shapes()
def test_normalize_returns_valid_motors_including_the_e1234_part(sample, batch_shape):
    # M M~ = 1 in full, by clifford: the authors' M / sqrt(<M M~>_0) would leave <M M~>_4 non-zero.
    n = normalize(cga.Motor(sample.even(batch_shape)))
    assert_close(_clifford_norm(n.coeffs), np.broadcast_to(ONE, batch_shape + (8,)), sample.dtype)


@batch_shapes()
def test_normalize_is_idempotent(sample, batch_shape):
    n = normalize(cga.Motor(sample.even(batch_shape)))
    assert_close(normalize(n), np.asarray(n.coeffs, np.float64), sample.dtype, ulps=8)


@batch_shapes()
def test_normalize_fixes_valid_motors(sample, batch_shape):
    m = sample.motor(batch_shape)
    assert_close(normalize(m), np.asarray(m.coeffs, np.float64), sample.dtype, ulps=8)


def _small_poses(sample, batch_shape, size: float = 1e-2):
    """Poses of motors within about ``size`` of the identity: a small translation and a small rotation."""
    lam = sample.lam()
    q = np.concatenate([np.ones(tuple(batch_shape) + (1,)), size * sample.normal(batch_shape, 3)], axis=-1)
    return sample.position(batch_shape, lam, max_ratio=size), q, lam


@batch_shapes()
def test_normalize_is_nearer_than_random_and_neighbouring_valid_motors(sample, batch_shape):
    x = sample.even(batch_shape)
    n = np.asarray(normalize(cga.Motor(x)).coeffs, np.float64)
    ours = np.linalg.norm(n - x, axis=-1)
    # Candidates built without cga (documented T_t R, products by clifford): random valid motors, and the
    # result moved by small motors on either side (a first-order improvement would show up there).
    far = motor_reference(*sample.pose((16,) + batch_shape, max_ratio=3.0))
    small = motor_to_full(motor_reference(*_small_poses(sample, (16,) + batch_shape)))
    near_left = full_to_motor(clifford_product(motor_to_full(n), small))
    near_right = full_to_motor(clifford_product(small, motor_to_full(n)))
    slack = 64 * np.finfo(sample.dtype).eps * (1 + np.abs(x).sum(axis=-1))
    for candidates in (far, near_left, near_right):
        assert np.all(np.linalg.norm(candidates - x, axis=-1) >= ours - slack)


def test_normalize_of_a_zero_half_is_nan():
    # M = (1 + e1234)/2 has V = 0: every motor with the same U is equally near, and the output is NaN.
    x = np.array([0.5, 0, 0, 0, 0, 0, 0, 0.5], np.float32)
    assert np.all(np.isnan(np.asarray(normalize(cga.Motor(x)).coeffs)))


# --- the canonical sign ----------------------------------------------------------------------------------


@batch_shapes()
def test_canonical_is_plus_or_minus_the_motor_with_a_non_negative_scalar(sample, batch_shape):
    m = np.asarray(sample.motor(batch_shape).coeffs)
    for c in (np.asarray(canonical(cga.Motor(m)).coeffs), np.asarray(canonical(cga.Motor(-m)).coeffs)):
        assert np.all(c[..., 0] >= 0)
        np.testing.assert_array_equal(c, np.where(m[..., :1] < 0, -m, m))


def test_canonical_breaks_ties_by_the_first_non_zero_coefficient(dtype):
    tied = np.array([[0.0, -1.0, 0, 0, 0, 0, 0, 0], [0.0, 0, 0, 0.6, 0, 0, -0.8, 0]], dtype)  # -e12, 0.6 e14 - 0.8 e34
    expected = np.array([[0, 1, 0, 0, 0, 0, 0, 0], [0, 0, 0, 0.6, 0, 0, -0.8, 0]], dtype)
    np.testing.assert_array_equal(np.asarray(canonical(cga.Motor(tied)).coeffs), expected)
    np.testing.assert_array_equal(np.asarray(canonical(cga.Motor(-tied)).coeffs), np.asarray(canonical(cga.Motor(tied)).coeffs))


@batch_shapes()
def test_canonical_is_the_motor_of_the_decoded_pose(sample, batch_shape):
    # pose_from_motor returns w >= 0, and alpha = lam w / sqrt(lam^2 + |t|^2): the same sign choice.
    lam = sample.lam()
    m = sample.motor(batch_shape, lam)
    flipped = cga.Motor(-np.asarray(m.coeffs))
    position, quaternion = jitted(cga.pose_from_motor)(flipped.coeffs, lam)
    back = jitted(cga.motor_from_pose)(position, quaternion, lam)
    assert_close(back, np.asarray(canonical(flipped).coeffs, np.float64), sample.dtype, ulps=512)


# --- transformations -------------------------------------------------------------------------------------


@pytest.mark.slow
@only_dtypes(np.float32)
def test_methods_are_the_same_eagerly_under_jit_and_under_vmap(sample):
    # Eager dispatch compiles every primitive for every new shape: one short chain, float32, no batch.
    lam = sample.lam()
    m, x = sample.motor((), lam), sample.position((), lam)

    def chain(m, x):
        return (m @ m.inverse()).normalize().canonical().apply(x, lam)

    eager = np.asarray(chain(m, x), np.float64)
    assert_close(eager.astype(np.float32), x, sample.dtype, ulps=64, scale=float(lam))
    assert_close(jax.jit(chain)(m, x), eager, sample.dtype, ulps=16, scale=float(lam))
    pair = cga.Motor(np.stack([np.asarray(m.coeffs)] * 2)), np.stack([x, x])
    assert_close(jax.jit(jax.vmap(chain))(*pair), np.stack([eager, eager]), sample.dtype, ulps=16, scale=float(lam))
