"""Inception v3's two pools as strided/shifted slices, with hand-written gradients (NHWC).

- :func:`max_pool_3x3_s2`: ``MaxPooling2D((3, 3), strides=(2, 2))``, "valid";
- :func:`avg_pool_3x3_same`: ``AveragePooling2D((3, 3), strides=(1, 1), padding="same")``, the padding
  excluded from the mean (TensorFlow semantics).

Same values as ``lax.reduce_window``; the custom VJPs avoid the slow gradients XLA:CPU emits for
reduce-windows (see docs/2026-12-cpu-performance.md).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np


def _pool_windows(h: int, w: int) -> tuple[int, int, list[tuple[int, int]]]:
    h_out, w_out = (h - 3) // 2 + 1, (w - 3) // 2 + 1
    return h_out, w_out, [(i, j) for i in range(3) for j in range(3)]


def _strided_window(x, i, j, h_out, w_out):
    return x[:, i : i + 2 * (h_out - 1) + 1 : 2, j : j + 2 * (w_out - 1) + 1 : 2, :]


@jax.custom_vjp
def max_pool_3x3_s2(x: jnp.ndarray) -> jnp.ndarray:
    """3x3 stride-2 "valid" max pool of ``(B, H, W, C)``: the maximum of 9 strided slices.

    As in TensorFlow, the gradient of each window goes to its first maximal element (row-major). The
    backward pass finds that element's tap index (0..8, int8) per window with 9 compares and scatters the
    gradient with 9 interior-padded adds: XLA:CPU runs the autodiff gradient (an argmax reduce-window)
    slowly, and a running "already taken" mask would make each tap wait on all earlier ones.
    """
    h_out, w_out, offsets = _pool_windows(x.shape[1], x.shape[2])
    y = _strided_window(x, 0, 0, h_out, w_out)
    for i, j in offsets[1:]:
        y = jnp.maximum(y, _strided_window(x, i, j, h_out, w_out))
    return y


def _max_pool_fwd(x):
    y = max_pool_3x3_s2(x)
    return y, (x, y)


def _max_pool_bwd(residuals, g):
    x, y = residuals
    h, w = x.shape[1], x.shape[2]
    h_out, w_out, offsets = _pool_windows(h, w)
    first = jnp.full(y.shape, len(offsets), jnp.int8)  # tap index of the first maximum of each window
    for t in reversed(range(len(offsets))):
        i, j = offsets[t]
        first = jnp.where(_strided_window(x, i, j, h_out, w_out) == y, jnp.int8(t), first)
    zero = jnp.zeros((), g.dtype)
    grad = None
    for t, (i, j) in enumerate(offsets):
        share = jnp.where(first == t, g, zero)
        pads = [(0, 0, 0), (i, h - (i + 2 * (h_out - 1) + 1), 1), (j, w - (j + 2 * (w_out - 1) + 1), 1), (0, 0, 0)]
        share = jax.lax.pad(share, zero, pads)
        grad = share if grad is None else grad + share
    return (grad,)


max_pool_3x3_s2.defvjp(_max_pool_fwd, _max_pool_bwd)


def _box_sum_3x3(x: jnp.ndarray) -> jnp.ndarray:
    """``(B, H, W, C)`` -> the sum over each pixel's 3x3 neighbourhood (zeros outside), same shape."""
    h, w = x.shape[1], x.shape[2]
    padded = jnp.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0)))
    total = None
    for i in range(3):
        for j in range(3):
            s = padded[:, i : i + h, j : j + w, :]
            total = s if total is None else total + s
    return total


def _inverse_counts(h: int, w: int, dtype: Any) -> jnp.ndarray:
    """``(1, h, w, 1)``: one over the number of in-image pixels of each 3x3 neighbourhood (host constant)."""
    rows = np.minimum(np.arange(h) + 1, h - 1) - np.maximum(np.arange(h) - 1, 0) + 1
    cols = np.minimum(np.arange(w) + 1, w - 1) - np.maximum(np.arange(w) - 1, 0) + 1
    return jnp.asarray((1.0 / np.outer(rows, cols)).astype(np.float32)[None, :, :, None], dtype)


@jax.custom_vjp
def avg_pool_3x3_same(x: jnp.ndarray) -> jnp.ndarray:
    """3x3 stride-1 "same" average pool of ``(B, H, W, C)``, the padding excluded from the mean: a sum of
    9 shifted slices times per-pixel inverse counts (a host constant).

    The 3x3 box sum is its own transpose, so the gradient is ``box_sum(g * inverse_counts)``, which XLA
    fuses into one pass (the autodiff transpose of the slices would be 9 padded copies, summed)."""
    return _box_sum_3x3(x) * _inverse_counts(x.shape[1], x.shape[2], x.dtype)


def _avg_pool_fwd(x):
    return avg_pool_3x3_same(x), None


def _avg_pool_bwd(_, g):
    return (_box_sum_3x3(g * _inverse_counts(g.shape[1], g.shape[2], g.dtype)),)


avg_pool_3x3_same.defvjp(_avg_pool_fwd, _avg_pool_bwd)
