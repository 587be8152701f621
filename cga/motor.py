"""Motors of the 1D-Up CGA: the even elements ``M`` of G(4,0) with ``M M~ = 1``, as a JAX pytree.

A camera pose is one motor ``M = T_t R`` (``T_t`` a translator, ``R`` a rotor). Coefficients are held in
the paper's order ``[1, e12, e13, e14, e23, e24, e34, e1234]`` (the paper's
``[alpha, beta12, beta13, beta14, beta23, beta24, beta34, gamma]``).

The structure used throughout (and by :meth:`Motor.normalize`): the pseudoscalar ``I = e1234`` squares to
``+1`` and commutes with every even element, so ``P+ = (1 + I)/2`` and ``P- = (1 - I)/2`` are orthogonal
central idempotents and split the even subalgebra into two copies of the quaternions ``H = span(1, e12,
e13, e23)``:

    M = A + I B  (A, B in H)   ==   P+ U + P- V,   U = A + B,  V = A - B.

Products act componentwise (``(U1, V1)(U2, V2) = (U1 U2, V1 V2)``), the reverse conjugates both, and
``M M~ = P+ |U|^2 + P- |V|^2``. Hence ``M M~ = 1`` exactly when ``|U| = |V| = 1``: the motors form
``Spin(4) = S^3 x S^3``. The coefficient-space norm is ``|M|^2 = |A|^2 + |B|^2 = (|U|^2 + |V|^2)/2``.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import struct

from cga import algebra
from cga._arrays import as_float, signed_gather, squared_norm, unit
from cga.conformal import down_vector, up_vector

Array = jnp.ndarray



def _vector_sandwich_tables() -> np.ndarray:
    """``(4, 8, 8, 4)``: ``S[j, i, l, k]`` is the ``e_k`` coefficient of ``E_i e_j E_l~`` (``E`` the motor blades).

    Then ``M e_j M~ = sum_il S[j, i, l, :] m_i m_l`` restricted to vectors. Single blade triples can
    also give trivectors, but for any even ``M`` the trivector part of ``M v M~`` cancels (the sandwich
    equals its own reverse), so keeping only ``e1..e4`` is exact.
    """
    even = list(algebra.EVEN_INDICES)
    table = algebra.CAYLEY_TABLE.astype(np.int64)
    reverse_sign = np.array([1 if (g * (g - 1) // 2) % 2 == 0 else -1 for g in algebra.BLADE_GRADES])
    out = np.zeros((4, 8, 8, 4), np.int8)
    for j in range(4):
        left = table[even, 1 + j, :]  # (8, 16): E_i e_j
        full = np.einsum("ib,blk->ilk", left, table[:, even, :]) * reverse_sign[even][None, :, None]
        out[j] = full[..., 1:5]
    out.setflags(write=False)
    return out


_SANDWICH_TABLES = _vector_sandwich_tables()


def sandwich_basis_vector(coeffs: Array, j: int) -> Array:
    """``M e_j M~`` for motor coefficients ``(*, 8)`` and a basis vector ``e_{j+1}``: ``(*, 4)`` on ``e1..e4``."""
    return algebra.bilinear(coeffs, coeffs, _SANDWICH_TABLES[j])


def _split(c: Array) -> tuple[Array, Array]:
    """Motor coefficients ``(*, 8)`` -> the quaternion pair ``(U, V)``, each ``(*, 4)`` on ``(1, e12, e13, e23)``.

    With ``I e12 = -e34``, ``I e13 = e24``, ``I e23 = -e14``: ``A = (alpha, beta12, beta13, beta23)`` and
    ``B = (gamma, -beta34, beta24, -beta14)``.
    """
    a = signed_gather(c, [0, 1, 2, 4], [1, 1, 1, 1])
    b = signed_gather(c, [7, 6, 5, 3], [1, -1, 1, -1])
    return a + b, a - b


def _join(u: Array, v: Array) -> Array:
    """Inverse of :func:`_split`."""
    a, b = 0.5 * (u + v), 0.5 * (u - v)
    return signed_gather(a, [0, 1, 2, 0, 3, 0, 0, 0], [1, 1, 1, 0, 1, 0, 0, 0]) + signed_gather(
        b, [0, 0, 0, 3, 0, 2, 1, 0], [0, 0, 0, -1, 0, 1, -1, 1]
    )


def _conjugate(u: Array) -> Array:
    """Quaternion conjugate on the ``(1, e12, e13, e23)`` basis (the reverse of a 3D rotor)."""
    return u * jnp.asarray([1, -1, -1, -1], dtype=u.dtype)


#: ``(4, 4, 4)``: the product of the rotor quaternions ``H = span(1, e12, e13, e23)``.
_H_TABLE = algebra.sub_table((0, 5, 6, 8), (0, 5, 6, 8), (0, 5, 6, 8))


def _quaternion_product(u: Array, v: Array) -> Array:
    """Product in ``H`` of ``(*, 4)`` coefficient arrays on ``(1, e12, e13, e23)``."""
    return algebra.bilinear(u, v, _H_TABLE)


def sandwich_vector(coeffs: Array, v: Array) -> Array:
    """``M v M~`` for motor coefficients ``(*, 8)`` and vectors ``(*, 4)`` on ``e1..e4``; returns ``(*, 4)``.

    Evaluated as ``sum_j v_j (M e_j M~)`` with the quadratic sandwich tables (no odd intermediates).
    """
    out = None
    for j in range(4):
        term = v[..., j : j + 1] * sandwich_basis_vector(coeffs, j)
        out = term if out is None else out + term
    return out


@struct.dataclass
class Motor:
    """A batch of motors of G(4,0), a pytree with one field.

    Attributes:
      coeffs: ``(*batch, 8)`` floating coefficients on ``[1, e12, e13, e14, e23, e24, e34, e1234]``.

    ``a @ b`` composes (geometric product: ``(a @ b).apply(x) == a.apply(b.apply(x))``); batch axes
    broadcast. Every method is pure and works under ``jit``, ``vmap`` and ``grad``.
    """

    coeffs: Array

    @classmethod
    def identity(cls, batch_shape: tuple[int, ...] = (), dtype=jnp.float32) -> "Motor":
        """The identity motor ``1``, broadcast to ``batch_shape``."""
        one = jnp.zeros((8,), dtype).at[0].set(1)
        return cls(jnp.broadcast_to(one, tuple(batch_shape) + (8,)))

    @classmethod
    def from_multivector(cls, x: Array) -> "Motor":
        """The even part of a full multivector ``(*batch, 16)`` (odd parts are discarded)."""
        return cls(algebra.full_to_even(x))

    def to_multivector(self) -> Array:
        """The motor as a full multivector ``(*batch, 16)``."""
        return algebra.even_to_full(self.coeffs)

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """The leading batch axes of :attr:`coeffs`."""
        return tuple(self.coeffs.shape[:-1])

    def __matmul__(self, other: "Motor") -> "Motor":
        if not isinstance(other, Motor):
            return NotImplemented
        return Motor(algebra.even_product(self.coeffs, other.coeffs))

    def reverse(self) -> "Motor":
        """``M~``: the bivector coefficients change sign."""
        return Motor(algebra.even_reverse(self.coeffs))

    def inverse(self) -> "Motor":
        """The multiplicative inverse ``M^-1`` of any invertible even element (``M @ M.inverse() == 1``).

        Computed on the quaternion pair, ``(U, V) -> (U* / |U|^2, V* / |V|^2)``; equals :meth:`reverse` for a
        valid motor. Infinite or NaN where ``U`` or ``V`` is zero (no inverse exists).
        """
        u, v = _split(self.coeffs)
        u_inv = _conjugate(u) / squared_norm(u)
        v_inv = _conjugate(v) / squared_norm(v)
        return Motor(_join(u_inv, v_inv))

    def normalize(self) -> "Motor":
        """The nearest valid motor in coefficient space (Euclidean distance on the 8 coefficients).

        Exact and closed form: in the quaternion pair ``(U, V)`` (module docstring) the distance is
        ``(|U - U'|^2 + |V - V'|^2) / 2`` and the constraint ``M M~ = 1`` is ``|U'| = |V'| = 1``, so the
        problem separates and the minimiser is ``(U / |U|, V / |V|)``. The result satisfies ``M M~ = 1``,
        its ``e1234`` part included, to float precision. The authors' ``M / sqrt(<M M~>_0)`` scales ``U``
        and ``V`` by one common factor and leaves ``<M M~>_4 = (|U|^2 - |V|^2)/2`` non-zero.

        Where ``U`` or ``V`` is exactly zero (the input is equidistant from a whole family of motors) the
        output is NaN.
        """
        u, v = _split(self.coeffs)
        u = unit(u)
        v = unit(v)
        return Motor(_join(u, v))

    def canonical(self) -> "Motor":
        """Picks one of ``M`` and ``-M`` (the same rigid motion) by a fixed rule.

        Rule: the scalar coefficient ``alpha`` is made non-negative; where ``alpha == 0`` the first non-zero
        coefficient in motor order is made positive. For ``M = T_t R`` one has ``alpha = lam w /
        sqrt(lam^2 + |t|^2)``, so where ``w != 0`` this is the motor of the quaternion with ``w > 0`` (the one
        :func:`cga.pose_from_motor` returns). At ``w == 0`` exactly the two tie rules differ (motor order
        here, ``x, y, z`` in :func:`cga.canonical_quaternion`).
        """
        c = self.coeffs
        first = jnp.argmax(c != 0, axis=-1)
        lead = jnp.take_along_axis(c, first[..., None], axis=-1)
        return Motor(jnp.where(lead < 0, -c, c))

    def apply(self, points: Array, lam) -> Array:
        """Moves Euclidean points: ``down(M up(x) M~)``.

        Args:
          points: ``(*batch, 3)`` points in metres; batch axes broadcast against the motor's.
          lam: the 1D-Up radius used for ``up`` and ``down`` (scalar or broadcastable).

        Returns:
          ``(*batch, 3)``. For a rotor this is the rotation exactly; a translator moves points through
          the sphere, which equals the Euclidean translation only for points near the origin (relative to
          ``lam``): the 1D-Up distortion the paper discusses.
        """
        points = as_float(points)
        coeffs = self.coeffs.astype(jnp.result_type(self.coeffs, points))
        return down_vector(sandwich_vector(coeffs, up_vector(points, lam)), lam)


def as_motor(m) -> Motor:
    """``m`` if it is a :class:`Motor`, else ``Motor(m)`` for an array of shape ``(*batch, 8)``."""
    if isinstance(m, Motor):
        return m
    c = as_float(m)
    if c.ndim < 1 or c.shape[-1] != 8:
        raise ValueError(f"expected a Motor or an array of motor coefficients (*batch, 8), got shape {c.shape}")
    return Motor(c)
