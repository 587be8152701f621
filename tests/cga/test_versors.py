"""Rotors, translators, quaternions and rotation matrices, pinned against SciPy, clifford and hand values."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from cga_testing import (
    assert_close,
    assert_same_rotation,
    batch_shapes,
    canonical_reference,
    clifford_sandwich,
    full_to_motor,
    jitted,
    motor_to_full,
    scipy_apply,
    scipy_quaternion,
    scipy_rotation,
    translator_reference,
    up_reference,
    vector16,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import cga

# --- rotors and quaternions ------------------------------------------------------------------------------


@batch_shapes()
def test_rotor_sandwich_rotates_vectors_as_scipy(sample, batch_shape):
    q, v = sample.quaternion(batch_shape), sample.normal(batch_shape, 3, scale=10.0)
    rotor = jitted(cga.rotor_from_quaternion)(q).coeffs
    rotated = clifford_sandwich(motor_to_full(rotor), vector16(v))  # R v R~ by clifford
    expected = vector16(scipy_apply(q, v))
    assert_close(rotated, expected, sample.dtype, scale=10.0 * np.abs(v).max())


def test_rotor_of_a_quarter_turn_about_z_is_cos_minus_sin_e12_and_turns_e1_into_e2(dtype):
    c = s = np.sqrt(0.5)
    rotor = jitted(cga.rotor_from_quaternion)(np.array([c, 0, 0, s], dtype))
    assert_close(rotor.coeffs, [c, -s, 0, 0, 0, 0, 0, 0], dtype, ulps=2)
    assert_close(jitted(cga.Motor.apply)(rotor, np.array([1.0, 0, 0], dtype), dtype.type(5.0)), [0, 1, 0], dtype, ulps=8)


def test_rotor_coefficients_are_w_minus_x_e23_plus_y_e13_minus_z_e12(dtype):
    # q = (1, 1, -1, 1) / 2: w = 1/2, x = 1/2, y = -1/2, z = 1/2 (unit), in motor order.
    rotor = jitted(cga.rotor_from_quaternion)(np.array([0.5, 0.5, -0.5, 0.5], dtype))
    assert_close(rotor.coeffs, [0.5, -0.5, -0.5, 0, -0.5, 0, 0, 0], dtype, ulps=0)


def test_rotor_from_quaternion_normalises_like_scipy(dtype):
    # q = (0, 0, 0, 4): a half turn about z, whatever its norm; SciPy normalises the same way.
    rotor = jitted(cga.rotor_from_quaternion)(np.array([0.0, 0, 0, 4.0], dtype))
    assert_close(rotor.coeffs, [0, -1, 0, 0, 0, 0, 0, 0], dtype, ulps=0)
    np.testing.assert_allclose(scipy_rotation(np.array([0.0, 0, 0, 4.0])).as_quat(), [[0, 0, 1, 0]])


@batch_shapes()
def test_quaternion_from_rotor_inverts_rotor_from_quaternion(sample, batch_shape):
    q = sample.quaternion(batch_shape)
    back = jitted(cga.quaternion_from_rotor)(jitted(cga.rotor_from_quaternion)(q))
    assert_close(back, q, sample.dtype, ulps=4)


@batch_shapes()
def test_rotor_composition_is_scipy_composition(sample, batch_shape):
    q1, q2 = sample.quaternion(batch_shape), sample.quaternion(batch_shape)
    rotor = jitted(cga.rotor_from_quaternion)
    composed = jitted(cga.quaternion_from_rotor)(rotor(q1) @ rotor(q2))
    expected = scipy_quaternion(scipy_rotation(q1) * scipy_rotation(q2), batch_shape)
    assert_same_rotation(composed, expected, sample.dtype)


@batch_shapes()
def test_matrix_from_rotor_is_scipy_as_matrix(sample, batch_shape):
    q = sample.quaternion(batch_shape)
    expected = scipy_rotation(q).as_matrix().reshape(tuple(batch_shape) + (3, 3))
    assert_close(jitted(cga.matrix_from_rotor)(jitted(cga.rotor_from_quaternion)(q)), expected, sample.dtype)


@batch_shapes()
def test_quaternion_from_matrix_is_scipys_canonical_quaternion(sample, batch_shape):
    q = sample.quaternion(batch_shape)
    rotation = scipy_rotation(q)
    m = rotation.as_matrix().reshape(tuple(batch_shape) + (3, 3)).astype(sample.dtype)
    expected = rotation.as_quat(canonical=True)[:, [3, 0, 1, 2]].reshape(tuple(batch_shape) + (4,))
    assert_close(jitted(cga.quaternion_from_matrix)(m), expected, sample.dtype, ulps=128)


def test_rotor_from_matrix_matches_scipy_including_half_turns(sample):
    special = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0, 0.6, 0.8, 0], [1e-9, 0, 0.6, 0.8]])
    q = np.concatenate([sample.quaternion((10,)), special / np.linalg.norm(special, axis=-1, keepdims=True)])
    m = scipy_rotation(q).as_matrix()
    rotor = jitted(cga.rotor_from_matrix)(m.astype(sample.dtype))
    assert np.all(np.asarray(rotor.coeffs)[:, 0] >= 0)
    assert_close(jitted(cga.matrix_from_rotor)(rotor), m, sample.dtype, ulps=128)
    got = jitted(cga.quaternion_from_rotor)(rotor)
    assert_same_rotation(got, q, sample.dtype, ulps=128)
    # The exact half turns (w == 0) take scipy's canonical sign too: the first non-zero of x, y, z positive.
    exact = scipy_rotation(q[10:15]).as_quat(canonical=True)[:, [3, 0, 1, 2]]
    assert_close(np.asarray(got)[10:15], exact, sample.dtype, ulps=128)


# --- quaternion_product ----------------------------------------------------------------------------------

UNITS = {"1": [1, 0, 0, 0], "i": [0, 1, 0, 0], "j": [0, 0, 1, 0], "k": [0, 0, 0, 1]}
HAMILTON = [  # (a, b, a b) with i^2 = j^2 = k^2 = ijk = -1
    ("i", "j", "k", 1), ("j", "k", "i", 1), ("k", "i", "j", 1),
    ("j", "i", "k", -1), ("k", "j", "i", -1), ("i", "k", "j", -1),
    ("i", "i", "1", -1), ("j", "j", "1", -1), ("k", "k", "1", -1),
    ("1", "i", "i", 1), ("k", "1", "k", 1),
]


def test_quaternion_product_of_the_units_is_hamiltons(dtype):
    a = np.array([UNITS[x] for x, _, _, _ in HAMILTON], dtype)
    b = np.array([UNITS[y] for _, y, _, _ in HAMILTON], dtype)
    expected = np.array([sign * np.array(UNITS[z]) for _, _, z, sign in HAMILTON])
    assert_close(jitted(cga.quaternion_product)(a, b), expected, dtype, ulps=0)


def test_quaternion_product_of_non_unit_quaternions_is_not_normalised(dtype):
    # (1 + 2i + 3j + 4k)(5 + 6i + 7j + 8k) = -60 + 12i + 30j + 24k, by hand.
    a, b = np.array([1.0, 2, 3, 4], dtype), np.array([5.0, 6, 7, 8], dtype)
    assert_close(jitted(cga.quaternion_product)(a, b), [-60, 12, 30, 24], dtype, ulps=0)
    assert_close(jitted(cga.quaternion_product)(b, a), [-60, 20, 14, 32], dtype, ulps=0)


@batch_shapes()
def test_quaternion_product_is_scipy_composition_up_to_sign(sample, batch_shape):
    a, b = sample.quaternion(batch_shape), sample.quaternion(batch_shape)
    expected = scipy_quaternion(scipy_rotation(a) * scipy_rotation(b), batch_shape)
    assert_same_rotation(jitted(cga.quaternion_product)(a, b), expected, sample.dtype)


@batch_shapes()
def test_quaternion_product_scales_with_its_factors(sample, batch_shape):
    # Bilinear and multiplicative in the norm: (s a)(t b) = s t (a b), |(s a)(t b)| = s t.
    a, b = sample.quaternion(batch_shape), sample.quaternion(batch_shape)
    s, t = sample.lam(batch_shape)[..., None], sample.lam(batch_shape)[..., None]
    qp = jitted(cga.quaternion_product)
    product = qp(s * a, t * b)
    assert_close(product, np.asarray(qp(a, b), np.float64) * s * t, sample.dtype, ulps=16)
    assert_close(np.linalg.norm(np.asarray(product, np.float64), axis=-1), (s * t)[..., 0], sample.dtype, ulps=16)


def test_quaternion_product_broadcasts_batch_axes(sample):
    a, b = sample.quaternion((3, 1)), sample.quaternion((1, 2))
    out = jitted(cga.quaternion_product)(a, b)
    a_b, b_b = np.broadcast_arrays(a, b)
    expected = scipy_quaternion(scipy_rotation(a_b) * scipy_rotation(b_b), (3, 2))
    assert_same_rotation(out, expected, sample.dtype)
    one = jitted(cga.quaternion_product)(a[0, 0], b)  # an unbatched factor against a batch
    assert_same_rotation(one, expected[:1], sample.dtype)


@batch_shapes()
def test_quaternion_product_is_the_rotor_product(sample, batch_shape):
    a, b = sample.quaternion(batch_shape), sample.quaternion(batch_shape)
    rotor = jitted(cga.rotor_from_quaternion)
    assert_close(
        rotor(jitted(cga.quaternion_product)(a, b)).coeffs, np.asarray((rotor(a) @ rotor(b)).coeffs, np.float64), sample.dtype
    )


# --- canonical_quaternion --------------------------------------------------------------------------------


def _bits(x) -> np.ndarray:
    x = np.asarray(x)
    return x.view(np.uint32 if x.dtype == np.float32 else np.uint64)


@batch_shapes()
def test_canonical_quaternion_is_scipys_canonical_form_and_the_same_rotation(sample, batch_shape):
    q = sample.quaternion(batch_shape)
    c = jitted(cga.canonical_quaternion)(q)
    np.testing.assert_array_equal(_bits(c), _bits(np.where(q[..., :1] < 0, -q, q)))  # w != 0 here: q or -q, bitwise
    expected = scipy_rotation(q).as_quat(canonical=True)[:, [3, 0, 1, 2]].reshape(q.shape)
    assert_close(c, expected, sample.dtype, ulps=4)
    assert_close(scipy_rotation(np.asarray(c)).as_matrix(), scipy_rotation(q).as_matrix(), sample.dtype)


TIES = [  # (q, its canonical form): w == 0 (or -0.0), the first non-zero of x, y, z made positive
    ([0.0, -1.0, 0.0, 0.0], [-0.0, 1.0, -0.0, -0.0]),
    ([0.0, 0.0, -0.6, 0.8], [-0.0, -0.0, 0.6, -0.8]),
    ([-0.0, 0.0, 0.0, -1.0], [0.0, -0.0, -0.0, 1.0]),
    ([-0.0, 0.6, -0.8, 0.0], [-0.0, 0.6, -0.8, 0.0]),  # already canonical: unchanged, -0.0 included
    ([0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0]),
]


def test_canonical_quaternion_breaks_w_zero_ties_as_scipy(dtype):
    q, expected = (np.array(x, dtype) for x in zip(*TIES))
    c = jitted(cga.canonical_quaternion)(q)
    np.testing.assert_array_equal(_bits(c), _bits(expected))
    assert_close(scipy_rotation(q).as_quat(canonical=True)[:, [3, 0, 1, 2]], expected, dtype, ulps=4)


def _quaternions(dtype):
    """Hypothesis: ``(5, 4)`` non-zero arrays whose entries are often exactly 0.0 or -0.0 (ties).

    Normal floats only: XLA:CPU compares with denormals-are-zero, so a subnormal leading component reads as
    0 there and the next component decides (this test found it with subnormals allowed).
    """
    bits = np.finfo(dtype).bits
    entry = st.one_of(st.just(0.0), st.just(-0.0), st.floats(-1e6, 1e6, width=bits, allow_subnormal=False))
    return hnp.arrays(dtype, (5, 4), elements=entry).filter(lambda q: np.all(np.any(q != 0, axis=-1)))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_canonical_quaternion_leaves_canonical_inputs_bitwise_unchanged(dtype, data):
    q = canonical_reference(data.draw(_quaternions(dtype)))  # w > 0, or w == 0 and the first non-zero > 0
    np.testing.assert_array_equal(_bits(jitted(cga.canonical_quaternion)(q)), _bits(q))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_canonical_quaternion_negates_the_other_inputs_bitwise(dtype, data):
    q = -canonical_reference(data.draw(_quaternions(dtype)))  # the first non-zero component < 0
    np.testing.assert_array_equal(_bits(jitted(cga.canonical_quaternion)(q)), _bits(-q))


def test_canonical_quaternion_is_the_same_eagerly_under_jit_and_under_vmap(sample):
    q = np.concatenate([sample.quaternion((2, 4)), np.array(TIES, sample.dtype)[None, :4, 0]])  # (3, 4, 4)
    eager = np.asarray(cga.canonical_quaternion(q))
    np.testing.assert_array_equal(_bits(eager), _bits(canonical_reference(q)))
    np.testing.assert_array_equal(_bits(jax.jit(cga.canonical_quaternion)(q)), _bits(eager))
    mapped = jax.jit(jax.vmap(jax.vmap(cga.canonical_quaternion)))(q)
    np.testing.assert_array_equal(_bits(mapped), _bits(eager))


# --- translators -----------------------------------------------------------------------------------------


def test_translator_has_the_hand_computed_coefficients(dtype):
    # a = (2, 3, 6), |a| = 7, lam = 24: sqrt(lam^2 + |a|^2) = 25.
    t = jitted(cga.translator)(np.array([2.0, 3.0, 6.0], dtype), dtype.type(24.0))
    assert_close(t.coeffs, [0.96, 0, 0, 0.08, 0, 0.12, 0.24, 0], dtype, ulps=2)


@batch_shapes()
def test_translator_is_lam_plus_t_e4_normalised(sample, batch_shape):
    lam = sample.lam()
    t = sample.position(batch_shape, lam, max_ratio=3.0)
    assert_close(jitted(cga.translator)(t, lam).coeffs, full_to_motor(translator_reference(t, lam)), sample.dtype)


@batch_shapes()
def test_translator_moves_the_origin_to_up_of_its_translation(sample, batch_shape):
    lam = sample.lam()
    t = sample.position(batch_shape, lam, max_ratio=3.0)
    moved = clifford_sandwich(motor_to_full(jitted(cga.translator)(t, lam).coeffs), vector16([0.0, 0, 0, 1]))
    assert_close(moved, vector16(up_reference(t, lam)), sample.dtype)


@batch_shapes()
def test_rotors_fix_the_origin(sample, batch_shape):
    rotor = jitted(cga.rotor_from_quaternion)(sample.quaternion(batch_shape)).coeffs
    moved = clifford_sandwich(motor_to_full(rotor), vector16([0.0, 0, 0, 1]))
    assert_close(moved, np.broadcast_to(vector16([0.0, 0, 0, 1]), moved.shape), sample.dtype)


@pytest.mark.parametrize("fn", [cga.rotor_from_quaternion, cga.quaternion_product, cga.canonical_quaternion])
def test_integer_input_gives_default_floats(fn):
    q = np.array([1, 0, 0, 0])
    out = fn(q) if fn is not cga.quaternion_product else fn(q, q)
    out = out.coeffs if isinstance(out, cga.Motor) else out
    assert np.asarray(out).dtype == np.float32
