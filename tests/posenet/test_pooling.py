"""posenet.cpu.pooling: the slice pools equal Flax's reduce-window pools, values and gradients."""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from posenet.cpu.pooling import avg_pool_3x3_same, max_pool_3x3_s2


@pytest.mark.slow
def test_slice_pools_equal_reduce_window_pools_and_gradients():
    x = jnp.asarray(np.random.default_rng(0).normal(size=(2, 9, 8, 3)), jnp.float32)
    x = jnp.maximum(x, 0.2)  # ties, as after a ReLU
    ref_max = lambda v: nn.max_pool(v, (3, 3), strides=(2, 2), padding="VALID")  # noqa: E731
    ref_avg = lambda v: nn.avg_pool(v, (3, 3), strides=(1, 1), padding="SAME", count_include_pad=False)  # noqa: E731
    np.testing.assert_array_equal(max_pool_3x3_s2(x), ref_max(x))
    np.testing.assert_allclose(avg_pool_3x3_same(x), ref_avg(x), rtol=1e-6)
    for ours, ref in ((max_pool_3x3_s2, ref_max), (avg_pool_3x3_same, ref_avg)):
        g_ours = jax.grad(lambda v: jnp.sum(jnp.sin(ours(v))))(x)
        g_ref = jax.grad(lambda v: jnp.sum(jnp.sin(ref(v))))(x)
        np.testing.assert_allclose(g_ours, g_ref, rtol=1e-6, atol=1e-7)


@pytest.mark.slow
def test_max_pool_gradient_goes_to_the_first_maximum_of_each_window():
    # All nine elements tie: as in TensorFlow, the whole gradient goes to the first one (row-major).
    g = jax.grad(lambda v: jnp.sum(max_pool_3x3_s2(v)))(jnp.zeros((1, 3, 3, 1)))
    expected = np.zeros((1, 3, 3, 1), np.float32)
    expected[0, 0, 0, 0] = 1.0
    np.testing.assert_array_equal(g, expected)


def test_average_pool_excludes_the_padding_from_the_mean():
    x = jnp.arange(9.0).reshape(1, 3, 3, 1)  # [[0 1 2] [3 4 5] [6 7 8]]
    out = np.asarray(avg_pool_3x3_same(x))[0, :, :, 0]
    # Corner: mean of 4 pixels; edge: of 6; centre: of all 9.
    np.testing.assert_allclose([out[0, 0], out[0, 1], out[1, 1]], [(0 + 1 + 3 + 4) / 4, (0 + 1 + 2 + 3 + 4 + 5) / 6, 4.0],
                               rtol=1e-6)
