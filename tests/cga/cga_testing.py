"""The shared kit of ``tests/cga``: one seeded sampler, one batch-shape decorator, independent references.

- :class:`Sampler` draws every random input the tests use (unit quaternions, positions, ``lam``, motors
  ``cga.motor_from_pose(position, quaternion, lam)``, general even elements, full multivectors) as NumPy
  arrays of one dtype, from a seed. The ``sample`` fixture (``conftest.py``) seeds it from the test's node
  id, so a failing case reruns with the same numbers, and runs the test in float32 and float64.
- :func:`batch_shapes` runs a test once per batch shape, passed as ``batch_shape``: inputs are
  ``(*batch_shape, n)``, so every property is checked with and without leading batch axes.
- References that share no code with ``cga``: the ``clifford`` package for products, reverses, grades
  and sandwiches (its ``Cl(4)`` is G(4,0)); SciPy's ``Rotation`` for rotations; and the documented
  conventions written out below by blade *name* (the orders are spelled here, not read from ``cga``).
- :func:`jitted` is ``jax.jit`` memoised per function: the tests call ``cga`` through it so that each
  (function, shape, dtype) compiles once per session. Eager dispatch compiles every primitive for every
  new shape, about three times the cost of one jit compilation here; a few tests check eager == jit.
"""

from __future__ import annotations

import functools
from typing import Callable, NamedTuple, Sequence

import clifford
import jax
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import cga

# ---------------------------------------------------------------------------------------------------------
# Batch shapes and dtypes

#: The default batch shapes: none, a single one, a plain batch, two batch axes.
BATCH_SHAPES: tuple[tuple[int, ...], ...] = ((), (1,), (3,), (2, 4))
#: The dtypes every sampled test runs in (the ``dtype`` fixture).
DTYPES = (np.float32, np.float64)


def shape_id(shape: Sequence[int]) -> str:
    """``()`` -> ``"batch=()"``, ``(2, 4)`` -> ``"batch=2x4"``: readable test ids."""
    return "batch=" + ("x".join(str(n) for n in shape) if shape else "()")


def batch_shapes(*shapes: Sequence[int]):
    """Decorator: runs the test once per batch shape (default :data:`BATCH_SHAPES`) as ``batch_shape``.

    ``@batch_shapes((), (1,), (3,), (2, 4))`` on ``def test_x(sample, batch_shape)`` gives four cases (times
    the two dtypes of ``sample``), each drawing inputs of shape ``(*batch_shape, n)``.
    """
    chosen = [tuple(s) for s in (shapes or BATCH_SHAPES)]
    return pytest.mark.parametrize("batch_shape", chosen, ids=[shape_id(s) for s in chosen])


def only_dtypes(*dtypes):
    """Decorator: narrows the ``dtype`` fixture (and so ``sample``) to the given dtypes."""
    return pytest.mark.parametrize("dtype", dtypes, indirect=True, ids=[np.dtype(d).name for d in dtypes])


@functools.cache
def jitted(fn: Callable) -> Callable:
    """``jax.jit(fn)``, one per function for the whole session (compiled once per shape and dtype)."""
    return jax.jit(fn)


# ---------------------------------------------------------------------------------------------------------
# The sampler


class Pose(NamedTuple):
    """A camera-to-world pose: ``position (*batch, 3)`` metres, unit ``quaternion (*batch, 4)``, ``lam``."""

    position: np.ndarray
    quaternion: np.ndarray
    lam: np.ndarray

    def motor(self) -> cga.Motor:
        """``cga.motor_from_pose(position, quaternion, lam)``."""
        return jitted(cga.motor_from_pose)(self.position, self.quaternion, self.lam)


class Sampler:
    """Seeded random inputs of ``cga``, all NumPy arrays of one floating ``dtype``.

    Every method takes ``batch_shape`` first and returns ``(*batch_shape, n)`` arrays (``lam`` is
    ``batch_shape`` itself; a scalar ``lam`` is a 0-d array, so ``jit`` never retraces on its value).
    Draws come from ``numpy.random.default_rng(seed)`` in float64 and are cast at the end, so both dtypes
    of one seed see the same numbers.
    """

    #: ``lam`` is log-uniform in this range (metres).
    LAM_RANGE = (0.5, 200.0)

    def __init__(self, seed: int, dtype=np.float64):
        self.seed = int(seed)
        self.dtype = np.dtype(dtype)
        self.rng = np.random.default_rng(self.seed)

    def __repr__(self) -> str:
        return f"Sampler(seed={self.seed}, dtype={self.dtype.name})"

    def _cast(self, x) -> np.ndarray:
        return np.asarray(x, np.float64).astype(self.dtype)

    def normal(self, batch_shape: Sequence[int], n: int, scale: float = 1.0) -> np.ndarray:
        """Independent standard normal entries times ``scale``: ``(*batch_shape, n)``."""
        return self._cast(scale * self.rng.normal(size=tuple(batch_shape) + (n,)))

    def quaternion(self, batch_shape: Sequence[int]) -> np.ndarray:
        """Unit quaternions ``(w, x, y, z)``, uniform on the 3-sphere (so ``w`` takes both signs)."""
        q = self.rng.normal(size=tuple(batch_shape) + (4,))
        return self._cast(q / np.linalg.norm(q, axis=-1, keepdims=True))

    def lam(self, batch_shape: Sequence[int] = ()) -> np.ndarray:
        """1D-Up radii ``lam > 0`` (metres), log-uniform in :attr:`LAM_RANGE`: shape ``batch_shape``."""
        lo, hi = np.log(self.LAM_RANGE[0]), np.log(self.LAM_RANGE[1])
        return self._cast(np.exp(self.rng.uniform(lo, hi, size=tuple(batch_shape))))

    def position(self, batch_shape: Sequence[int], lam, max_ratio: float = 1.0) -> np.ndarray:
        """Points (metres): a uniform direction times a distance uniform in ``[0, max_ratio * lam]``.

        Distances are measured in units of ``lam`` because the 1D-Up map's conditioning is: points far
        beyond ``lam`` sit near the pole ``-e4`` (the point at infinity).
        """
        direction = self.rng.normal(size=tuple(batch_shape) + (3,))
        direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
        lam = np.asarray(lam, np.float64)[..., None]
        return self._cast(direction * lam * self.rng.uniform(0.0, max_ratio, size=tuple(batch_shape) + (1,)))

    def pose(self, batch_shape: Sequence[int], lam=None, max_ratio: float = 1.0) -> Pose:
        """A random :class:`Pose`; ``lam`` is drawn (a scalar) unless given."""
        lam = self.lam() if lam is None else self._cast(lam)
        return Pose(self.position(batch_shape, lam, max_ratio), self.quaternion(batch_shape), lam)

    def motor(self, batch_shape: Sequence[int], lam=None, max_ratio: float = 1.0) -> cga.Motor:
        """A valid motor ``cga.motor_from_pose(position, quaternion, lam)`` of a random pose."""
        return self.pose(batch_shape, lam, max_ratio).motor()

    def even(self, batch_shape: Sequence[int]) -> np.ndarray:
        """General even elements, raw 8-vectors in motor order (e.g. a network's outputs)."""
        return self.normal(batch_shape, 8)

    def multivector(self, batch_shape: Sequence[int]) -> np.ndarray:
        """General multivectors ``(*batch_shape, 16)`` in the full order."""
        return self.normal(batch_shape, 16)


# ---------------------------------------------------------------------------------------------------------
# Assertions


def tolerance(dtype, ulps: float = 64.0, scale: float = 1.0) -> float:
    """``ulps * eps(dtype) * scale``: an absolute tolerance for values of magnitude ``scale``."""
    return float(ulps * np.finfo(np.dtype(dtype)).eps * scale)


def assert_close(actual, desired, dtype, *, ulps: float = 64.0, scale: float | None = None) -> None:
    """``actual`` has the shape of ``desired`` and equals it to ``tolerance(dtype, ulps, scale)``.

    ``scale`` defaults to ``max(1, max |desired|)``; ``ulps=0`` asks for exact equality. Where ``actual`` is
    a JAX array (an output of ``cga``) its dtype must be ``dtype``: every such comparison also checks that
    the function kept float32 or float64. NumPy ``actual`` (computed by a reference from ``cga`` outputs)
    is only compared.
    """
    if isinstance(actual, cga.Motor):
        actual = actual.coeffs
    actual_np = np.asarray(actual)
    if isinstance(actual, jax.Array):
        assert actual_np.dtype == np.dtype(dtype), f"dtype {actual_np.dtype}, expected {np.dtype(dtype)}"
    desired = np.asarray(desired, np.float64)
    if desired.ndim:
        assert actual_np.shape == desired.shape, f"shape {actual_np.shape}, expected {desired.shape}"
    if scale is None:
        scale = max(1.0, float(np.max(np.abs(desired)))) if desired.size else 1.0
    np.testing.assert_allclose(actual_np.astype(np.float64), desired, rtol=0, atol=tolerance(dtype, ulps, scale))


def assert_same_rotation(actual, desired, dtype, *, ulps: float = 64.0) -> None:
    """Unit quaternions equal up to their sign (``q`` and ``-q`` are one rotation), entry by entry."""
    actual_np, desired = np.asarray(actual, np.float64), np.asarray(desired, np.float64)
    if isinstance(actual, jax.Array):
        assert actual.dtype == np.dtype(dtype), f"dtype {actual.dtype}, expected {np.dtype(dtype)}"
    sign = np.where(np.sum(actual_np * desired, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    assert_close(actual_np * sign, desired, dtype, ulps=ulps)


# ---------------------------------------------------------------------------------------------------------
# Independent references: the documented conventions, clifford and SciPy

#: The full multivector order, as documented.
FULL_BLADES = (
    "1", "e1", "e2", "e3", "e4", "e12", "e13", "e14", "e23", "e24", "e34",
    "e123", "e124", "e134", "e234", "e1234",
)
#: The motor order, as documented.
MOTOR_BLADES = ("1", "e12", "e13", "e14", "e23", "e24", "e34", "e1234")

LAYOUT, _ = clifford.Cl(4)  # G(4,0): e1..e4 square to +1


def blade_tuple(name: str) -> tuple[int, ...]:
    """``"e134"`` -> ``(1, 3, 4)``, ``"1"`` -> ``()``."""
    return () if name == "1" else tuple(int(c) for c in name[1:])


_CLIFFORD_POSITION = np.array([LAYOUT.bladeTupList.index(blade_tuple(n)) for n in FULL_BLADES])
_FULL_POSITION_OF_MOTOR = np.array([FULL_BLADES.index(n) for n in MOTOR_BLADES])


def to_clifford(x) -> clifford.MultiVector:
    """One multivector ``(16,)`` in our full order -> a clifford MultiVector (placed by blade name)."""
    value = np.zeros(16)
    value[_CLIFFORD_POSITION] = np.asarray(x, np.float64)
    return clifford.MultiVector(LAYOUT, value)


def from_clifford(mv: clifford.MultiVector) -> np.ndarray:
    """A clifford MultiVector -> ``(16,)`` float64 in our full order."""
    return np.asarray(mv.value, np.float64)[_CLIFFORD_POSITION]


def motor_to_full(m) -> np.ndarray:
    """Motor-order 8-vectors ``(*, 8)`` -> full-order multivectors ``(*, 16)`` (by blade name)."""
    m = np.asarray(m, np.float64)
    out = np.zeros(m.shape[:-1] + (16,))
    out[..., _FULL_POSITION_OF_MOTOR] = m
    return out


def full_to_motor(x) -> np.ndarray:
    """Full-order ``(*, 16)`` -> motor order ``(*, 8)`` (the even blades only, by name)."""
    return np.asarray(x, np.float64)[..., _FULL_POSITION_OF_MOTOR]


def clifford_map(fn: Callable[..., clifford.MultiVector], *arrays) -> np.ndarray:
    """Applies ``fn`` to clifford MultiVectors element by element over broadcast batch axes.

    Each array is ``(*batch, 16)`` in our full order; returns ``(*batch, 16)`` float64.
    """
    arrays = [np.asarray(a, np.float64) for a in arrays]
    batch = np.broadcast_shapes(*(a.shape[:-1] for a in arrays))
    arrays = [np.broadcast_to(a, batch + (16,)) for a in arrays]
    out = np.zeros(batch + (16,))
    for index in np.ndindex(*batch):
        out[index] = from_clifford(fn(*(to_clifford(a[index]) for a in arrays)))
    return out


def clifford_product(a, b) -> np.ndarray:
    """``a b`` by clifford, ``(*batch, 16)``."""
    return clifford_map(lambda x, y: x * y, a, b)


def clifford_sandwich(m, x) -> np.ndarray:
    """``m x m~`` by clifford, ``(*batch, 16)``."""
    return clifford_map(lambda u, v: u * v * ~u, m, x)


def vector16(v) -> np.ndarray:
    """Coefficients on ``e1..e4`` (``(*, 4)``) or ``e1..e3`` (``(*, 3)``) as full multivectors."""
    v = np.asarray(v, np.float64)
    out = np.zeros(v.shape[:-1] + (16,))
    for k in range(v.shape[-1]):
        out[..., FULL_BLADES.index(f"e{k + 1}")] = v[..., k]
    return out


def rotor_reference(q) -> np.ndarray:
    """The documented rotor ``w - x e23 + y e13 - z e12`` of quaternions ``(*, 4)``, full order ``(*, 16)``."""
    q = np.asarray(q, np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    out = np.zeros(q.shape[:-1] + (16,))
    for name, coefficient in (("1", q[..., 0]), ("e23", -q[..., 1]), ("e13", q[..., 2]), ("e12", -q[..., 3])):
        out[..., FULL_BLADES.index(name)] = coefficient
    return out


def translator_reference(t, lam) -> np.ndarray:
    """The documented ``T_t = (lam + t e4) / sqrt(lam^2 + |t|^2)``, full order ``(*, 16)``.

    ``t e4`` is built by clifford from the vectors ``t`` and ``e4``, not from a blade table.
    """
    t = np.asarray(t, np.float64)
    lam = np.asarray(lam, np.float64)
    lam_b = np.broadcast_to(lam, t.shape[:-1])
    e4 = vector16(np.array([0.0, 0.0, 0.0, 1.0]))
    t_e4 = clifford_product(vector16(t), e4)
    out = t_e4.copy()
    out[..., 0] += lam_b
    return out / np.sqrt(lam_b**2 + np.sum(t * t, axis=-1))[..., None]


def motor_reference(position, quaternion, lam) -> np.ndarray:
    """``T_t R`` from the documented formulas and clifford's product, motor order ``(*, 8)``."""
    full = clifford_product(translator_reference(position, lam), rotor_reference(quaternion))
    return full_to_motor(full)


def up_reference(x, lam) -> np.ndarray:
    """1D-Up as a geometric construction: the inverse stereographic projection from the pole ``-e4``.

    The point ``p = (x / lam, 0)`` of the equatorial plane is joined to the pole ``s = (0, 0, 0, -1)``;
    the line ``s + k (p - s)`` meets the unit sphere again at ``k = 2 / |p - s|^2``. Returns ``(*, 4)``
    coefficients on ``e1..e4``.
    """
    x = np.asarray(x, np.float64)
    lam = np.asarray(lam, np.float64)[..., None]
    p = np.concatenate([x / lam, np.zeros(x.shape[:-1] + (1,))], axis=-1)
    s = np.array([0.0, 0.0, 0.0, -1.0])
    k = 2.0 / np.sum((p - s) ** 2, axis=-1, keepdims=True)
    return s + k * (p - s)


def scipy_rotation(q) -> Rotation:
    """SciPy rotation of our quaternions ``(w, x, y, z)`` (SciPy is scalar-last)."""
    q = np.asarray(q, np.float64)
    return Rotation.from_quat(np.ascontiguousarray(q.reshape(-1, 4)[:, [1, 2, 3, 0]]))


def scipy_apply(q, v) -> np.ndarray:
    """``Rotation.from_quat(q).apply(v)`` over broadcast batch axes: ``(*, 4)`` and ``(*, 3)`` -> ``(*, 3)``."""
    q, v = np.asarray(q, np.float64), np.asarray(v, np.float64)
    batch = np.broadcast_shapes(q.shape[:-1], v.shape[:-1])
    q, v = np.broadcast_to(q, batch + (4,)).copy(), np.broadcast_to(v, batch + (3,)).copy()
    return scipy_rotation(q).apply(v.reshape(-1, 3)).reshape(batch + (3,))


def canonical_reference(q) -> np.ndarray:
    """The documented canonical sign of quaternions ``(*, 4)`` (SciPy's ``as_quat(canonical=True)`` rule):
    ``q`` if its first non-zero component (``w``, then ``x``, ``y``, ``z``; ``-0.0`` counts as zero) is
    positive, else ``-q``. NumPy negation, so the result is bitwise ``q`` or ``-q``; ``q = 0`` stays."""
    q = np.asarray(q)
    nonzero = q != 0
    lead = np.take_along_axis(q, np.argmax(nonzero, axis=-1)[..., None], axis=-1)
    return np.where(lead < 0, -q, q)


def scipy_quaternion(rotation: Rotation, batch_shape: Sequence[int]) -> np.ndarray:
    """SciPy rotations back to our ``(w, x, y, z)``, reshaped to ``(*batch_shape, 4)``."""
    return rotation.as_quat()[:, [3, 0, 1, 2]].reshape(tuple(batch_shape) + (4,))


# ---------------------------------------------------------------------------------------------------------
# Spin(4) = S^3 x S^3: the quaternion pair of a motor, bivectors and the exponential series, by clifford

#: The bivector order, as documented: the motor order without ``1`` and ``e1234``.
BIVECTOR_BLADES = ("e12", "e13", "e14", "e23", "e24", "e34")
#: The quaternion basis of each half, as documented: ``(1, e12, e13, e23)``.
HALF_BLADES = ("1", "e12", "e13", "e23")


@functools.cache
def _quaternion_pair_matrix() -> np.ndarray:
    """``(8, 8)``: motor-order coefficients of ``P+ U + P- V`` (``P+- = (1 +- e1234)/2``) from ``[U, V]``.

    Built by clifford's product from the blade names; the coefficient norm is ``(|U|^2 + |V|^2)/2``, so the
    matrix is ``1/sqrt(2)`` times an orthogonal one and its inverse is twice its transpose.
    """
    one, pseudo = np.zeros(16), np.zeros(16)
    one[0], pseudo[FULL_BLADES.index("e1234")] = 1.0, 1.0
    columns = []
    for sign in (1.0, -1.0):
        projector = to_clifford(0.5 * (one + sign * pseudo))
        for name in HALF_BLADES:
            blade = np.zeros(16)
            blade[FULL_BLADES.index(name)] = 1.0
            columns.append(full_to_motor(from_clifford(projector * to_clifford(blade))))
    matrix = np.stack(columns, axis=-1)
    matrix.setflags(write=False)
    return matrix


def motor_from_pair(u, v) -> np.ndarray:
    """``P+ U + P- V`` for quaternions ``(*, 4)`` on ``(1, e12, e13, e23)``: motor order ``(*, 8)``, float64."""
    uv = np.concatenate([np.asarray(u, np.float64), np.asarray(v, np.float64)], axis=-1)
    return uv @ _quaternion_pair_matrix().T


def pair_from_motor(m) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`motor_from_pair`: motor-order ``(*, 8)`` -> ``(U, V)``, each ``(*, 4)``, float64."""
    uv = np.asarray(m, np.float64) @ (2.0 * _quaternion_pair_matrix())
    return uv[..., :4], uv[..., 4:]


def half_angles(m) -> np.ndarray:
    """The angles ``atan2(|x|, w)`` in ``[0, pi]`` of the two halves of motors ``(*, 8)``: ``(*, 2)``, float64."""
    angles = [np.arctan2(np.linalg.norm(q[..., 1:], axis=-1), q[..., 0]) for q in pair_from_motor(m)]
    return np.stack(angles, axis=-1)


def spin4_motor(sample: Sampler, batch_shape: Sequence[int]) -> np.ndarray:
    """Motors uniform on ``Spin(4)`` (independent uniform halves), motor order, in ``sample``'s dtype.

    :meth:`Sampler.motor` draws only poses with ``|t| <= lam``, a part of ``Spin(4)``; these cover all of it.
    """
    return sample._cast(motor_from_pair(sample.quaternion(batch_shape), sample.quaternion(batch_shape)))


def bivector_to_full(b) -> np.ndarray:
    """Bivector coefficients ``(*, 6)`` (documented order) -> full multivectors ``(*, 16)``, by blade name."""
    b = np.asarray(b, np.float64)
    out = np.zeros(b.shape[:-1] + (16,))
    for k, name in enumerate(BIVECTOR_BLADES):
        out[..., FULL_BLADES.index(name)] = b[..., k]
    return out


def full_to_bivector(x) -> np.ndarray:
    """Full multivectors ``(*, 16)`` -> their ``(*, 6)`` bivector coefficients (other grades dropped)."""
    x = np.asarray(x, np.float64)
    return np.stack([x[..., FULL_BLADES.index(name)] for name in BIVECTOR_BLADES], axis=-1)


def _series_exp(x: clifford.MultiVector, terms: int = 24) -> clifford.MultiVector:
    """``sum_k x^k / k!`` by clifford's products, ``x`` first scaled by ``2^-s`` below coefficient norm 1/2 and
    the sum then squared ``s`` times."""
    squarings = max(0, int(np.ceil(np.log2(max(float(np.linalg.norm(x.value)), 1e-300) / 0.5))))
    x = x * (0.5**squarings)
    term, total = 1.0 + 0.0 * x, 1.0 + 0.0 * x
    for k in range(1, terms):
        term = term * x * (1.0 / k)
        total = total + term
    for _ in range(squarings):
        total = total * total
    return total


def exp_reference(b) -> np.ndarray:
    """``exp(B)`` of bivectors ``(*, 6)`` as the power series of clifford's geometric product: motor order
    ``(*, 8)``, float64 (no closed form, no quaternion split)."""
    return full_to_motor(clifford_map(_series_exp, bivector_to_full(b)))
