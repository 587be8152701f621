"""Translators and rotors, and conversions between rotors, quaternions and rotation matrices.

Conventions (pinned by the tests):

- A quaternion is ``q = (w, x, y, z)``, scalar first, acting actively exactly as SciPy:
  ``R v R~ == Rotation.from_quat([x, y, z, w]).apply(v)``.
- Its rotor is ``R = w - x e23 + y e13 - z e12`` (``R = cos(a/2) - sin(a/2) n I3`` for the rotation by
  ``a`` about the unit axis ``n``, ``I3 = e123``), i.e. the motor coefficients
  ``[w, -z, y, 0, -x, 0, 0, 0]``. (The authors' notebook uses ``w + x e13 + y e23 + z e12``, which is not
  an algebra isomorphism; see ``posenet.metrics`` for the paper-compatible variant.)
- The translator of ``a`` (metres) is ``T_a = (lam + a e4) / sqrt(lam^2 + |a|^2)``, with
  ``a e4 = a1 e14 + a2 e24 + a3 e34``; it moves the origin ``e4`` to ``up(a)``.

Rotors and translators are returned as :class:`cga.Motor`.
"""

from __future__ import annotations

import jax.numpy as jnp

from cga._arrays import as_float, lam_for, signed_gather, squared_norm, unit
from cga.motor import Motor, _quaternion_product, as_motor

Array = jnp.ndarray

# (w, x, y, z) <-> the rotor's coefficients on (1, e12, e13, e23), R = w - z e12 + y e13 - x e23: the
# same signed permutation both ways (it is its own inverse).
_QUATERNION_ROTOR = ([0, 3, 2, 1], [1, -1, 1, -1])


def canonical_quaternion(q: Array) -> Array:
    """``q`` or ``-q`` (the same rotation), in the canonical form: ``(*batch, 4)`` ``(w, x, y, z)``.

    The one sign rule of the package (labels, decoded poses, rotation matrices), the same as scipy's
    ``as_quat(canonical=True)``: ``w > 0``, or where ``w == 0`` the first non-zero of ``x, y, z`` positive.
    Quaternions already in that form are returned unchanged.
    """
    q = as_float(q)
    w, x, y, z = (q[..., k : k + 1] for k in range(4))
    lead = jnp.where(w != 0, w, jnp.where(x != 0, x, jnp.where(y != 0, y, z)))  # first non-zero component
    return jnp.where(lead < 0, -q, q)


def quaternion_product(a: Array, b: Array) -> Array:
    """Hamilton product ``a b`` of quaternions ``(*batch, 4)`` ``(w, x, y, z)`` (batch axes broadcast).

    Evaluated in the rotor algebra: the map ``q -> w - z e12 + y e13 - x e23`` is an isomorphism onto the
    even subalgebra of G(3,0), so ``rotor(a b) = rotor(a) rotor(b)``; no normalisation.
    """
    a, b = as_float(a), as_float(b)
    ra, rb = signed_gather(a, *_QUATERNION_ROTOR), signed_gather(b, *_QUATERNION_ROTOR)
    return signed_gather(_quaternion_product(ra, rb), *_QUATERNION_ROTOR)


def translator(a: Array, lam) -> Motor:
    """``T_a = (lam + a e4) / sqrt(lam^2 + |a|^2)``.

    Args:
      a: ``(*batch, 3)`` translation, metres.
      lam: the 1D-Up radius (metres), scalar or broadcastable to ``batch``.

    Returns:
      Motor with coefficients ``[lam, 0, 0, a1, 0, a2, a3, 0] / sqrt(lam^2 + |a|^2)``.
    """
    a = as_float(a)
    lam = lam_for(lam, a)
    norm = jnp.sqrt(lam * lam + squared_norm(a))
    scalar = jnp.asarray([1, 0, 0, 0, 0, 0, 0, 0], a.dtype)
    c = lam * scalar + signed_gather(a, [0, 0, 0, 0, 0, 1, 2, 0], [0, 0, 0, 1, 0, 1, 1, 0])
    return Motor(c / norm)


def rotor_from_quaternion(q: Array) -> Motor:
    """The rotor of a quaternion ``(*batch, 4)`` ``(w, x, y, z)``; ``q`` is normalised first (as SciPy does).

    Returns a Motor ``[w, -z, y, 0, -x, 0, 0, 0] / |q|``. NaN for a zero quaternion.
    """
    q = as_float(q)
    q = unit(q)
    return Motor(signed_gather(q, [0, 3, 2, 0, 1, 0, 0, 0], [1, -1, 1, 0, -1, 0, 0, 0]))


def quaternion_from_rotor(r) -> Array:
    """The quaternion ``(*batch, 4)`` ``(w, x, y, z)`` of a rotor (Motor or ``(*batch, 8)`` coefficients).

    Reads the ``1, e12, e13, e23`` coefficients as they are (``w = alpha, x = -beta23, y = beta13,
    z = -beta12``): no normalisation and no choice of sign, so it inverts :func:`rotor_from_quaternion`
    exactly. A general motor's translation part is ignored: use :func:`cga.pose_from_motor` for those.
    """
    return signed_gather(as_motor(r).coeffs, [0, 4, 2, 1], [1, -1, 1, -1])


def matrix_from_rotor(r) -> Array:
    """The ``(*batch, 3, 3)`` rotation matrix ``m`` with ``m @ v == R v R~`` (active, right-handed).

    The rotor need not be unit: the matrix is that of the normalised rotor.
    """
    q = quaternion_from_rotor(r)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    s = 2.0 / squared_norm(q)[..., 0]
    rows = [
        [1 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)],
        [s * (x * y + w * z), 1 - s * (x * x + z * z), s * (y * z - w * x)],
        [s * (x * z - w * y), s * (y * z + w * x), 1 - s * (x * x + y * y)],
    ]
    return jnp.stack([jnp.stack(row, axis=-1) for row in rows], axis=-2)


def quaternion_from_matrix(m: Array) -> Array:
    """Unit quaternion ``(*batch, 4)`` with ``w >= 0`` of rotation matrices ``(*batch, 3, 3)``.

    Branch-free Shepperd method: the four candidate formulas are evaluated and, per element, the one with
    the largest pivot (``1 + trace`` or ``1 + 2 m_ii - trace``) is kept, which is always numerically safe.
    """
    m = as_float(m)
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    trace = m00 + m11 + m22
    pivots = jnp.stack([1 + trace, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], axis=-1)
    p = [pivots[..., k] for k in range(4)]
    # Candidate k is 4 q_k q (q_k the pivot component): its k-th entry is the pivot itself.
    candidates = jnp.stack(
        [
            jnp.stack([p[0], m21 - m12, m02 - m20, m10 - m01], axis=-1),
            jnp.stack([m21 - m12, p[1], m01 + m10, m02 + m20], axis=-1),
            jnp.stack([m02 - m20, m01 + m10, p[2], m12 + m21], axis=-1),
            jnp.stack([m10 - m01, m02 + m20, m12 + m21, p[3]], axis=-1),
        ],
        axis=-2,
    )  # (*batch, 4 candidates, 4)
    best = jnp.argmax(pivots, axis=-1)
    q = jnp.take_along_axis(candidates, best[..., None, None], axis=-2)[..., 0, :]
    return canonical_quaternion(unit(q))


def rotor_from_matrix(m: Array) -> Motor:
    """The rotor (Motor, scalar part ``>= 0``) of rotation matrices ``(*batch, 3, 3)`` (``m @ v == R v R~``)."""
    return rotor_from_quaternion(quaternion_from_matrix(m))
