"""Camera poses <-> motors: the label encoding of CGA-PoseNet and its inverse (the paper's section 4.3).

A pose is camera-to-world: ``position`` ``(*batch, 3)`` is the camera centre in world coordinates
(metres) and ``quaternion`` ``(*batch, 4)`` the camera-to-world rotation ``(w, x, y, z)``. Its motor is
``M = T_t R`` with ``T_t = (lam + t e4) / sqrt(lam^2 + |t|^2)`` and ``R`` the rotor of the quaternion
(conventions in :mod:`cga.versors`).

Inside ``jit`` nothing is checked (:func:`validate_pose` is the host-side check); what comes out for
invalid input is fixed and documented per function: NaN, never a plausible-looking number.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from cga._arrays import as_float, signed_gather, squared_norm, unit
from cga.motor import Motor, _conjugate, _quaternion_product, _split, as_motor
from cga.versors import canonical_quaternion, rotor_from_quaternion, translator

Array = jnp.ndarray


def motor_from_pose(position: Array, quaternion: Array, lam) -> Motor:
    """The motor ``M = T_t R`` of camera-to-world poses.

    Args:
      position: ``(*batch, 3)`` camera centres in world coordinates, metres.
      quaternion: ``(*batch, 4)`` camera-to-world rotations ``(w, x, y, z)``; normalised here, so
        non-unit input is accepted.
      lam: the 1D-Up radius ``lam > 0`` (metres), scalar or broadcastable to ``batch``.

    Returns:
      Motor with ``batch_shape`` the broadcast of the inputs' batch shapes, ``M M~ = 1``, in the dtype of
      ``position``.

    Invalid input inside ``jit``: a zero quaternion, ``lam <= 0`` or a non-finite value give NaN
    coefficients for that element.
    """
    position = as_float(position)
    quaternion = as_float(quaternion, like=position)
    lam_arr = as_float(lam, like=position)
    m = translator(position, lam_arr) @ rotor_from_quaternion(quaternion)
    valid = lam_arr[..., None] > 0
    return Motor(jnp.where(valid, m.coeffs, jnp.nan))


def pose_from_motor(motor, lam) -> tuple[Array, Array]:
    """The camera pose of a motor, following the paper's section 4.3, robust to raw network outputs.

    Steps, for any 8 numbers per element (a :class:`cga.Motor` or an array ``(*batch, 8)``), each
    evaluated in closed form on the quaternion pair of the motor (equal to the full geometric products, as
    ``tests/cga/test_pose.py`` checks, and a few times faster):

    1. Project onto the valid motors: the nearest ``M`` with ``M M~ = 1`` in coefficient space, exactly
       (see :meth:`cga.Motor.normalize`: the even subalgebra splits into two quaternion algebras through
       the central idempotents ``(1 +- e1234)/2`` and each quaternion is normalised on its own). This
       enforces both the scalar and the ``e1234`` part of ``M M~ = 1``, which the authors' notebook
       normalisation ``M / sqrt(<M M~>_0)`` does not.
    2. ``D = M e4 M~`` (the image of the origin) and ``t = down(D) = lam D[e1..e3] / (1 + D[e4])``.
    3. ``R = T_t~ M`` (a pure rotor up to rounding) and its quaternion, normalised, with the sign chosen so
       that ``w >= 0``.

    Args:
      motor: Motor or ``(*batch, 8)`` coefficients in motor order.
      lam: the 1D-Up radius used to encode the labels, scalar or broadcastable to ``batch``.

    Returns:
      ``(position, quaternion)``: ``(*batch, 3)`` metres and ``(*batch, 4)`` unit ``(w, x, y, z)``,
      ``w >= 0``, camera-to-world.

    Invalid input inside ``jit``: NaN for ``lam <= 0``, for non-finite coefficients, and where the
    projection is undefined (a zero quaternion half, e.g. all-zero input). A motor that sends the origin to
    the point at infinity (``D[e4] = -1``) gives an infinite position.
    """
    c = as_motor(motor).coeffs
    lam_arr = as_float(lam, like=c)
    lam1 = lam_arr[..., None]
    # 1. The nearest valid motor, as the unit quaternion pair (U, V) of M = P+ U + P- V.
    u, v = _split(c)
    u, v = unit(u), unit(v)
    # 2. D = M e4 M~. For M = T_t R one has U = s r and V = s* r with s = (lam + tau) / sqrt(lam^2 + |t|^2)
    #    (tau = -t1 e23 + t2 e13 - t3 e12), so U V* = s^2 = ((lam^2 - |t|^2) + 2 lam tau) / (lam^2 + |t|^2):
    #    exactly the coefficients of D = up(t), re-labelled. t = down(D).
    w = _quaternion_product(u, _conjugate(v))
    d_vector = signed_gather(w, [3, 2, 1], [-1, 1, -1])  # D[e1], D[e2], D[e3]
    position = lam1 * d_vector / (1.0 + w[..., 0:1])     # lam D[e1..e3] / (1 + D[e4])
    # 3. R = T_t~ M. T_t = P+ s + P- s*, so T_t~ M = P+ (s* U) + P- (s V); both halves equal the rotor r
    #    for an exact motor and are averaged.
    tau = signed_gather(position, [0, 2, 1, 0], [0, -1, 1, -1])
    s = (lam1 * jnp.asarray([1, 0, 0, 0], c.dtype) + tau) / jnp.sqrt(lam1 * lam1 + squared_norm(position))
    r = 0.5 * (_quaternion_product(_conjugate(s), u) + _quaternion_product(s, v))
    q = unit(signed_gather(r, [0, 3, 2, 1], [1, -1, 1, -1]))  # rotor (1, e12, e13, e23) -> (w, x, y, z)
    q = canonical_quaternion(q)
    bad = jnp.logical_not(lam1 > 0)
    return jnp.where(bad, jnp.nan, position), jnp.where(bad, jnp.nan, q)


def validate_pose(position, quaternion, lam) -> None:
    """Host-side check of poses before they are encoded; raises ``ValueError`` naming the bad entry.

    Args:
      position: array-like ``(*batch, 3)``.
      quaternion: array-like ``(*batch, 4)``, any non-zero norm.
      lam: scalar or array-like broadcastable to ``batch``.

    Raises:
      ValueError: wrong trailing sizes or incompatible batch shapes; a non-finite position or quaternion
        entry (the message gives the field and its index, e.g. ``position[12, 1]``); a quaternion of zero
        norm (``quaternion[3]``); a ``lam`` that is not finite and strictly positive (``lam[0]`` for
        arrays).
    """
    position = np.asarray(position, dtype=np.float64)
    quaternion = np.asarray(quaternion, dtype=np.float64)
    lam = np.asarray(lam, dtype=np.float64)
    if position.ndim < 1 or position.shape[-1] != 3:
        raise ValueError(f"position: expected shape (*batch, 3), got {position.shape}")
    if quaternion.ndim < 1 or quaternion.shape[-1] != 4:
        raise ValueError(f"quaternion: expected shape (*batch, 4) as (w, x, y, z), got {quaternion.shape}")
    try:
        batch = np.broadcast_shapes(position.shape[:-1], quaternion.shape[:-1])
        np.broadcast_shapes(batch, lam.shape)
    except ValueError:
        raise ValueError(
            f"batch shapes do not broadcast: position {position.shape[:-1]}, quaternion "
            f"{quaternion.shape[:-1]}, lam {lam.shape}"
        ) from None

    def where(mask: np.ndarray) -> str:
        index = np.argwhere(mask)[0]
        return "[" + ", ".join(str(int(i)) for i in index) + "]" if index.size else ""

    for name, value in (("position", position), ("quaternion", quaternion)):
        bad = ~np.isfinite(value)
        if bad.any():
            idx = where(bad)
            raise ValueError(f"{name}{idx} = {float(value[tuple(np.argwhere(bad)[0])])!r}: expected a finite value")
    zero = np.linalg.norm(quaternion, axis=-1) == 0
    if zero.any():
        raise ValueError(f"quaternion{where(zero)} has zero norm: expected a rotation (w, x, y, z) with |q| > 0")
    bad_lam = ~(np.isfinite(lam) & (lam > 0))
    if bad_lam.any():
        value = lam[tuple(np.argwhere(bad_lam)[0])] if lam.ndim else lam.item()
        raise ValueError(f"lam{where(bad_lam)} = {float(value)!r}: expected a finite value > 0 (metres)")
