"""Spin(4) as a manifold: exp and log against clifford's power series and SciPy's rotations, geodesics
against SciPy's slerp and the half angles, the weighted mean against a numerical minimiser."""

from __future__ import annotations

import jax
import numpy as np
import pytest
import scipy.optimize
from cga_testing import (
    FULL_BLADES,
    assert_close,
    batch_shapes,
    bivector_to_full,
    clifford_map,
    exp_reference,
    full_to_bivector,
    full_to_motor,
    half_angles,
    jitted,
    motor_from_pair,
    motor_to_full,
    pair_from_motor,
    scipy_quaternion,
    scipy_rotation,
    spin4_motor,
    tolerance,
    vector16,
)
from scipy.spatial.transform import Rotation, Slerp

import cga


def _on_arrays(compiled):
    """``compiled`` called with every Motor argument as its coefficient array: one compilation per shape and
    dtype, whichever of the two forms the caller has."""
    return lambda *args, **kwargs: compiled(*(a.coeffs if isinstance(a, cga.Motor) else a for a in args), **kwargs)


exp = _on_arrays(jitted(cga.exp))
log = _on_arrays(jitted(cga.log))
interpolate = _on_arrays(jitted(cga.interpolate))
align = _on_arrays(jitted(cga.align))
mean = _on_arrays(jax.jit(cga.mean, static_argnames="axis"))
jac_exp = jitted(jax.vmap(jax.jacfwd(lambda b: cga.exp(b).coeffs)))
jac_log = jitted(jax.vmap(jax.jacrev(cga.log)))
ONE = np.eye(8)[0]
#: The number of inputs of a mean, and the ``t`` of a path (``(6, 1)``, against motors ``(4,)``).
N = 6
T6 = np.linspace(0.0, 1.0, 6)[:, None]
#: ``(8, 6)``: bivector coefficients into the motor order (rows ``e12 .. e34``).
EMBED = np.eye(8)[:, 1:7]


def _unit(q) -> np.ndarray:
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _relative(a, b) -> np.ndarray:
    """``a~ b`` by clifford, motor order ``(*, 8)``."""
    return full_to_motor(clifford_map(lambda x, y: ~x * y, motor_to_full(a), motor_to_full(b)))


def _product(a, b) -> np.ndarray:
    """``a b`` by clifford, motor order ``(*, 8)``."""
    return full_to_motor(clifford_map(lambda x, y: x * y, motor_to_full(a), motor_to_full(b)))


def _norm_defect(m) -> np.ndarray:
    """``M M~ - 1`` by clifford, motor order (zero exactly for a valid motor)."""
    return full_to_motor(clifford_map(lambda x: x * ~x, motor_to_full(m))) - ONE


def _pure(sample, batch_shape, max_angle) -> np.ndarray:
    """Pure quaternions ``(*, 4)`` (scalar part 0): a uniform axis times a norm uniform in ``[0, max_angle)``."""
    axis = sample.quaternion(batch_shape) * np.array([0, 1, 1, 1], sample.dtype)
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    return sample._cast(axis * sample.rng.uniform(0, max_angle, size=tuple(batch_shape) + (1,)))


def _principal_bivector(sample, batch_shape, max_angle=3.0) -> np.ndarray:
    """Bivectors ``P+ u + P- v`` ``(*, 6)`` whose half angles ``|u|, |v|`` are below ``max_angle``."""
    full = motor_from_pair(_pure(sample, batch_shape, max_angle), _pure(sample, batch_shape, max_angle))
    assert np.all(full[..., [0, 7]] == 0)
    return sample._cast(full[..., 1:7])


def _cluster(sample, batch_shape, n, spread=0.3) -> np.ndarray:
    """``n`` motors ``(n, *batch, 8)`` near one random motor, each with a random global sign."""
    centre = [sample.quaternion(batch_shape) for _ in range(2)]
    halves = [c + spread * sample.rng.normal(size=(n,) + c.shape) for c in centre]
    halves = [_unit(h) for h in halves]
    signs = sample.rng.choice([-1.0, 1.0], size=(n,) + tuple(batch_shape) + (1,))
    return sample._cast(signs * motor_from_pair(*halves))


# Shapes are chosen from a few (``()``, ``(2, 4)``, ``(4,)`` with ``t`` of shape ``(6, 1)``, ``N = 6``
# inputs to a mean) so that each jitted function compiles only a few times per dtype.


# --- exp -------------------------------------------------------------------------------------------------


@pytest.mark.slow
@batch_shapes((), (2, 4))
def test_exp_is_the_power_series_of_the_geometric_product(sample, batch_shape):
    # Norms from 1e-7 (the series branch) to about 5 (beyond a half turn in each half).
    b = sample.normal(batch_shape, 6)
    b *= sample._cast(10.0 ** sample.rng.uniform(-7, 0.4, size=tuple(batch_shape) + (1,)))
    assert_close(exp(b), exp_reference(b), sample.dtype)


@batch_shapes((), (2, 4))
def test_exp_of_zero_is_the_identity(dtype, batch_shape):
    assert_close(exp(np.zeros(batch_shape + (6,), dtype)), np.broadcast_to(ONE, batch_shape + (8,)), dtype, ulps=0)


def test_exp_is_a_valid_motor(sample):
    m = exp(sample.normal((2, 4), 6, scale=4.0))
    assert_close(_norm_defect(m.coeffs), np.zeros((2, 4, 8)), sample.dtype)


def test_exp_of_minus_half_the_angle_times_the_axis_dual_is_the_rotor_of_scipys_rotation(sample):
    # Rotation by theta about n: B = -theta/2 n I3 (I3 = e123), built by clifford from the vector n.
    axis = sample.quaternion((2, 4))[..., 1:]
    rotvec = axis / np.linalg.norm(axis, axis=-1, keepdims=True) * sample.rng.uniform(0, 3.1, (2, 4, 1))
    i3 = np.zeros(16)
    i3[FULL_BLADES.index("e123")] = 1.0
    b = full_to_bivector(clifford_map(lambda n, i: -0.5 * n * i, vector16(rotvec), i3))
    q = scipy_quaternion(Rotation.from_rotvec(rotvec.reshape(-1, 3).astype(np.float64)), (2, 4))
    rotor = jitted(cga.rotor_from_quaternion)(q.astype(sample.dtype))
    assert_close(exp(sample._cast(b)), rotor.coeffs, sample.dtype)


# --- log -------------------------------------------------------------------------------------------------


@batch_shapes((), (2, 4))
def test_log_inverts_exp_on_the_principal_branch(sample, batch_shape):
    b = _principal_bivector(sample, batch_shape)
    assert_close(log(exp(b)), b, sample.dtype, ulps=256)


@batch_shapes((), (2, 4))
def test_exp_inverts_log(sample, batch_shape):
    for m in (spin4_motor(sample, batch_shape), sample.motor(batch_shape).coeffs):
        assert_close(exp(log(m)), np.asarray(m, np.float64), sample.dtype)


def test_log_halves_have_the_half_angles_of_the_motor_in_zero_to_pi(sample):
    # B^2 = -P+ |u|^2 - P- |v|^2 (clifford): |u|, |v| must be the angles atan2(|x|, w) of the halves.
    m = spin4_motor(sample, (2, 4))
    square = clifford_map(lambda x: x * x, bivector_to_full(log(m)))
    s, p = square[..., 0], square[..., FULL_BLADES.index("e1234")]
    norms = np.sqrt(np.maximum(np.stack([-(s + p), -(s - p)], axis=-1), 0))
    expected = half_angles(m)
    assert_close(np.stack([np.cos(norms), np.sin(norms)]), np.stack([np.cos(expected), np.sin(expected)]),
                 sample.dtype, ulps=256)


def test_log_at_a_half_turn_of_a_half_is_pi_e12_on_that_half(dtype):
    minus_one = -ONE.astype(dtype)  # U = V = -1
    minus_i = np.array([0, 0, 0, 0, 0, 0, 0, -1], dtype)  # U = -1, V = 1
    assert_close(log(minus_one), [np.pi, 0, 0, 0, 0, 0], dtype, ulps=4)
    assert_close(log(minus_i), [np.pi / 2, 0, 0, 0, 0, -np.pi / 2], dtype, ulps=4)
    assert_close(exp(log(minus_one)), minus_one, dtype)
    assert_close(exp(log(minus_i)), minus_i, dtype)


def test_log_of_an_unnormalised_even_element_is_the_log_of_its_projection(sample):
    raw = sample.even((2, 4))
    assert_close(log(raw), log(jitted(cga.Motor.normalize)(cga.Motor(raw))), sample.dtype, ulps=16, scale=np.pi)


def test_log_of_a_zero_half_is_nan(dtype):
    assert np.all(np.isnan(np.asarray(log(np.array([0.5, 0, 0, 0, 0, 0, 0, 0.5], dtype)))))  # V = 0


@pytest.mark.slow
def test_jacobians_are_exact_at_the_identity_and_accurate_near_it_under_jit_and_vmap(sample):
    # Norms straddle the series branches. Reference: central differences of clifford's series (h = 1e-5).
    # exp (forward mode) must match them; log (reverse mode) must invert them, J_log(exp B) J_exp(B) == 1,
    # and ignore the scale of each half, J_log(M) (P+- M) == 0. At 0 both are the embedding exactly.
    norms = np.array([0.0, 1e-7, 1e-3, 3e-2, 0.3, 2.0])
    b = sample.normal((6,), 6).astype(np.float64)
    b *= (norms / np.linalg.norm(b, axis=-1))[:, None]
    h = 1e-5
    j_fd = np.stack([(exp_reference(b + h * e) - exp_reference(b - h * e)) / (2 * h) for e in np.eye(6)], -1)
    m = exp_reference(b)
    j_exp = jac_exp(sample._cast(b))
    j_log = jac_log(sample._cast(m))
    assert_close(j_exp[0], EMBED, sample.dtype, ulps=0)
    assert_close(j_log[0], EMBED.T, sample.dtype, ulps=0)
    atol = max(1e-8, tolerance(sample.dtype, 256))
    np.testing.assert_allclose(np.asarray(j_exp, np.float64), j_fd, atol=atol, rtol=0)
    u, v = pair_from_motor(m)
    scalings = np.stack([motor_from_pair(u, 0 * v), motor_from_pair(0 * u, v)], axis=-1)
    j_log = np.asarray(j_log, np.float64)
    np.testing.assert_allclose(j_log @ j_fd, np.broadcast_to(np.eye(6), (6, 6, 6)), atol=atol, rtol=0)
    np.testing.assert_allclose(j_log @ scalings, 0, atol=atol, rtol=0)


# --- interpolate and align -------------------------------------------------------------------------------


@batch_shapes((), (2, 4))
def test_interpolate_starts_at_a_and_ends_at_b(sample, batch_shape):
    a, b = spin4_motor(sample, batch_shape), spin4_motor(sample, batch_shape)
    zeros, ones = np.zeros(batch_shape, sample.dtype), np.ones(batch_shape, sample.dtype)
    assert_close(interpolate(a, b, zeros), a, sample.dtype, ulps=0)
    assert_close(interpolate(a, b, ones), b, sample.dtype, ulps=256)


def test_interpolate_at_one_half_is_half_way_along_each_half(sample):
    # The Spin(4) distance is read off the half angles of a~ m; each half is halved, so in particular
    # their sum (the distance) is the same from a and from b.
    a, b = spin4_motor(sample, (2, 4)), spin4_motor(sample, (2, 4))
    m = interpolate(a, b, np.full((2, 4), 0.5, sample.dtype)).coeffs
    from_a, to_b, whole = half_angles(_relative(a, m)), half_angles(_relative(m, b)), half_angles(_relative(a, b))
    assert_close(from_a, to_b, sample.dtype, ulps=1024)
    assert_close(from_a, whole / 2, sample.dtype, ulps=1024)


def test_interpolate_moves_at_constant_speed(sample):
    # Successive steps of t = 1/5 have equal half angles (1/5 of those of a~ b) and so equal log norms
    # sqrt((|u|^2 + |v|^2) / 2).
    a, b = spin4_motor(sample, (4,)), spin4_motor(sample, (4,))
    path = np.asarray(interpolate(a, b, T6).coeffs)  # (6, 4, 8)
    steps = half_angles(_relative(path[:-1], path[1:]))
    assert_close(steps, np.broadcast_to(half_angles(_relative(a, b)) / 5, steps.shape), sample.dtype, ulps=1024)
    speed = np.sqrt(np.sum(steps**2, axis=-1) / 2)
    assert_close(speed, np.broadcast_to(speed[0], speed.shape), sample.dtype, ulps=1024)


def test_interpolate_is_a_valid_motor_for_every_t(sample):
    a, b = spin4_motor(sample, (2, 4)), spin4_motor(sample, (2, 4))
    t = sample._cast(sample.rng.uniform(-1.5, 2.5, size=(2, 4)))
    assert_close(_norm_defect(interpolate(a, b, t).coeffs), np.zeros((2, 4, 8)), sample.dtype)


def test_interpolate_broadcasts_t_against_the_batch(sample):
    a, b = spin4_motor(sample, (4,)), spin4_motor(sample, (4,))
    out = interpolate(a, b, T6)
    assert out.batch_shape == (6, 4)
    for rows in (slice(0, 2), slice(2, 4), slice(4, 6)):  # the same, with every argument spelt out (2, 4)
        spelt = interpolate(*(np.broadcast_to(x, (2, 4, 8)) for x in (a, b)), np.broadcast_to(T6[rows], (2, 4)))
        assert_close(out.coeffs[rows], spelt.coeffs, sample.dtype, ulps=4)


def test_interpolate_between_aligned_rotors_is_scipys_slerp(sample):
    q = sample.quaternion((2, 4))
    rotors = np.asarray(jitted(cga.rotor_from_quaternion)(q).coeffs)
    a, b = rotors[0], np.where(np.sum(rotors[0] * rotors[1], -1, keepdims=True) < 0, -rotors[1], rotors[1])
    out = np.asarray(jitted(cga.quaternion_from_rotor)(interpolate(a, b, T6)))  # (6, 4, 4)
    for k in range(4):
        slerp = Slerp([0, 1], scipy_rotation(q[:, k]))(T6[:, 0].astype(np.float64))
        expected = scipy_quaternion(slerp, (6,))
        signs = np.where(np.sum(expected * out[:, k], -1, keepdims=True) < 0, -1, 1)
        assert_close(out[:, k] * signs, expected, sample.dtype, ulps=256)


@pytest.mark.slow
@batch_shapes((), (2, 4))
def test_align_picks_the_sign_with_the_shorter_geodesic(sample, batch_shape):
    m, reference = spin4_motor(sample, batch_shape), spin4_motor(sample, batch_shape)
    out = np.asarray(align(m, reference).coeffs)
    kept = np.sum(m * reference, -1) >= 0
    assert_close(out, np.where(kept[..., None], m, -m), sample.dtype, ulps=0)
    own = half_angles(_relative(reference, out)).sum(-1)
    other = half_angles(_relative(reference, -out)).sum(-1)
    assert np.all(own <= other + tolerance(sample.dtype, 64))


# --- mean ------------------------------------------------------------------------------------------------


#: The optimiser's argmin is good to about 1e-8: the tolerance of a mean against it, in ulps.
_OPTIMISER_ULPS = {np.dtype(np.float32): 256, np.dtype(np.float64): 1e-7 / tolerance(np.float64, 1)}


def _mean_objective(m, motors, weights) -> float:
    """``sum_i w_i min(|M - M_i|^2, |M + M_i|^2)``."""
    d = np.minimum(np.sum((m - motors) ** 2, -1), np.sum((m + motors) ** 2, -1))
    return float(np.sum(weights * d))


def _minimise(motors, weights, rng) -> np.ndarray:
    """The minimiser of :func:`_mean_objective` over motors ``P+ p/|p| + P- q/|q|`` by BFGS from every
    input and from three random starts, in float64 (accurate to about 1e-8)."""

    def objective(x):
        p, q = x[:4], x[4:]
        m = motor_from_pair(p / np.linalg.norm(p), q / np.linalg.norm(q))
        return _mean_objective(m, motors, weights)

    starts = [np.concatenate(pair_from_motor(m)) for m in motors] + list(rng.normal(size=(3, 8)))
    fits = [scipy.optimize.minimize(objective, x0, method="BFGS", options={"gtol": 1e-11}) for x0 in starts]
    x = min(fits, key=lambda fit: fit.fun).x
    return motor_from_pair(x[:4] / np.linalg.norm(x[:4]), x[4:] / np.linalg.norm(x[4:]))


@pytest.mark.slow
@pytest.mark.parametrize("spread", [0.1, 0.3])
def test_mean_is_the_minimiser_of_the_weighted_squared_distance(sample, spread):
    motors = _cluster(sample, (), N, spread)
    weights = sample._cast(sample.rng.uniform(0.05, 1.0, size=N))
    expected = _minimise(motors.astype(np.float64), weights.astype(np.float64), sample.rng)
    out = mean(motors, weights).coeffs
    best = _mean_objective(expected, motors, weights)
    assert _mean_objective(np.asarray(out, np.float64), motors, weights) <= best + tolerance(sample.dtype, 64, best)
    assert_close(align(out, expected.astype(sample.dtype)), expected, sample.dtype, ulps=_OPTIMISER_ULPS[sample.dtype])


def test_mean_is_the_minimiser_when_the_heaviest_input_is_an_outlier(sample):
    # The heaviest input h = c r is orthogonal to the cluster's centre c (r has both half angles pi/2) and
    # the cluster is two pairs c exp(+-d_k), whose inner products with h have opposite signs: signs chosen
    # against h split each pair, and re-aligning to the mean so obtained does not repair them. The last
    # input has weight 0 (it keeps the N of the other tests). Expected: the minimiser (scipy, as above).
    centre = spin4_motor(sample, ()).astype(np.float64)
    axes = [_pure(sample, (), 1.0) for _ in range(2)]
    r = motor_from_pair(*[a / np.linalg.norm(a) for a in axes])
    d = [0.3 * _pure(sample, (2,), 1.0) for _ in range(2)]
    one = np.array([1.0, 0, 0, 0])
    pairs = [motor_from_pair(*[_unit(one + s * dk) for dk in d]) for s in (1, -1)]
    motors = _product(centre, np.concatenate([r[None], pairs[0], pairs[1], r[None]]))
    motors *= sample.rng.choice([-1.0, 1.0], size=(N, 1))
    weights = np.array([1.0, 0.7, 0.6, 0.5, 0.55, 0.0])  # unequal in a pair, else c X -> c X~ is a symmetry
    expected = _minimise(motors, weights, sample.rng)
    assert np.sum(expected * centre) ** 2 > 0.5  # the premise: the minimiser is near the cluster, not h
    out = mean(sample._cast(motors), sample._cast(weights)).coeffs
    assert_close(align(out, expected.astype(sample.dtype)), expected, sample.dtype, ulps=_OPTIMISER_ULPS[sample.dtype])


@batch_shapes((), (2, 4))
def test_mean_of_copies_of_one_motor_is_that_motor(sample, batch_shape):
    m = spin4_motor(sample, batch_shape)
    weights = sample._cast(sample.rng.uniform(0.1, 1.0, size=(N,) + batch_shape))
    assert_close(mean(np.broadcast_to(m, (N,) + m.shape), weights), m, sample.dtype, ulps=16)


@batch_shapes((), (2, 4))
def test_mean_does_not_depend_on_the_signs_of_the_inputs(sample, batch_shape):
    motors = _cluster(sample, batch_shape, N, spread=0.5)
    weights = sample._cast(sample.rng.uniform(0.1, 1.0, size=(N,) + batch_shape))
    flips = sample.rng.choice([-1, 1], size=(N,) + batch_shape + (1,)).astype(sample.dtype)
    expected = mean(motors, weights)
    assert_close(align(mean(flips * motors, weights), expected), expected.coeffs, sample.dtype, ulps=16)


def test_mean_of_two_with_equal_weights_is_the_geodesic_midpoint(sample):
    a, b = spin4_motor(sample, (2, 4)), spin4_motor(sample, (2, 4))
    midpoint = interpolate(a, align(b, a), np.full((2, 4), 0.5, sample.dtype))
    assert_close(mean(np.stack([a, b])), midpoint.coeffs, sample.dtype, ulps=256)


def test_mean_depends_only_on_the_ratios_of_the_weights(sample):
    motors = _cluster(sample, (), N)
    weights = sample._cast(sample.rng.uniform(0.1, 1.0, size=N))
    expected = mean(motors, weights).coeffs
    for scale in (1e-3, 7.5):
        assert_close(mean(motors, weights * sample.dtype.type(scale)), expected, sample.dtype, ulps=16)
    assert_close(mean(motors), mean(motors, np.ones(N, sample.dtype)).coeffs, sample.dtype, ulps=0)


@pytest.mark.slow
def test_mean_reduces_the_given_batch_axis_with_per_item_or_broadcast_weights(sample):
    motors = _cluster(sample, (2, 4), N)  # (N, 2, 4, 8): N items for each of 2 x 4 problems
    weights = sample._cast(sample.rng.uniform(0.1, 1.0, size=(N, 2, 4)))

    def one_by_one(w):
        return np.stack([[np.asarray(mean(motors[:, i, j], w[:, i, j]).coeffs) for j in range(4)]
                         for i in range(2)])

    expected = one_by_one(weights)
    moved = np.moveaxis(motors, 0, 1)  # (2, N, 4, 8)
    assert_close(mean(motors, weights, axis=0), expected, sample.dtype, ulps=4)
    assert_close(mean(moved, np.moveaxis(weights, 0, 1), axis=-2), expected, sample.dtype, ulps=4)
    shared = one_by_one(np.broadcast_to(weights[:, :1, :1], weights.shape))  # one weight per item: (N,)
    assert_close(mean(motors, weights[:, 0, 0], axis=0), shared, sample.dtype, ulps=4)
    with pytest.raises(ValueError):
        cga.mean(motors, axis=3)


def test_mean_under_vmap_equals_the_batched_mean(sample):
    motors = _cluster(sample, (2, 4), N)
    weights = sample._cast(sample.rng.uniform(0.1, 1.0, size=(N, 2, 4)))
    vmapped = jitted(jax.vmap(cga.mean, in_axes=(1, 1)))(motors, weights)
    assert_close(vmapped, mean(motors, weights).coeffs, sample.dtype, ulps=4)


def test_inputs_of_zero_weight_do_not_change_the_mean(sample):
    # The first input has weight 0 and is I times the second (orthogonal to it, another motion); it must
    # give the same mean as a harmless zero-weight input (a copy of the second).
    motors = _cluster(sample, (), N)
    weights = sample._cast(np.concatenate([[0.0], sample.rng.uniform(0.1, 1.0, size=N - 1)]))
    u, v = pair_from_motor(motors[1])
    expected = mean(np.concatenate([motors[1:2], motors[1:]]), weights).coeffs
    motors[0] = sample._cast(motor_from_pair(u, -v))
    assert_close(align(mean(motors, weights), expected), expected, sample.dtype, ulps=16)


def test_mean_is_nan_where_a_half_of_the_weighted_sum_is_zero(dtype):
    m = np.array([0.5, 0.5, 0.5, 0, 0.5, 0, 0, 0], dtype)  # a rotor
    u, v = pair_from_motor(m)
    i_m = motor_from_pair(u, -v).astype(dtype)  # I m: V cancels
    assert np.all(np.isnan(np.asarray(mean(np.stack([m, i_m] * (N // 2))).coeffs)))
    assert np.all(np.isnan(np.asarray(mean(np.broadcast_to(m, (N, 8)), np.zeros(N, dtype)).coeffs)))
