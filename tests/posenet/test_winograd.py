"""posenet.cpu.winograd against lax.conv for every kernel shape it serves, and its Toom-Cook matrices."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from posenet.cpu import winograd


def _lax_conv(x, kernel, padding):
    """The reference: ``lax.conv`` at full precision, on the host's float64 values."""
    return np.asarray(jax.lax.conv_general_dilated(x, kernel, (1, 1), padding, precision="highest",
                                                   dimension_numbers=("NHWC", "HWIO", "NHWC")))


@pytest.mark.parametrize("hw, padding", [((7, 7), "SAME"), ((6, 9), "SAME"), ((7, 6), "VALID"), ((3, 4), "VALID")])
def test_winograd_3x3_equals_lax_conv(hw, padding):
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2, *hw, 5)).astype(np.float32)
    kernel = rng.normal(size=(3, 3, 5, 6)).astype(np.float32)
    conv = jax.jit(winograd.conv3x3, static_argnums=2)
    got = conv(jnp.asarray(x), jnp.asarray(winograd.transform_kernel_3x3(kernel)), padding)
    np.testing.assert_allclose(np.asarray(got), _lax_conv(x, kernel, padding), rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("kernel_hw, hw", [((1, 7), (12, 12)), ((7, 1), (12, 12)), ((1, 7), (5, 9)), ((7, 1), (9, 1))])
def test_winograd_f27_equals_lax_conv_for_1x7_and_7x1(kernel_hw, hw):
    rng = np.random.default_rng(1)
    x = rng.normal(size=(2, *hw, 4)).astype(np.float32)
    kernel = rng.normal(size=(*kernel_hw, 4, 3)).astype(np.float32)
    u = jnp.asarray(winograd.transform_kernel_1d(kernel))
    got = jax.jit(winograd.conv1d_same, static_argnums=2)(jnp.asarray(x), u, 1 if kernel_hw[0] > 1 else 2)
    np.testing.assert_allclose(np.asarray(got), _lax_conv(x, kernel, "SAME"), rtol=1e-4, atol=1e-4)


def test_toom_cook_f23_is_the_textbook_transform():
    a_t, g, b_t = winograd.toom_cook(2, 3, (0.0, 1.0, -1.0))
    d, k = np.random.default_rng(2).normal(size=4), np.random.default_rng(3).normal(size=3)
    np.testing.assert_allclose(a_t @ ((g @ k) * (b_t @ d)), [d[:3] @ k, d[1:] @ k], atol=1e-12)
    with pytest.raises(ValueError, match="distinct"):
        winograd.toom_cook(2, 3, (0.0, 1.0, 1.0))
