"""Pose uncertainty: ensembles, the motor Gaussian NLL, propagated sigmas and the frame statistics, against
hand-made motors, direct NumPy formulas, Monte Carlo and scipy."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats
from scipy.spatial.transform import Rotation

import cga
from posenet import metrics, uncertainty

LAM = 10.0

# Jitted once per shape and dtype: op-by-op dispatch of the decode costs several times its compilation.
_ensemble = jax.jit(uncertainty.ensemble_pose)
_covariance = jax.jit(uncertainty.pose_covariance)
_quantiles = jax.jit(uncertainty.predicted_error_quantiles, static_argnames="levels")
_decode = jax.jit(cga.pose_from_motor)
_encode = jax.jit(lambda t, q: cga.motor_from_pose(t, q, LAM).coeffs)


def _wxyz(rotation: Rotation) -> np.ndarray:
    xyzw = rotation.as_quat()
    return np.concatenate([xyzw[..., 3:], xyzw[..., :3]], axis=-1)


def _rotation(wxyz) -> Rotation:
    wxyz = np.asarray(wxyz)
    return Rotation.from_quat(np.concatenate([wxyz[..., 1:], wxyz[..., :1]], axis=-1))


def _motor(position, rotation: Rotation) -> np.ndarray:
    return np.asarray(_encode(np.asarray(position, np.float64), _wxyz(rotation)))


# ---------------------------------------------------------------------------------------------------
# Ensembles


@pytest.mark.slow
def test_ensemble_of_opposite_translations_about_the_origin_has_mean_at_the_origin_and_sigma_d(x64):
    rotation = Rotation.from_euler("xyz", [20, -35, 50], degrees=True)
    d = 0.7
    members = np.stack([_motor([d, 0, 0], rotation), _motor([-d, 0, 0], rotation)])
    mean, position_sigma, rotation_sigma = _ensemble(members, LAM)
    t, q = _decode(mean, LAM)
    np.testing.assert_allclose(t, np.zeros(3), atol=1e-12)
    assert (_rotation(q).inv() * rotation).magnitude() == pytest.approx(0.0, abs=1e-7)
    assert float(position_sigma) == pytest.approx(d, rel=1e-12)
    assert float(rotation_sigma) == pytest.approx(0.0, abs=1e-5)


def test_ensemble_mean_of_translations_about_a_centre_is_the_spin4_mean_not_the_euclidean_one(x64):
    # Translators along one line through the origin are rotations of the (e1, e4) plane by atan(x / lam):
    # their mean is at the mean angle, close to the centre c but not at it.
    c, d = 3.0, 0.8
    rotation = Rotation.from_euler("z", 30, degrees=True)
    members = np.stack([_motor([c + d, 0, 0], rotation), _motor([c - d, 0, 0], rotation)])
    mean, position_sigma, _ = _ensemble(members, LAM)
    expected = LAM * math.tan(0.5 * (math.atan((c + d) / LAM) + math.atan((c - d) / LAM)))
    t, _ = _decode(mean, LAM)
    np.testing.assert_allclose(t, [expected, 0, 0], atol=1e-12)
    assert abs(expected - c) == pytest.approx(c * d * d / (LAM * LAM + c * c), rel=0.05)
    rms = math.sqrt(0.5 * ((c + d - expected) ** 2 + (c - d - expected) ** 2))
    assert float(position_sigma) == pytest.approx(rms, rel=1e-10)


def test_ensemble_of_opposite_rotations_has_the_middle_rotation_and_sigma_a(x64):
    base = Rotation.from_euler("xyz", [-10, 15, 70], degrees=True)
    position, a = [1.0, -2.0, 0.5], 12.0
    members = np.stack([_motor(position, base * Rotation.from_euler("z", s * a, degrees=True)) for s in (1, -1)])
    mean, position_sigma, rotation_sigma = _ensemble(members, LAM)
    t, q = _decode(mean, LAM)
    np.testing.assert_allclose(t, position, atol=1e-12)
    assert (_rotation(q).inv() * base).magnitude() == pytest.approx(0.0, abs=1e-10)
    assert float(rotation_sigma) == pytest.approx(a, rel=1e-9)
    assert float(position_sigma) == pytest.approx(0.0, abs=1e-12)


def test_ensemble_of_one_member_has_zero_sigmas_and_the_member_as_mean():
    rng = np.random.default_rng(0)
    members = np.asarray(_encode(rng.normal(size=(1, 3, 2, 3)), rng.normal(size=(1, 3, 2, 4))))
    mean, position_sigma, rotation_sigma = _ensemble(members, LAM)
    assert mean.shape == (3, 2, 8) and position_sigma.shape == rotation_sigma.shape == (3, 2)
    np.testing.assert_array_equal(position_sigma, 0.0)
    np.testing.assert_array_equal(rotation_sigma, 0.0)
    np.testing.assert_allclose(mean, members[0], atol=1e-6)


@pytest.mark.slow
def test_ensemble_sigmas_match_scipy_spread_about_the_mean_and_ignore_member_signs(x64):
    rng = np.random.default_rng(1)
    k, b = 5, 4
    centre = rng.normal(size=(b, 3))
    base = Rotation.random(b, random_state=2)
    positions = centre + 0.3 * rng.normal(size=(k, b, 3))
    rotations = [base * Rotation.from_rotvec(0.1 * rng.normal(size=(b, 3))) for _ in range(k)]
    members = np.stack([_motor(positions[i], rotations[i]) for i in range(k)])
    mean, position_sigma, rotation_sigma = jax.jit(uncertainty.ensemble_pose)(members, LAM)
    t_mean, q_mean = _decode(mean, LAM)
    r_mean = _rotation(np.asarray(q_mean))
    position_rms = np.sqrt(np.mean(np.sum((positions - np.asarray(t_mean)) ** 2, axis=-1), axis=0))
    angles = np.stack([np.degrees((r_mean.inv() * rotations[i]).magnitude()) for i in range(k)])
    np.testing.assert_allclose(position_sigma, position_rms, rtol=1e-9)
    np.testing.assert_allclose(rotation_sigma, np.sqrt(np.mean(angles**2, axis=0)), rtol=1e-7)
    flipped = members * np.array([1, -1, 1, -1, -1])[:, None, None]
    _, p2, r2 = _ensemble(flipped, LAM)
    np.testing.assert_allclose(p2, position_sigma, rtol=1e-9)
    np.testing.assert_allclose(r2, rotation_sigma, rtol=1e-7)


# ---------------------------------------------------------------------------------------------------
# Motor Gaussian NLL


def _without_e4(name: str) -> bool:
    return "4" not in name


def test_rotation_part_is_the_scaled_rotor_and_position_part_vanishes_without_translation(x64):
    rotation_idx = [i for i, n in enumerate(cga.MOTOR_BLADE_NAMES) if _without_e4(n)]
    position_idx = [i for i, n in enumerate(cga.MOTOR_BLADE_NAMES) if not _without_e4(n)]
    assert tuple(rotation_idx) == uncertainty.ROTATION_COEFFICIENTS
    assert tuple(position_idx) == uncertainty.POSITION_COEFFICIENTS
    rotation = Rotation.from_euler("xyz", [40, -20, 110], degrees=True)
    rotor = np.asarray(cga.rotor_from_quaternion(_wxyz(rotation)).coeffs)
    np.testing.assert_array_equal(_motor([0, 0, 0], rotation)[position_idx], 0.0)
    t = np.array([2.0, -1.0, 4.0])
    scale = LAM / math.sqrt(LAM**2 + t @ t)
    np.testing.assert_allclose(_motor(t, rotation)[rotation_idx], scale * rotor[rotation_idx], atol=1e-14)


def _numpy_nll(pred, s, target):
    return np.mean(0.5 * np.sum(np.exp(-s) * (pred - target) ** 2 + s, axis=-1))


def test_nll_matches_the_direct_formula_per_coefficient_and_per_part():
    rng = np.random.default_rng(3)
    pred, target = rng.normal(size=(2, 5, 8)), rng.normal(size=(2, 5, 8))
    s8 = rng.normal(size=(2, 5, 8))
    got = uncertainty.motor_gaussian_nll(pred.astype(np.float32), s8.astype(np.float32), target.astype(np.float32))
    assert float(got) == pytest.approx(_numpy_nll(pred, s8, target), rel=1e-5)
    s2 = rng.normal(size=(2, 5, 2))  # [position, rotation]
    expanded = np.where([_without_e4(n) for n in cga.MOTOR_BLADE_NAMES], s2[..., 1:2], s2[..., 0:1])
    got = uncertainty.motor_gaussian_nll(pred, s2, target)
    assert float(got) == pytest.approx(_numpy_nll(pred, expanded, target), rel=1e-5)
    with_constant = uncertainty.motor_gaussian_nll(pred, s2, target, include_constant=True)
    assert float(with_constant - got) == pytest.approx(4.0 * math.log(2 * math.pi), rel=1e-5)
    with pytest.raises(ValueError, match="log_variance"):
        uncertainty.motor_gaussian_nll(pred, s2[..., :1], target)


def test_nll_at_zero_log_variance_is_four_times_the_motor_mse_with_proportional_gradient():
    rng = np.random.default_rng(4)
    pred = jnp.asarray(rng.normal(size=(6, 8)), jnp.float32)
    target = jnp.asarray(rng.normal(size=(6, 8)), jnp.float32)
    zero = jnp.zeros((6, 8), jnp.float32)
    nll = lambda m: uncertainty.motor_gaussian_nll(m, zero, target)  # noqa: E731
    mse = lambda m: jnp.mean(jnp.square(m - target))  # noqa: E731  (posenet.losses.motor_mse, batch-averaged)
    assert float(nll(pred)) == pytest.approx(0.5 * 8 * float(mse(pred)), rel=1e-6)
    np.testing.assert_allclose(jax.grad(nll)(pred), 4.0 * jax.grad(mse)(pred), rtol=1e-5, atol=1e-7)


def test_nll_is_minimised_over_the_log_variance_at_the_squared_residual():
    rng = np.random.default_rng(5)
    pred, target = rng.normal(size=(3, 8)), rng.normal(size=(3, 8))
    best = jnp.log(jnp.square(pred - target))
    grad = jax.grad(lambda s: uncertainty.motor_gaussian_nll(pred, s, target))(best)
    np.testing.assert_allclose(grad, 0.0, atol=1e-5)


# ---------------------------------------------------------------------------------------------------
# Propagated sigmas


def _monte_carlo_rms(motor, log_variance, samples, rng):
    """RMS position (m) and rotation (deg) error of decoded motors drawn from N(motor, diag(exp(s)))."""
    s = np.asarray(uncertainty.coefficient_log_variance(log_variance))
    draws = motor + np.exp(0.5 * s) * rng.normal(size=(samples, 8))
    position, angle = _sample_errors(draws, motor)
    return float(jnp.sqrt(jnp.mean(position**2))), float(jnp.sqrt(jnp.mean(angle**2)))


@jax.jit
def _sample_errors(draws, motor):
    """Standard errors (m, deg) of the decoded ``draws`` ``(S, 8)`` about the decoded ``motor`` ``(8,)``."""
    (t0, q0), (t, q) = cga.pose_from_motor(motor, LAM), cga.pose_from_motor(draws, LAM)
    return metrics.position_error(t, t0), metrics.rotation_error(q, jnp.broadcast_to(q0, q.shape))


@pytest.mark.slow
@pytest.mark.parametrize("parts", [8, 2])
def test_propagated_sigmas_match_a_monte_carlo_estimate(x64, parts):
    rng = np.random.default_rng(6 + parts)
    frames = 4
    positions = rng.normal(scale=3.0, size=(frames, 3))
    motors = np.stack([_motor(positions[i], Rotation.random(random_state=i)) for i in range(frames)])
    log_variance = np.log(rng.uniform(1e-6, 1e-5, size=(frames, parts)))
    predicted = _quantiles(motors, log_variance, LAM)
    for i in range(frames):
        position_rms, rotation_rms = _monte_carlo_rms(motors[i], log_variance[i], 40000, rng)
        assert float(predicted["position_sigma"][i]) == pytest.approx(position_rms, rel=0.05)
        assert float(predicted["rotation_sigma_deg"][i]) == pytest.approx(rotation_rms, rel=0.05)
    factor = scipy.stats.chi(3).ppf(0.95) / math.sqrt(3)
    np.testing.assert_allclose(predicted["position_95"], factor * predicted["position_sigma"], rtol=1e-12)
    np.testing.assert_allclose(predicted["rotation_68_deg"], uncertainty.chi3_quantile_factor(0.68)
                               * predicted["rotation_sigma_deg"], rtol=1e-12)


@pytest.mark.slow
def test_pose_covariance_broadcasts_batch_axes_and_lam():
    rng = np.random.default_rng(7)
    motors = _encode(rng.normal(size=(2, 3, 3)), rng.normal(size=(2, 3, 4)))
    lam = jnp.full((2, 1), LAM)
    position_cov, rotation_cov = _covariance(motors, jnp.full((8,), -10.0), lam)
    assert position_cov.shape == rotation_cov.shape == (2, 3, 3, 3)
    one_position, one_rotation = _covariance(motors[1, 2], jnp.full((2,), -10.0), LAM)
    np.testing.assert_allclose(position_cov[1, 2], one_position, rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(rotation_cov[1, 2], one_rotation, rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(position_cov, np.swapaxes(position_cov, -1, -2), rtol=1e-6, atol=1e-8)


# ---------------------------------------------------------------------------------------------------
# Frame statistics


def test_spearman_matches_scipy_with_ties():
    rng = np.random.default_rng(8)
    u = np.round(rng.normal(size=300), 1)  # many ties
    e = np.round(np.abs(u + rng.normal(size=300)), 1)
    assert uncertainty.spearman(u, e) == pytest.approx(scipy.stats.spearmanr(u, e).statistic, rel=1e-12)
    assert uncertainty.spearman(e, e) == pytest.approx(1.0)
    assert uncertainty.spearman(-e, e) == pytest.approx(-1.0)
    assert math.isnan(uncertainty.spearman(np.ones(5), np.arange(5)))


def test_rejection_curve_of_a_perfect_ranking_is_the_oracle_and_of_a_reversed_one_its_opposite():
    error = np.array([4.0, 9.0, 1.0, 7.0, 2.0, 10.0, 5.0, 3.0, 8.0, 6.0])
    # Kept frames: ceil(f * 10) = 10, 8, 5, 3, 1 of the sorted errors 1..10.
    assert uncertainty.rejection_curve(error, error) == {"100": 5.5, "75": 4.5, "50": 3.0, "25": 2.0, "10": 1.0}
    assert uncertainty.rejection_curve(-error, error) == {"100": 5.5, "75": 6.5, "50": 8.0, "25": 9.0, "10": 10.0}
    assert uncertainty.rejection_curve(error, error, fractions=(0.01,)) == {"1": 1.0}  # at least one frame


def test_rejection_area_on_hand_made_errors():
    error = np.array([3.0, 1.0, 4.0, 2.0])
    # Prefix medians of 1, 2, 3, 4: 1, 1.5, 2, 2.5; of 4, 3, 2, 1: 4, 3.5, 3, 2.5.
    best = uncertainty.rejection_area(error, error, num=None)
    assert best["uncertainty"] == best["oracle"] == pytest.approx(1.75)
    assert uncertainty.rejection_area(-error, error, num=None)["uncertainty"] == pytest.approx(3.25)
    assert uncertainty.rejection_area(error, error, num=4)["uncertainty"] == pytest.approx(1.75)


def test_rejection_area_of_random_order_is_the_symmetric_centre_and_between_oracle_and_worst():
    rng = np.random.default_rng(9)
    error = rng.permutation(np.arange(1.0, 201.0))  # symmetric values: every expected prefix median is 100.5
    area = uncertainty.rejection_area(-error, error)
    assert area["random"] == pytest.approx(100.5, rel=0.03)
    assert area["oracle"] < area["random"] < area["uncertainty"]
    noisy = uncertainty.rejection_area(error + rng.normal(scale=40.0, size=200), error)
    assert area["oracle"] < noisy["uncertainty"] < area["random"]


def _isotropic_rotation_errors(sigma_deg, rng):
    """Geodesic angles (deg) of rotations whose rotation vector is N(0, (sigma/sqrt(3))^2 I)."""
    rotvec = np.radians(sigma_deg / math.sqrt(3))[:, None] * rng.normal(size=(sigma_deg.size, 3))
    q = _wxyz(Rotation.from_rotvec(rotvec))
    return np.asarray(metrics.rotation_error(q, np.tile([1.0, 0, 0, 0], (sigma_deg.size, 1))))


def test_calibration_of_errors_drawn_from_the_predicted_distribution_is_the_nominal_level():
    rng = np.random.default_rng(10)
    n = 40000
    position_sigma, rotation_sigma = rng.uniform(0.1, 2.0, n), rng.uniform(0.5, 3.0, n)
    position_error = np.linalg.norm((position_sigma / math.sqrt(3))[:, None] * rng.normal(size=(n, 3)), axis=1)
    rotation_error = _isotropic_rotation_errors(rotation_sigma, rng)
    got = uncertainty.calibration(position_error, position_sigma, rotation_error, rotation_sigma)
    for key in ("68", "95"):
        assert got[f"expected_within_{key}"] == float(key) / 100
        assert got[f"position_within_{key}"] == pytest.approx(float(key) / 100, abs=0.02)
        assert got[f"rotation_within_{key}"] == pytest.approx(float(key) / 100, abs=0.02)
    overconfident = uncertainty.calibration(position_error, position_sigma / 2, rotation_error, rotation_sigma / 2)
    assert overconfident["position_within_68"] < 0.3 and overconfident["rotation_within_95"] < 0.6


def test_reliability_bins_by_sigma_and_reports_rms_per_bin():
    sigma = np.array([6.0, 1.0, 4.0, 2.0, 5.0, 3.0])
    error = np.array([60.0, 10.0, 40.0, 20.0, 50.0, 30.0])
    got = uncertainty.reliability(sigma, error, bins=3)
    np.testing.assert_array_equal(got["count"], [2, 2, 2])
    np.testing.assert_allclose(got["predicted_rms"], np.sqrt([(1 + 4) / 2, (9 + 16) / 2, (25 + 36) / 2]))
    np.testing.assert_allclose(got["observed_rms"], 10 * got["predicted_rms"])


def test_reliability_of_calibrated_sigmas_lies_on_the_diagonal():
    rng = np.random.default_rng(11)
    n = 50000
    sigma = rng.uniform(0.1, 2.0, n)
    error = np.linalg.norm((sigma / math.sqrt(3))[:, None] * rng.normal(size=(n, 3)), axis=1)
    got = uncertainty.reliability(sigma, error)
    assert got["predicted_rms"].shape == got["observed_rms"].shape == (10,) and got["count"].sum() == n
    np.testing.assert_allclose(got["observed_rms"], got["predicted_rms"], rtol=0.04)
