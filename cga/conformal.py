"""The 1D-Up embedding of Euclidean 3-space onto the unit sphere of G(4,0) (the paper's eq. 10).

A Euclidean point ``x`` (metres) is mapped to the unit vector

    up(x) = h(x) = (2 lam / (lam^2 + |x|^2)) x + ((lam^2 - |x|^2) / (lam^2 + |x|^2)) e4,

the inverse stereographic projection from the pole ``-e4`` of a sphere of radius ``lam``: the origin goes
to ``e4``, points at distance ``lam`` to the equator, and infinity to ``-e4``. Its inverse in closed form is

    down(X) = lam X[e1..e3] / (1 + X[e4]),      defined for X[e4] > -1,

which only reads ``X``: unlike the authors' notebook it never needs the ground-truth ``|x|^2``.
``lam`` (metres) is the only free parameter of the method; it may be a Python float or an array
broadcastable to the batch shape.
"""

from __future__ import annotations

import jax.numpy as jnp

from cga._arrays import as_float, lam_for, signed_gather, squared_norm

Array = jnp.ndarray


def up_vector(x: Array, lam) -> Array:
    """``up(x)`` as its four vector coefficients ``(*batch, 4)`` on ``e1 e2 e3 e4``."""
    x = as_float(x)
    lam = lam_for(lam, x)
    sq = squared_norm(x)
    denom = lam * lam + sq
    e4 = jnp.asarray([0, 0, 0, 1], x.dtype)
    return (2.0 * lam * signed_gather(x, [0, 1, 2, 0], [1, 1, 1, 0]) + (lam * lam - sq) * e4) / denom


def down_vector(v: Array, lam) -> Array:
    """Inverse of :func:`up_vector`: ``(*batch, 4)`` vector coefficients -> ``(*batch, 3)`` points."""
    v = as_float(v)
    lam = lam_for(lam, v)
    return lam * v[..., :3] / (1.0 + v[..., 3:4])


def up(x: Array, lam) -> Array:
    """Embeds Euclidean points in the sphere of G(4,0) (the paper's ``h``).

    Args:
      x: ``(*batch, 3)`` points, metres.
      lam: sphere radius ``lam > 0`` (metres), scalar or broadcastable to ``batch``.

    Returns:
      ``(*batch, 16)`` multivectors (full order) with only ``e1..e4`` non-zero; unit vectors.
    """
    v = up_vector(x, lam)
    full = jnp.zeros(v.shape[:-1] + (16,), v.dtype)
    return full.at[..., 1:5].set(v)


def down(X: Array, lam) -> Array:
    """Closed-form inverse of :func:`up`: ``x = lam X[e1..e3] / (1 + X[e4])``.

    Args:
      X: ``(*batch, 16)`` multivectors; only the ``e1..e4`` coefficients are read.
      lam: as in :func:`up`.

    Returns:
      ``(*batch, 3)`` points, metres. Infinite or NaN where ``X[e4] == -1`` (the point at infinity).
    """
    X = as_float(X)
    return down_vector(X[..., 1:5], lam)
