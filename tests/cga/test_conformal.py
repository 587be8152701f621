"""The 1D-Up map and its closed-form inverse."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

import cga


def test_up_matches_the_papers_formula(x64):
    x, lam = np.array([1.0, 2.0, -2.0]), 4.0
    sq = 9.0
    expected = np.zeros(16)
    expected[1:4] = 2 * lam * x / (lam**2 + sq)
    expected[4] = (lam**2 - sq) / (lam**2 + sq)
    np.testing.assert_allclose(np.asarray(cga.up(x, lam)), expected, atol=1e-15)


def test_up_lands_on_the_unit_sphere(x64):
    x = np.random.default_rng(0).normal(size=(100, 3)) * 50
    X = np.asarray(cga.up(x, 10.0))
    np.testing.assert_allclose(np.sum(X**2, axis=-1), 1.0, atol=1e-12)


def test_up_sends_origin_to_e4_and_radius_lam_to_the_equator(x64):
    np.testing.assert_allclose(np.asarray(cga.up(np.zeros(3), 3.0))[4], 1.0)
    np.testing.assert_allclose(np.asarray(cga.up(np.array([0.0, 3.0, 0.0]), 3.0))[4], 0.0, atol=1e-15)


def test_down_inverts_up_without_knowing_the_point(x64):
    x = np.random.default_rng(1).normal(size=(100, 3)) * 100
    np.testing.assert_allclose(np.asarray(cga.down(cga.up(x, 20.0), 20.0)), x, rtol=1e-11, atol=1e-11)


def test_lam_broadcasts_over_the_batch(x64):
    x = np.ones((4, 3))
    lam = np.array([1.0, 2.0, 3.0, 4.0])
    X = cga.up(x, lam)
    for k in range(4):
        np.testing.assert_allclose(np.asarray(X[k]), np.asarray(cga.up(x[k], lam[k])), atol=1e-15)
    np.testing.assert_allclose(np.asarray(cga.down(X, lam)), x, atol=1e-12)


def test_up_and_down_keep_float32():
    x = jnp.ones((2, 3), jnp.float32)
    assert cga.up(x, 10.0).dtype == jnp.float32
    assert cga.down(cga.up(x, 10.0), 10.0).dtype == jnp.float32
