"""Motors as the manifold ``Spin(4) = S^3 x S^3``: the bivector exponential and logarithm, geodesics, means.

Everything is computed on the quaternion pair ``M = P+ U + P- V`` of :mod:`cga.motor` (``P+- = (1 +- I)/2``,
``I = e1234`` central in the even subalgebra, ``U, V`` unit quaternions on ``(1, e12, e13, e23)``): the
``P+-`` are orthogonal central idempotents, so products, exponentials and logarithms act on the two halves
separately, ``exp(P+ u + P- v) = P+ exp(u) + P- exp(v)``.

- Bivectors are ``(*batch, 6)`` coefficients on ``[e12, e13, e14, e23, e24, e34]`` (the motor order without
  ``1`` and ``e1234``). A bivector ``B`` has halves ``u, v``, pure quaternions on ``(e12, e13, e23)``:
  ``B = P+ u + P- v = (u + v)/2 + I (u - v)/2`` with ``I e12 = -e34``, ``I e13 = e24``, ``I e23 = -e14``.
- ``M = exp(B)`` is the plain exponential series (no factor 1/2). The rotor of the rotation by ``theta``
  (radians) about the unit axis ``n`` is ``exp(-theta/2 n I3)``, ``I3 = e123``, i.e. the bivector
  ``theta/2 * [-n3, n2, 0, -n1, 0, 0]`` (the :mod:`cga.versors` convention ``R = cos - sin n I3``).
- The angle of a half is its geodesic distance from ``1`` on ``S^3``: ``|u| = arccos(U_w)`` in ``[0, pi]``
  (half the rotation angle for a rotor). The coefficient inner product is
  ``<M, N> = (<U_M, U_N> + <V_M, V_N>)/2`` and ``|B|^2 = (|u|^2 + |v|^2)/2``.
- ``M`` and ``-M`` are the same rigid motion; ``I M`` (the pair ``(U, -V)``) is not (it sends points to
  their antipodes), so only the global sign is ever changed here.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import lax

from cga._arrays import as_float, signed_gather, squared_norm
from cga.motor import Motor, _conjugate, _join, _quaternion_product, _split, as_motor

Array = jnp.ndarray

# Bivector (*, 6) <-> motor coefficients (*, 8) with zero scalar and e1234 parts.
_BIVECTOR_TO_MOTOR = ([0, 0, 1, 2, 3, 4, 5, 0], [0, 1, 1, 1, 1, 1, 1, 0])
_PURE = np.array([0.0, 1.0, 1.0, 1.0])
_SCALAR = np.array([1.0, 0.0, 0.0, 0.0])
#: The log of a half at exactly ``-1`` (angle ``pi``, no axis in the input): ``pi e12``.
_HALF_TURN = np.array([0.0, np.pi, 0.0, 0.0])

# Maclaurin coefficients in z = x^2: sin(x)/x, cos(x) and atan(x)/x, through the z^4 term.
_SINC = [(-1) ** k / float(np.prod(np.arange(1, 2 * k + 2))) for k in range(5)]
_COS = [(-1) ** k / float(np.prod(np.arange(1, 2 * k + 1))) for k in range(5)]
_ATANC = [(-1) ** k / (2 * k + 1) for k in range(5)]


def _series(z: Array, coefficients) -> Array:
    """``sum_k c_k z^k`` by Horner's rule."""
    out = jnp.full_like(z, coefficients[-1])
    for c in reversed(coefficients[:-1]):
        out = out * z + c
    return out


def _series_limits(dtype) -> tuple[float, float]:
    """Largest ``z = x^2`` where the truncated series of :data:`_COS` (and the others) and of :data:`_ATANC` are
    exact to ``eps(dtype)``: the first omitted terms are ``z^5 / 10!`` and ``z^5 / 11``. Above them the closed
    forms are used; below them the closed forms' derivatives would lose digits (``(x cos x - sin x) / x^2``)."""
    eps = float(jnp.finfo(dtype).eps)
    return min(1.0, (3628800.0 * eps) ** 0.2), (11.0 * eps) ** 0.2


def _quaternion_exp(u: Array) -> Array:
    """``exp(u) = cos|u| + u sin|u| / |u|`` of pure quaternions ``(*, 4)`` (scalar part zero)."""
    z = squared_norm(u)
    limit, _ = _series_limits(u.dtype)
    small = z < limit
    theta = jnp.sqrt(jnp.where(small, 1.0, z))  # the closed form never sees z near 0 (finite gradients)
    sinc = jnp.where(small, _series(z, _SINC), jnp.sin(theta) / theta)
    cos = jnp.where(small, _series(z, _COS), jnp.cos(theta))
    return u * sinc + cos * _SCALAR.astype(u.dtype)


def _quaternion_log(q: Array) -> Array:
    """The pure quaternion ``x atan2(|x|, w) / |x|`` of quaternions ``q = (w, x)`` ``(*, 4)``.

    For a unit ``q`` this is the principal logarithm (angle in ``[0, pi]``); it depends only on ``q / |q|``.
    Near ``1`` (``|x| / w`` small) ``atan(r) / r`` is a series, so values and gradients are accurate at and
    near the identity. At ``x == 0, w < 0`` (angle exactly ``pi``) it is :data:`_HALF_TURN`; at ``q == 0`` NaN.
    """
    w = q[..., 0:1]
    pure = q * _PURE.astype(q.dtype)
    s2 = squared_norm(pure)
    _, limit = _series_limits(q.dtype)
    near_one = (w > 0) & (s2 < limit * w * w)
    direct = ~near_one & (s2 > 0)
    w_safe = jnp.where(near_one, w, 1.0)
    s = jnp.sqrt(jnp.where(direct, s2, 1.0))
    out = jnp.where(
        near_one,
        (pure / w_safe) * _series(s2 / (w_safe * w_safe), _ATANC),
        (pure / s) * jnp.arctan2(s, w),
    )
    out = jnp.where(direct | near_one, out, _HALF_TURN.astype(q.dtype))
    return jnp.where((w == 0) & (s2 == 0), jnp.nan, out)


def _on_halves(fn, c: Array) -> Array:
    """``P+ fn(U) + P- fn(V)`` for even coefficients ``(*, 8)``: ``fn`` runs once on the stacked pair."""
    halves = fn(jnp.stack(_split(c), axis=-2))
    return _join(halves[..., 0, :], halves[..., 1, :])


def exp(b) -> Motor:
    """The exponential ``exp(B) = sum_k B^k / k!`` of bivectors ``(*batch, 6)`` on ``[e12, e13, e14, e23, e24,
    e34]``: a valid motor ``(*batch)`` (``M M~ = 1`` to rounding).

    Closed form on the halves, ``P+ exp(u) + P- exp(v)``; :func:`log` inverts it where both half angles
    ``|u|, |v|`` are below ``pi``. ``exp(0)`` is the identity exactly; values and gradients are finite and
    accurate at and near ``0`` (series below a dtype-dependent norm).
    """
    b = as_float(b)
    if b.ndim < 1 or b.shape[-1] != 6:
        raise ValueError(f"expected bivector coefficients (*batch, 6), got shape {b.shape}")
    return Motor(_on_halves(_quaternion_exp, signed_gather(b, *_BIVECTOR_TO_MOTOR)))


def log(m) -> Array:
    """The principal logarithm of motors (:class:`Motor` or ``(*batch, 8)``): bivectors ``(*batch, 6)`` on
    ``[e12, e13, e14, e23, e24, e34]`` with ``exp(log(M)) == M``.

    ``P+ log(U) + P- log(V)``, each half's angle in ``[0, pi]``. A half at angle exactly ``pi`` (``U = -1``)
    has no axis in the input; ``pi e12`` is returned for it. Just below ``pi`` the axis is the input's own,
    however ill-conditioned. Inputs off the manifold give the log of :meth:`Motor.normalize` (each half
    scaled to unit length); a zero half gives NaN. Gradients are finite at and near the identity.
    """
    return _on_halves(_quaternion_log, as_motor(m).coeffs)[..., 1:7]


def _inner(a, b) -> Array:
    """The coefficient inner product ``<a, b> = sum_k a_k b_k = (<U_a, U_b> + <V_a, V_b>)/2``: ``(*batch)``,
    batch axes broadcast."""
    a, b = as_motor(a).coeffs, as_motor(b).coeffs
    return jnp.sum(a * b, axis=-1)


def align(m, reference) -> Motor:
    """``m`` or ``-m`` (the same rigid motion), whichever has ``<m, reference> >= 0`` (ties keep ``m``).

    For motors this picks the shorter geodesic to ``reference``: with half angles ``a, b`` of
    ``reference~ m``, ``<m, reference> = (cos a + cos b)/2 >= 0`` exactly when ``a + b <= pi``, which is
    when ``a^2 + b^2 <= (pi - a)^2 + (pi - b)^2`` (``-m`` has half angles ``pi - a, pi - b``).
    Batch axes broadcast.
    """
    m, reference = as_motor(m), as_motor(reference)
    c = jnp.broadcast_to(m.coeffs, jnp.broadcast_shapes(m.coeffs.shape, reference.coeffs.shape))
    return Motor(jnp.where(_inner(m, reference)[..., None] < 0, -c, c))


def interpolate(a, b, t) -> Motor:
    """The geodesic ``a exp(t log(a~ b))`` of ``Spin(4)`` from ``a`` (``t = 0``, exactly) to ``b`` (``t = 1``,
    to rounding), at constant speed; ``a~ b`` and its power are evaluated on the halves, ``(U_a* U_b)^t``.

    Args:
      a, b: motors (:class:`Motor` or ``(*batch, 8)``); batch axes broadcast.
      t: a scalar or an array broadcastable against the batch axes (any real ``t`` extrapolates).

    Returns:
      A Motor of the broadcast batch shape. The path is the one to ``b`` as given; for the shortest path
      between two poses pass ``align(b, a)`` (``b`` and ``-b`` are the same pose, the paths differ). Where
      a half of ``a~ b`` is at angle ``pi`` the path is not unique (see :func:`log`).
    """
    a, b = as_motor(a), as_motor(b)
    dtype = jnp.result_type(a.coeffs, b.coeffs)
    a, b = Motor(a.coeffs.astype(dtype)), Motor(b.coeffs.astype(dtype))
    t = as_float(t, like=a.coeffs)[..., None, None]
    halves_a, halves_b = jnp.stack(_split(a.coeffs), axis=-2), jnp.stack(_split(b.coeffs), axis=-2)
    step = _quaternion_exp(t * _quaternion_log(_quaternion_product(_conjugate(halves_a), halves_b)))
    return a @ Motor(_join(step[..., 0, :], step[..., 1, :]))  # the motor product keeps t = 0 exact


def mean(motors, weights=None, axis: int = 0) -> Motor:
    """The weighted mean on ``Spin(4)`` of motors, reducing one batch axis.

    Args:
      motors: :class:`Motor` or coefficients ``(*batch, 8)``.
      weights: non-negative (not checked), ``None`` for equal weights; either one weight per item, shape
        ``(N,)`` with ``N = batch[axis]`` (shared over the other batch axes), or any shape broadcastable to
        ``batch``. Only ratios matter.
      axis: the batch axis to reduce (an index into ``batch``, negative counts from its end; static).

    Returns:
      A Motor with ``batch`` less ``axis``.

    Signs: each input is replaced by ``s_i M_i`` with ``s_i = -1`` where ``<M_i, ref> < 0``. The first
    reference is blind to the inputs' signs: the dominant eigenvector of the weighted second moment
    ``sum_i w_i M_i M_i^T`` (``8 x 8``), signed to agree with the heaviest input. The mean so obtained is
    then the reference and the mean is recomputed once, so that the signs agree with the result. (The
    heaviest input itself would not do as the first reference: a heavy outlier orthogonal to a cluster
    splits the cluster's signs, and one re-alignment does not repair them.)

    For the chosen signs the result is the exact minimiser over valid motors of
    ``sum_i w_i |M - s_i M_i|^2``: on motors ``|M|^2 = 1``, so this is maximising
    ``<M, S> = (<U, U_S> + <V, V_S>)/2`` for ``S = sum_i w_i s_i M_i``, solved by each half separately,
    ``M = S.normalize()``. Its global sign follows the reference's (the heaviest input's side). Where a half
    of ``S`` is zero (e.g. ``M`` and ``I M`` with equal weights, or all weights zero) every coefficient of
    the result is NaN. Gradients flow through ``S`` (the signs are piecewise constant).
    """
    c = as_motor(motors).coeffs
    batch_ndim = c.ndim - 1
    if not -batch_ndim <= axis < batch_ndim:
        raise ValueError(f"axis {axis} is not a batch axis of motors with batch shape {c.shape[:-1]}")
    axis = axis % batch_ndim
    if weights is None:
        w = jnp.ones(c.shape[:-1], c.dtype)
    else:
        w = as_float(weights, like=c)
        if w.ndim == 1 and batch_ndim > 1:
            w = w.reshape((1,) * axis + (-1,) + (1,) * (batch_ndim - axis - 1))
        w = jnp.broadcast_to(w, c.shape[:-1])
    c, w = jnp.moveaxis(c, axis, 0), jnp.moveaxis(w, axis, 0)[..., None]  # (N, *rest, 8), (N, *rest, 1)

    def aligned_mean(reference: Array) -> Array:
        signs = jnp.where(jnp.sum(c * reference, axis=-1, keepdims=True) < 0, -w, w)
        return Motor(jnp.sum(signs * c, axis=0)).normalize().coeffs

    fixed_c, fixed_w = lax.stop_gradient(c), lax.stop_gradient(w)
    dominant = jnp.linalg.eigh(jnp.einsum("n...i,n...j->...ij", fixed_w * fixed_c, fixed_c))[1][..., :, -1]
    heaviest = jnp.take_along_axis(fixed_c, jnp.argmax(fixed_w, axis=0, keepdims=True), axis=0)[0]
    dominant = jnp.where(jnp.sum(dominant * heaviest, axis=-1, keepdims=True) < 0, -dominant, dominant)
    return Motor(aligned_mean(aligned_mean(dominant)))
