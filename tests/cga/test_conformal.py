"""The 1D-Up map and its closed-form inverse, against the inverse stereographic projection."""

from __future__ import annotations

import numpy as np
from cga_testing import assert_close, batch_shapes, jitted, up_reference, vector16

import cga


def test_up_of_a_point_has_the_hand_computed_coefficients(dtype):
    # x = (1, 2, -2), lam = 4: |x|^2 = 9, 2 lam / (lam^2 + |x|^2) = 8/25, (lam^2 - |x|^2) / 25 = 7/25.
    x = np.array([1.0, 2.0, -2.0], dtype)
    expected = np.zeros(16)
    expected[1:5] = [0.32, 0.64, -0.64, 0.28]
    assert_close(jitted(cga.up)(x, dtype.type(4.0)), expected, dtype, ulps=4)


@batch_shapes()
def test_up_is_the_inverse_stereographic_projection_from_minus_e4(sample, batch_shape):
    lam = sample.lam()
    x = sample.position(batch_shape, lam, max_ratio=3.0)
    assert_close(jitted(cga.up)(x, lam), vector16(up_reference(x, lam)), sample.dtype)


@batch_shapes()
def test_up_is_a_unit_vector(sample, batch_shape):
    lam = sample.lam()
    X = np.asarray(jitted(cga.up)(sample.position(batch_shape, lam, max_ratio=10.0), lam), np.float64)
    np.testing.assert_array_equal(X[..., [0] + list(range(5, 16))], 0)
    assert_close(np.sqrt(np.sum(X**2, axis=-1)).astype(sample.dtype), np.ones(batch_shape), sample.dtype)


def test_up_sends_the_origin_to_e4_and_distance_lam_to_the_equator(dtype):
    lam = dtype.type(3.0)
    e4 = np.eye(16)[4]
    assert_close(jitted(cga.up)(np.zeros(3, dtype), lam), e4, dtype, ulps=0)
    equator = np.zeros(16)
    equator[2] = 1.0
    assert_close(jitted(cga.up)(np.array([0.0, 3.0, 0.0], dtype), lam), equator, dtype, ulps=0)


@batch_shapes()
def test_down_inverts_up(sample, batch_shape):
    lam = sample.lam()
    x = sample.position(batch_shape, lam, max_ratio=3.0)
    assert_close(jitted(cga.down)(jitted(cga.up)(x, lam), lam), x, sample.dtype, scale=3.0 * float(lam))


@batch_shapes()
def test_down_reads_the_point_of_the_sphere_it_is_given(sample, batch_shape):
    # down of the stereographic point of x is x, and down ignores every non-vector coefficient.
    lam = sample.lam()
    x = sample.position(batch_shape, lam, max_ratio=3.0)
    X = vector16(up_reference(x, lam)) + sample.multivector(batch_shape) * (1 - np.isin(np.arange(16), [1, 2, 3, 4]))
    assert_close(jitted(cga.down)(X.astype(sample.dtype), lam), x, sample.dtype, scale=3.0 * float(lam))


def test_down_of_the_pole_is_not_finite(dtype):
    pole = -np.eye(16, dtype=dtype)[4]
    assert not np.any(np.isfinite(np.asarray(jitted(cga.down)(pole, dtype.type(2.0)))))


@batch_shapes((1,), (3,), (2, 4))
def test_lam_broadcasts_over_the_batch(sample, batch_shape):
    lam = sample.lam(batch_shape)
    x = sample.position(batch_shape, lam, max_ratio=3.0)
    X = jitted(cga.up)(x, lam)
    assert_close(X, vector16(up_reference(x, lam)), sample.dtype)
    assert_close(jitted(cga.down)(X, lam), x, sample.dtype, scale=3.0 * float(lam.max()))
