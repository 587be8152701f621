"""Small array helpers shared by the cga modules (dtype promotion and ``lam`` broadcasting)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np


def as_float(x, like=None) -> jnp.ndarray:
    """``x`` as a floating JAX array: the dtype of ``like`` if given, else ``x``'s own (ints -> default float)."""
    x = jnp.asarray(x)
    if like is not None:
        return x.astype(jnp.asarray(like).dtype)
    if not jnp.issubdtype(x.dtype, jnp.inexact):
        x = x.astype(jnp.result_type(float))
    return x


def lam_for(lam, like) -> jnp.ndarray:
    """``lam`` (scalar or ``(*batch)``) in the dtype of ``like``, with a trailing axis for ``(*batch, n)`` math."""
    return as_float(lam, like)[..., None]


def signed_gather(x: jnp.ndarray, index, sign) -> jnp.ndarray:
    """``x[..., index] * sign`` with constant ``index`` and ``sign`` (a sign of 0 zeroes that entry).

    A constant gather along the last axis fuses into one pass in XLA, where a ``stack`` of slices along
    the minor axis becomes a slow concatenation; every fixed re-arrangement of coefficients in this
    package goes through here.
    """
    return x[..., np.asarray(index)] * np.asarray(sign).astype(x.dtype)


def squared_norm(x: jnp.ndarray) -> jnp.ndarray:
    """``sum(x**2)`` over the (small) last axis, keeping it as size 1: ``(*, n) -> (*, 1)``.

    Written as a sum of slices, which XLA fuses with its neighbours, rather than a reduction.
    """
    total = x[..., 0:1] * x[..., 0:1]
    for k in range(1, x.shape[-1]):
        total = total + x[..., k : k + 1] * x[..., k : k + 1]
    return total


def unit(x: jnp.ndarray) -> jnp.ndarray:
    """``x / |x|`` over the last axis (NaN for a zero vector)."""
    return x / jnp.sqrt(squared_norm(x))
