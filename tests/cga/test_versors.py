"""Rotors, translators and the quaternion / matrix conventions, pinned against SciPy."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation

import cga


def _random_quaternions(n: int, seed: int) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _scipy(q: np.ndarray) -> Rotation:
    return Rotation.from_quat(q[..., [1, 2, 3, 0]])  # ours (w, x, y, z) -> SciPy (x, y, z, w)


def _vector16(v: np.ndarray) -> np.ndarray:
    out = np.zeros(v.shape[:-1] + (16,))
    out[..., 1:4] = v
    return out


def test_rotor_sandwich_rotates_vectors_exactly_as_scipy(x64):
    q = _random_quaternions(50, 0)
    v = np.random.default_rng(1).normal(size=(50, 3))
    r = cga.rotor_from_quaternion(q).to_multivector()
    rotated = cga.geometric_product(cga.geometric_product(r, _vector16(v)), cga.reverse(r))
    np.testing.assert_allclose(np.asarray(rotated[..., 1:4]), _scipy(q).apply(v), atol=1e-12)
    np.testing.assert_allclose(np.asarray(rotated[..., 4:]), 0, atol=1e-12)


def test_rotor_of_a_quarter_turn_about_z_has_the_documented_coefficients(x64):
    half = np.pi / 4
    q = np.array([np.cos(half), 0, 0, np.sin(half)])  # +90 deg about z: e1 -> e2
    r = np.asarray(cga.rotor_from_quaternion(q).coeffs)
    np.testing.assert_allclose(r, [np.cos(half), -np.sin(half), 0, 0, 0, 0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(np.asarray(cga.rotor_from_quaternion(q).apply(np.array([1.0, 0, 0]), 5.0)), [0, 1, 0], atol=1e-12)


def test_rotor_coefficients_follow_w_minus_x_e23_plus_y_e13_minus_z_e12(x64):
    q = np.array([0.5, 0.1, -0.7, 0.3])
    q = q / np.linalg.norm(q)
    w, x, y, z = q
    np.testing.assert_allclose(np.asarray(cga.rotor_from_quaternion(q).coeffs), [w, -z, y, 0, -x, 0, 0, 0], atol=1e-15)


def test_rotor_from_quaternion_normalises_like_scipy(x64):
    q = _random_quaternions(5, 2)
    np.testing.assert_allclose(
        np.asarray(cga.rotor_from_quaternion(3.0 * q).coeffs), np.asarray(cga.rotor_from_quaternion(q).coeffs), atol=1e-15
    )


def test_quaternion_from_rotor_inverts_rotor_from_quaternion(x64):
    q = _random_quaternions(20, 3)
    np.testing.assert_allclose(np.asarray(cga.quaternion_from_rotor(cga.rotor_from_quaternion(q))), q, atol=1e-15)


def test_rotor_composition_is_scipy_composition(x64):
    q1, q2 = _random_quaternions(10, 4), _random_quaternions(10, 5)
    composed = cga.quaternion_from_rotor(cga.rotor_from_quaternion(q1) @ cga.rotor_from_quaternion(q2))
    expected = (_scipy(q1) * _scipy(q2)).as_matrix()
    np.testing.assert_allclose(np.asarray(cga.matrix_from_rotor(cga.rotor_from_quaternion(np.asarray(composed)))), expected, atol=1e-12)


def test_matrix_from_rotor_matches_scipy(x64):
    q = _random_quaternions(30, 6)
    np.testing.assert_allclose(np.asarray(cga.matrix_from_rotor(cga.rotor_from_quaternion(q))), _scipy(q).as_matrix(), atol=1e-12)


def test_rotor_from_matrix_matches_scipy_including_half_turns(x64):
    q = _random_quaternions(30, 7)
    special = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0, 0.6, 0.8, 0], [1e-9, 0, 0.6, 0.8]])
    q = np.concatenate([q, special / np.linalg.norm(special, axis=-1, keepdims=True)])
    m = _scipy(q).as_matrix()
    r = cga.rotor_from_matrix(m)
    np.testing.assert_allclose(np.asarray(cga.matrix_from_rotor(r)), m, atol=1e-12)
    got = np.asarray(cga.quaternion_from_rotor(r))
    assert np.all(got[:, 0] >= 0)
    np.testing.assert_allclose(np.abs(np.sum(got * q, axis=-1)), 1.0, atol=1e-12)


def test_quaternion_from_matrix_is_scipy_as_quat(x64):
    q = _random_quaternions(30, 8)
    m = _scipy(q).as_matrix()
    expected = _scipy(q).as_quat(canonical=True)[:, [3, 0, 1, 2]]
    got = np.asarray(cga.quaternion_from_matrix(m))
    np.testing.assert_allclose(np.abs(np.sum(got * expected, axis=-1)), 1.0, atol=1e-12)
    assert np.all(got[:, 0] >= 0)


def test_translator_has_the_papers_coefficients(x64):
    a, lam = np.array([3.0, -4.0, 12.0]), 5.0
    n = np.sqrt(lam**2 + 169.0)
    np.testing.assert_allclose(np.asarray(cga.translator(a, lam).coeffs), np.array([lam, 0, 0, 3, 0, -4, 12, 0]) / n, atol=1e-15)


def test_translator_moves_the_origin_to_up_of_its_translation(x64):
    a = np.random.default_rng(9).normal(size=(10, 3)) * 20
    t = cga.translator(a, 7.0).to_multivector()
    e4 = np.zeros(16)
    e4[4] = 1
    moved = cga.geometric_product(cga.geometric_product(t, e4), cga.reverse(t))
    np.testing.assert_allclose(np.asarray(moved), np.asarray(cga.up(a, 7.0)), atol=1e-12)


def test_rotors_fix_the_origin(x64):
    r = cga.rotor_from_quaternion(_random_quaternions(5, 10)).to_multivector()
    e4 = np.zeros(16)
    e4[4] = 1
    np.testing.assert_allclose(np.asarray(cga.geometric_product(cga.geometric_product(r, e4), cga.reverse(r))), np.broadcast_to(e4, (5, 16)), atol=1e-12)


def test_conversions_keep_float32():
    q = jnp.asarray(_random_quaternions(3, 11), jnp.float32)
    assert cga.rotor_from_quaternion(q).coeffs.dtype == jnp.float32
    assert cga.matrix_from_rotor(cga.rotor_from_quaternion(q)).dtype == jnp.float32
    assert cga.translator(jnp.ones((3, 3), jnp.float32), 10.0).coeffs.dtype == jnp.float32
