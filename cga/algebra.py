"""The geometric algebra G(4,0): basis blades, the Cayley table and the products built on it.

Every basis vector ``e1 .. e4`` squares to ``+1``; ``e4`` is the paper's origin vector ``e``.
A multivector is an array ``(*batch, 16)`` of coefficients in the order

    1  e1 e2 e3 e4  e12 e13 e14 e23 e24 e34  e123 e124 e134 e234  e1234

(by grade, then lexicographically). The even subalgebra, where motors live, uses the paper's order

    1  e12 e13 e14 e23 e24 e34  e1234

Products are contractions with a table of signs (:data:`CAYLEY_TABLE`, computed once in NumPy),
evaluated as constant signed gathers (:func:`bilinear`) that XLA fuses into one pass over the batch.
"""

from __future__ import annotations

from typing import Sequence

import jax.numpy as jnp
import numpy as np

Array = jnp.ndarray

#: Blade names in the full multivector order.
BLADE_NAMES: tuple[str, ...] = (
    "1", "e1", "e2", "e3", "e4",
    "e12", "e13", "e14", "e23", "e24", "e34",
    "e123", "e124", "e134", "e234", "e1234",
)
#: Blade names in the paper's motor (even subalgebra) order.
MOTOR_BLADE_NAMES: tuple[str, ...] = ("1", "e12", "e13", "e14", "e23", "e24", "e34", "e1234")

#: Metric signature of G(4,0): the square of each basis vector.
METRIC: tuple[int, ...] = (1, 1, 1, 1)


def _bitmap(name: str) -> int:
    if name == "1":
        return 0
    return sum(1 << (int(c) - 1) for c in name[1:])


#: Bitmaps of the blades, in the full order.
BLADE_BITMAPS: tuple[int, ...] = tuple(_bitmap(n) for n in BLADE_NAMES)
#: Grade of each blade, in the full order.
BLADE_GRADES: tuple[int, ...] = tuple(bin(b).count("1") for b in BLADE_BITMAPS)
#: Positions of the motor blades inside the full order.
EVEN_INDICES: tuple[int, ...] = tuple(BLADE_NAMES.index(n) for n in MOTOR_BLADE_NAMES)
#: Positions of the odd blades (grades 1 and 3) inside the full order.
ODD_INDICES: tuple[int, ...] = tuple(i for i, g in enumerate(BLADE_GRADES) if g % 2 == 1)
#: Positions of the vectors e1, e2, e3, e4 inside the full order.
VECTOR_INDICES: tuple[int, ...] = (1, 2, 3, 4)


def _reordering_sign(a: int, b: int) -> int:
    """Sign of the permutation that sorts the factors of ``blade(a) * blade(b)``."""
    a >>= 1
    swaps = 0
    while a:
        swaps += bin(a & b).count("1")
        a >>= 1
    return -1 if swaps & 1 else 1


def _metric_factor(a: int, b: int) -> int:
    common, factor, i = a & b, 1, 0
    while common:
        if common & 1:
            factor *= METRIC[i]
        common >>= 1
        i += 1
    return factor


def _cayley_table() -> np.ndarray:
    """``(16, 16, 16)`` int8, read-only: ``[i, j, k]`` is the coefficient of blade ``k`` in ``blade_i * blade_j``.

    From the blade bitmaps (bit ``i`` set means ``e_{i+1}`` is a factor): the product of two blades is
    the blade of the XOR of their bitmaps, times the sign of the reordering (the parity of the
    transpositions that sort the factors) times the metric of the repeated factors (always ``+1`` here).
    """
    index = {b: k for k, b in enumerate(BLADE_BITMAPS)}
    table = np.zeros((16, 16, 16), dtype=np.int8)
    for i, a in enumerate(BLADE_BITMAPS):
        for j, b in enumerate(BLADE_BITMAPS):
            table[i, j, index[a ^ b]] = _reordering_sign(a, b) * _metric_factor(a, b)
    table.setflags(write=False)
    return table


#: ``(16, 16, 16)`` int8: ``blade_i * blade_j = sum_k CAYLEY_TABLE[i, j, k] blade_k``.
CAYLEY_TABLE: np.ndarray = _cayley_table()


def sub_table(left: Sequence[int], right: Sequence[int], out: Sequence[int]) -> np.ndarray:
    """The Cayley table restricted to blades ``left x right -> out`` (indices in the full order).

    Raises ``ValueError`` if the product of the chosen blades has components outside ``out``: a
    restricted product must be exact, never a silent truncation.
    """
    full = CAYLEY_TABLE[np.ix_(left, right)]  # (len(left), len(right), 16)
    outside = np.setdiff1d(np.arange(16), np.asarray(out))
    if np.any(full[..., outside]):
        raise ValueError(f"product of blades {left} x {right} leaves the output blades {out}")
    table = np.ascontiguousarray(full[..., list(out)])
    table.setflags(write=False)
    return table


#: ``(8, 8, 8)``: the even subalgebra's table in motor order.
EVEN_CAYLEY_TABLE: np.ndarray = sub_table(EVEN_INDICES, EVEN_INDICES, EVEN_INDICES)


def _signed_permutations(table: np.ndarray) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """Rows of a blade table as signed gathers: ``[(i, j_of_k (p,), sign_of_k (p,)), ...]``.

    For blades, ``blade_i * blade_j`` is a single blade, so for fixed ``i`` each output ``k`` receives at
    most one ``j``; rows without any term are omitted.
    """
    rows = []
    for i in range(table.shape[0]):
        nz = [np.flatnonzero(table[i, :, k]) for k in range(table.shape[2])]
        if any(len(j) > 1 for j in nz):
            raise ValueError("not a blade table: one left blade maps two right blades onto one output")
        if not any(len(j) for j in nz):
            continue
        index = np.array([j[0] if len(j) else 0 for j in nz])
        sign = np.array([table[i, j[0], k] if len(j) else 0 for k, j in enumerate(nz)], dtype=np.int8)
        rows.append((i, index, sign))
    return rows


def bilinear(a: Array, b: Array, table: np.ndarray) -> Array:
    """Contracts ``a (*, n) x b (*, m)`` with a blade sign table ``(n, m, p)`` into ``(*, p)``.

    ``out[..., k] = sum_ij table[i, j, k] a[..., i] b[..., j]``; batch axes broadcast; the dtype is that
    of the inputs. A blade table holds only signs, and for a fixed left blade it is a signed permutation
    of the right blades (a product of two blades is one blade), so the contraction is evaluated as
    ``sum_i a[..., i] * (sign_i * b[..., index_i])`` with one constant signed gather per row of the table
    (see :func:`_signed_permutations`): XLA fuses it into a single pass over the batch that reads each
    operand once, exactly equal to the dense einsum and an order of magnitude faster.
    """
    n, m, p = table.shape
    if a.shape[-1] != n or b.shape[-1] != m:
        raise ValueError(f"expected operands (*, {n}) and (*, {m}), got {a.shape} and {b.shape}")
    dtype = jnp.result_type(a, b)
    shape = jnp.broadcast_shapes(a.shape[:-1], b.shape[:-1]) + (p,)
    acc = None
    for i, index, sign in _signed_permutations(table):
        term = a[..., i : i + 1] * (b[..., index] * sign.astype(dtype))
        acc = term if acc is None else acc + term
    if acc is None:
        return jnp.zeros(shape, dtype)
    return jnp.broadcast_to(acc.astype(dtype), shape)


def geometric_product(a: Array, b: Array) -> Array:
    """Geometric product of two multivectors.

    Args:
      a, b: ``(*batch, 16)`` coefficients in the full order; batch axes broadcast.

    Returns:
      ``(*batch, 16)``: ``a b``.
    """
    a, b = jnp.asarray(a), jnp.asarray(b)
    return bilinear(a, b, CAYLEY_TABLE)


def even_product(a: Array, b: Array) -> Array:
    """Geometric product of two even multivectors given in motor order ``(*batch, 8)``."""
    a, b = jnp.asarray(a), jnp.asarray(b)
    return bilinear(a, b, EVEN_CAYLEY_TABLE)


_REVERSE_SIGNS = tuple(-1 if (g * (g - 1) // 2) % 2 else 1 for g in BLADE_GRADES)
_EVEN_REVERSE_SIGNS = tuple(_REVERSE_SIGNS[i] for i in EVEN_INDICES)


def reverse(a: Array) -> Array:
    """Reverse ``a~`` of a multivector ``(*batch, 16)``: grade ``k`` is multiplied by ``(-1)^(k(k-1)/2)``."""
    a = jnp.asarray(a)
    return a * jnp.asarray(_REVERSE_SIGNS, dtype=a.dtype)


def even_reverse(a: Array) -> Array:
    """Reverse of an even multivector in motor order ``(*batch, 8)`` (bivectors change sign)."""
    a = jnp.asarray(a)
    return a * jnp.asarray(_EVEN_REVERSE_SIGNS, dtype=a.dtype)


def grade(a: Array, k: int) -> Array:
    """Grade-``k`` part ``<a>_k`` of a multivector ``(*batch, 16)``, as a full ``(*batch, 16)`` array.

    Raises ``ValueError`` for ``k`` outside ``0..4``.
    """
    if k not in range(5):
        raise ValueError(f"grade k must be one of 0..4 in G(4,0), got {k!r}")
    a = jnp.asarray(a)
    mask = jnp.asarray([g == k for g in BLADE_GRADES], dtype=a.dtype)
    return a * mask


def even_to_full(m: Array) -> Array:
    """Embeds an even multivector ``(*batch, 8)`` (motor order) into the full order ``(*batch, 16)``."""
    m = jnp.asarray(m)
    full = jnp.zeros(m.shape[:-1] + (16,), m.dtype)
    return full.at[..., list(EVEN_INDICES)].set(m)


def full_to_even(x: Array) -> Array:
    """The even part of a multivector ``(*batch, 16)``, in motor order ``(*batch, 8)``."""
    x = jnp.asarray(x)
    return x[..., list(EVEN_INDICES)]
