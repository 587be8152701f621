"""The Motor pytree: group axioms, the action on points, projection, canonical sign."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

import cga

LAM = 10.0


def _random_motors(n: int, seed: int, scale: float = 20.0) -> cga.Motor:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    return cga.motor_from_pose(rng.normal(size=(n, 3)) * scale, q, LAM)


def _mmr(m: cga.Motor) -> np.ndarray:
    return np.asarray((m @ m.reverse()).coeffs)


ONE = np.eye(8)[0]


def test_motor_is_a_pytree_with_one_leaf():
    m = cga.Motor.identity((2, 3))
    leaves, treedef = jax.tree_util.tree_flatten(m)
    assert len(leaves) == 1 and leaves[0].shape == (2, 3, 8)
    assert isinstance(jax.tree_util.tree_unflatten(treedef, leaves), cga.Motor)


def test_identity_has_the_requested_batch_shape_and_dtype():
    m = cga.Motor.identity((4, 1))
    assert m.batch_shape == (4, 1) and m.coeffs.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(m.coeffs[2, 0]), ONE)
    assert cga.Motor.identity().batch_shape == ()


def test_identity_is_neutral(x64):
    m = _random_motors(5, 0)
    for composed in (cga.Motor.identity() @ m, m @ cga.Motor.identity()):
        np.testing.assert_allclose(np.asarray(composed.coeffs), np.asarray(m.coeffs), atol=1e-15)


def test_inverse_composes_to_identity_and_equals_reverse_for_motors(x64):
    m = _random_motors(5, 1)
    np.testing.assert_allclose(np.asarray((m @ m.inverse()).coeffs), np.broadcast_to(ONE, (5, 8)), atol=1e-12)
    np.testing.assert_allclose(np.asarray((m.inverse() @ m).coeffs), np.broadcast_to(ONE, (5, 8)), atol=1e-12)
    np.testing.assert_allclose(np.asarray(m.inverse().coeffs), np.asarray(m.reverse().coeffs), atol=1e-12)


def test_inverse_of_a_general_even_element(x64):
    x = cga.Motor(np.random.default_rng(2).normal(size=(5, 8)))
    np.testing.assert_allclose(np.asarray((x @ x.inverse()).coeffs), np.broadcast_to(ONE, (5, 8)), atol=1e-11)


def test_composition_is_associative(x64):
    a, b, c = _random_motors(4, 3), _random_motors(4, 4), _random_motors(4, 5)
    np.testing.assert_allclose(np.asarray(((a @ b) @ c).coeffs), np.asarray((a @ (b @ c)).coeffs), atol=1e-13)


def test_motors_are_closed_under_composition(x64):
    np.testing.assert_allclose(_mmr(_random_motors(6, 6) @ _random_motors(6, 7)), np.broadcast_to(ONE, (6, 8)), atol=1e-12)


def test_composition_is_the_full_geometric_product(x64):
    a, b = _random_motors(3, 8), _random_motors(3, 9)
    full = cga.geometric_product(a.to_multivector(), b.to_multivector())
    np.testing.assert_allclose(np.asarray((a @ b).to_multivector()), np.asarray(full), atol=1e-13)
    np.testing.assert_allclose(np.asarray(cga.Motor.from_multivector(full).coeffs), np.asarray((a @ b).coeffs), atol=1e-13)


def test_apply_of_a_composition_is_the_composition_of_applies(x64):
    a, b = _random_motors(5, 10), _random_motors(5, 11)
    x = np.random.default_rng(12).normal(size=(5, 3)) * 5
    np.testing.assert_allclose(np.asarray((a @ b).apply(x, LAM)), np.asarray(a.apply(b.apply(x, LAM), LAM)), rtol=1e-9, atol=1e-9)


def test_apply_matches_the_full_sandwich_product(x64):
    m = _random_motors(5, 13)
    x = np.random.default_rng(14).normal(size=(5, 3)) * 5
    X = m.to_multivector()
    full = cga.geometric_product(cga.geometric_product(X, cga.up(x, LAM)), cga.reverse(X))
    np.testing.assert_allclose(np.asarray(m.apply(x, LAM)), np.asarray(cga.down(full, LAM)), rtol=1e-11, atol=1e-11)


def test_apply_of_a_rotor_is_the_rotation(x64):
    q = np.random.default_rng(15).normal(size=(5, 4))
    x = np.random.default_rng(16).normal(size=(5, 3)) * 100
    got = cga.rotor_from_quaternion(q).apply(x, LAM)
    np.testing.assert_allclose(np.asarray(got), Rotation.from_quat(q[:, [1, 2, 3, 0]]).apply(x), rtol=1e-10, atol=1e-10)


def test_translator_moves_the_origin_exactly_but_distorts_far_points(x64):
    t = np.array([5.0, -2.0, 1.0])
    T = cga.translator(t, LAM)
    np.testing.assert_allclose(np.asarray(T.apply(np.zeros(3), LAM)), t, atol=1e-12)
    far = np.array([30.0, 0.0, 0.0])
    assert np.linalg.norm(np.asarray(T.apply(far, LAM)) - (far + t)) > 1.0  # the 1D-Up distortion
    big = 1e4 * LAM  # with lam >> |x|, |t| the spherical motion approaches the Euclidean one
    np.testing.assert_allclose(np.asarray(cga.translator(t, big).apply(far, big)), far + t, atol=1e-5)


def test_apply_broadcasts_points_against_motors(x64):
    m = _random_motors(3, 17)
    x = np.random.default_rng(18).normal(size=(4, 1, 3))
    out = cga.Motor(m.coeffs[None]).apply(x, LAM)
    assert out.shape == (4, 3, 3)
    np.testing.assert_allclose(np.asarray(out[2, 1]), np.asarray(cga.Motor(m.coeffs[1]).apply(x[2, 0], LAM)), atol=1e-12)


def test_normalize_returns_valid_motors_including_the_e1234_part(x64):
    raw = cga.Motor(np.random.default_rng(19).normal(size=(200, 8)))
    np.testing.assert_allclose(_mmr(raw.normalize()), np.broadcast_to(ONE, (200, 8)), atol=1e-14)


def test_normalize_is_idempotent_and_fixes_valid_motors(x64):
    m = _random_motors(10, 20)
    np.testing.assert_allclose(np.asarray(m.normalize().coeffs), np.asarray(m.coeffs), atol=1e-14)
    raw = cga.Motor(np.random.default_rng(21).normal(size=(10, 8)))
    np.testing.assert_allclose(np.asarray(raw.normalize().normalize().coeffs), np.asarray(raw.normalize().coeffs), atol=1e-14)


def test_normalize_beats_the_notebooks_scalar_normalisation(x64):
    raw = cga.Motor(np.random.default_rng(22).normal(size=(50, 8)))
    notebook = raw.coeffs / np.sqrt(_mmr(raw)[:, :1])
    ours = raw.normalize()
    # The notebook leaves <M M~>_4 non-zero; ours is on the motor manifold and at least as close.
    assert np.abs(_mmr(cga.Motor(notebook))[:, 7]).max() > 1e-2
    np.testing.assert_allclose(_mmr(ours)[:, 7], 0.0, atol=1e-14)


def _numpy_motor(p: np.ndarray) -> np.ndarray:
    """T_t R(rotvec) in NumPy (no JAX dispatch inside the optimiser loop): p = (t (3), rotvec (3))."""
    t, quat = p[:3], Rotation.from_rotvec(p[3:]).as_quat()  # (x, y, z, w)
    x, y, z, w = quat
    rotor = np.array([w, -z, y, 0, -x, 0, 0, 0])
    translator = np.array([LAM, 0, 0, t[0], 0, t[1], t[2], 0]) / np.sqrt(LAM**2 + t @ t)
    return np.einsum("i,j,ijk->k", translator, rotor, cga.EVEN_CAYLEY_TABLE.astype(np.float64))


def _brute_force_distance(x: np.ndarray, seed: int) -> float:
    """Smallest coefficient distance from x to a motor T_t R, by multi-start Powell over 6 parameters."""
    rng = np.random.default_rng(seed)
    best = np.inf
    for _ in range(8):
        start = np.concatenate([rng.normal(size=3) * LAM, rng.uniform(-np.pi, np.pi, 3) / np.sqrt(3)])
        res = minimize(
            lambda p: float(np.sum((_numpy_motor(p) - x) ** 2)),
            start,
            method="Powell",
            options={"xtol": 1e-10, "ftol": 1e-15, "maxfev": 20000},
        )
        best = min(best, np.sqrt(res.fun))
    return best


def test_normalize_is_no_farther_than_a_numerical_optimiser(x64):
    rng = np.random.default_rng(23)
    for k in range(3):
        x = rng.normal(size=8)
        ours = np.linalg.norm(np.asarray(cga.Motor(x).normalize().coeffs) - x)
        assert ours <= _brute_force_distance(x, seed=k) + 1e-7


def test_canonical_makes_the_scalar_part_non_negative(x64):
    m = _random_motors(20, 24)
    flipped = cga.Motor(-m.coeffs)
    for c in (m.canonical(), flipped.canonical()):
        assert np.all(np.asarray(c.coeffs)[:, 0] >= 0)
    np.testing.assert_allclose(np.asarray(flipped.canonical().coeffs), np.asarray(m.canonical().coeffs))


def test_canonical_breaks_ties_by_the_first_non_zero_coefficient():
    half_turn = cga.Motor(jnp.asarray([0.0, -1.0, 0, 0, 0, 0, 0, 0]))  # -e12: a half turn about z
    np.testing.assert_array_equal(np.asarray(half_turn.canonical().coeffs), [0, 1, 0, 0, 0, 0, 0, 0])


def test_canonical_sign_agrees_with_pose_from_motor_w(x64):
    m = _random_motors(20, 25)
    _, q = cga.pose_from_motor(cga.Motor(-m.coeffs).canonical(), LAM)
    back = cga.motor_from_pose(cga.pose_from_motor(m, LAM)[0], q, LAM)
    np.testing.assert_allclose(np.asarray(back.coeffs), np.asarray(cga.Motor(-m.coeffs).canonical().coeffs), atol=1e-12)


def test_methods_work_under_jit_and_vmap():
    m = _random_motors(6, 26)
    x = jnp.ones((6, 3), jnp.float32)

    @jax.jit
    def f(m, x):
        return (m @ m.inverse()).normalize().canonical().apply(x, LAM)

    np.testing.assert_allclose(np.asarray(f(m, x)), np.asarray(x), atol=1e-5)
    per_motor = jax.vmap(lambda m, x: m.apply(x, LAM))(m, x)
    np.testing.assert_allclose(np.asarray(per_motor), np.asarray(m.apply(x, LAM)), atol=1e-5)


def test_composition_rejects_non_motors():
    with pytest.raises(TypeError):
        cga.Motor.identity() @ jnp.ones(8)
