"""Pose uncertainty: ensembles, a learned motor variance, and the statistics that judge an uncertainty.

- :func:`ensemble_pose`: K members' (or K test-time views') motors -> their mean on ``Spin(4)`` and the
  members' RMS spread about it (metres, degrees).
- :func:`motor_gaussian_nll`: the Gaussian NLL of the 8 motor coefficients with a learned log-variance
  (per coefficient, or per part: :data:`ROTATION_COEFFICIENTS` / :data:`POSITION_COEFFICIENTS`); at
  ``s = 0`` it is 4 x the paper's motor MSE.
- :func:`pose_covariance`, :func:`predicted_error_quantiles`: that variance propagated to first order
  through :func:`cga.pose_from_motor` into a predicted position and rotation error distribution.
- Host-side NumPy statistics over frames ``(N,)``: :func:`spearman`, :func:`rejection_curve`,
  :func:`rejection_curves`, :func:`rejection_area`, :func:`calibration`, :func:`reliability`.

Every sigma here is an RMS error: ``sigma^2 = E|e|^2`` for the position error vector (metres) and the
rotation vector (axis times geodesic angle, degrees). Quantiles assume the isotropic model: the error is a
3-D Gaussian with per-axis sigma ``sigma / sqrt(3)``, so ``|e|`` is ``sigma / sqrt(3)`` times a chi
variable with 3 degrees of freedom (for the rotation a small-angle approximation).
"""

from __future__ import annotations

import math
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats

import cga
from posenet.metrics import rotation_error

#: Motor indices of the blades without ``e4`` (``1, e12, e13, e23``). In ``T_t R = (lam R + t e4 R) / n``,
#: ``n = sqrt(lam^2 + |t|^2)``, they hold ``lam R / n``: the rotor, scaled. The "rotation part".
ROTATION_COEFFICIENTS = (0, 1, 2, 4)
#: Motor indices of the blades with ``e4`` (``e14, e24, e34, e1234``): ``t e4 R / n``, exactly zero when
#: ``t = 0``. The "position part". (A split of coordinates, not of the noise: ``n`` depends on ``|t|`` and
#: ``t e4 R`` on ``R``.)
POSITION_COEFFICIENTS = (3, 5, 6, 7)
#: Per-part log-variance ``(*, 2)`` = ``[position, rotation]`` -> the 8 coefficients' ``(*, 8)``.
_PART_OF_COEFFICIENT = (1, 1, 1, 0, 1, 0, 0, 0)
#: Seeded random orders averaged by :func:`rejection_area` for its random baseline.
RANDOM_PERMUTATIONS = 32
RANDOM_SEED = 0
LEVELS = (0.68, 0.95)


def _coeffs(m) -> jnp.ndarray:
    return m.coeffs if isinstance(m, cga.Motor) else jnp.asarray(m)


# ---------------------------------------------------------------------------------------------------
# Ensembles


def ensemble_pose(motors, lam) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """The mean pose of K members and their spread about it.

    Args:
      motors: ``(K, *batch, 8)`` motors (raw outputs or :class:`cga.Motor`; ``M`` and ``-M`` alike).
      lam: the 1D-Up radius (units of the motors' positions: the training target space), scalar or
        broadcastable to ``batch``.

    Returns:
      ``(mean_motor (*batch, 8), position_sigma (*batch,), rotation_sigma_deg (*batch,))``: the mean is
      :func:`cga.mean` over axis 0 (equal weights; the chordal mean on ``Spin(4)``, so its position is not
      the Euclidean mean of the members' positions: for two translations ``c +- d`` along one line it is
      ``lam tan of the mean of atan((c +- d) / lam)``). Sigmas are RMS over members of
      ``||t_k - t_mean||`` (the units of ``lam``; ``experiments.inference.estimate.in_metres`` makes them
      metres) and of ``2 arccos|<q_k, q_mean>|`` (degrees). ``K == 1`` gives zeros.
    """
    c = _coeffs(motors)
    mean = cga.mean(c, axis=0).coeffs
    if c.shape[0] == 1:
        zero = jnp.zeros(c.shape[1:-1], c.dtype)
        return mean, zero, zero
    t_mean, q_mean = cga.pose_from_motor(mean, lam)
    t, q = cga.pose_from_motor(c, lam)
    position_sq = jnp.sum(jnp.square(t - t_mean), axis=-1)
    rotation_sq = jnp.square(rotation_error(q, jnp.broadcast_to(q_mean, q.shape)))
    return mean, jnp.sqrt(jnp.mean(position_sq, axis=0)), jnp.sqrt(jnp.mean(rotation_sq, axis=0))


# ---------------------------------------------------------------------------------------------------
# A learned motor variance


def coefficient_log_variance(log_variance) -> jnp.ndarray:
    """Per-coefficient log-variances ``(*, 8)`` (natural log of coefficient units squared).

    ``log_variance`` is ``(*, 8)`` (returned as is) or ``(*, 2)`` ``[position part, rotation part]``,
    spread onto :data:`POSITION_COEFFICIENTS` and :data:`ROTATION_COEFFICIENTS`.
    """
    s = jnp.asarray(log_variance)
    if s.ndim < 1 or s.shape[-1] not in (2, 8):
        raise ValueError(f"log_variance: expected (*batch, 8) or (*batch, 2), got shape {s.shape}")
    return s if s.shape[-1] == 8 else s[..., np.asarray(_PART_OF_COEFFICIENT)]


def motor_gaussian_nll_per_frame(pred_motor, log_variance, target_motor, include_constant=False):
    """``0.5 sum_i (exp(-s_i) (m_i - m*_i)^2 + s_i)`` per frame: ``(*batch, 8)`` -> ``(*batch,)`` (nats).

    ``log_variance`` ``s``: ``(*batch, 8)`` or ``(*batch, 2)`` (:func:`coefficient_log_variance`),
    broadcast against the motors. ``include_constant`` adds ``0.5 * 8 * log(2 pi)`` (off by default: it
    changes no gradient). Like :func:`posenet.losses.motor_mse` it is not sign-invariant (``M`` vs ``-M``).
    """
    pred, target = _coeffs(pred_motor), _coeffs(target_motor)
    s = coefficient_log_variance(log_variance).astype(pred.dtype)
    nll = 0.5 * jnp.sum(jnp.exp(-s) * jnp.square(pred - target) + s, axis=-1)
    return nll + 4.0 * math.log(2.0 * math.pi) if include_constant else nll


def motor_gaussian_nll(pred_motor, log_variance, target_motor, include_constant=False) -> jnp.ndarray:
    """The mean over frames (every batch axis) of :func:`motor_gaussian_nll_per_frame`: a scalar (nats).

    At a fixed ``s = 0`` it equals ``0.5 * 8 * mean(motor_mse)`` (the paper's loss, the mean over the 8
    coefficients of the squared error), so its gradient w.r.t. the motor is 4 times the MSE's.
    """
    return jnp.mean(motor_gaussian_nll_per_frame(pred_motor, log_variance, target_motor, include_constant))


def _decode_jacobians(motor, lam) -> tuple[jnp.ndarray, jnp.ndarray]:
    """``(3, 8)`` d position / d m (metres) and ``(3, 8)`` d rotation vector / d m (radians) at one motor.

    The rotation vector of ``q = q0 dq`` is ``2 vec(dq)`` to first order (``vec(dq)`` is the half-angle
    tangent), so its Jacobian is twice the vector part of ``q0* dq/dm``.
    """
    decode = lambda m: cga.pose_from_motor(m, lam)  # noqa: E731
    (t_jac, q_jac), (_, q0) = jax.jacfwd(decode)(motor), decode(motor)
    conj = q0 * jnp.asarray([1.0, -1.0, -1.0, -1.0], q0.dtype)
    half_tangent = cga.quaternion_product(conj, q_jac.T)[:, 1:]  # (8, 3): one column per coefficient
    return t_jac, 2.0 * half_tangent.T


def pose_covariance(pred_motor, log_variance, lam) -> tuple[jnp.ndarray, jnp.ndarray]:
    """First-order covariances of the decoded pose under coefficient noise ``N(0, diag(exp(s)))``.

    Args:
      pred_motor: ``(*batch, 8)`` predicted motors (raw network output or :class:`cga.Motor`).
      log_variance: ``(*batch, 8)`` or ``(*batch, 2)`` (:func:`coefficient_log_variance`), broadcastable.
      lam: the 1D-Up radius (metres), scalar or broadcastable to ``batch``.

    Returns:
      ``(position_cov (*batch, 3, 3) m^2, rotation_cov (*batch, 3, 3) rad^2)``: ``J diag(exp(s)) J^T``
      with ``J`` the ``jax.jacfwd`` of :func:`cga.pose_from_motor` at the predicted motor (normalisation
      included), for the position and for the rotation vector (axis times geodesic angle, in the frame
      of the predicted rotation). Valid while the noise is small against the decode's curvature.
    """
    c = _coeffs(pred_motor)
    s = coefficient_log_variance(log_variance).astype(c.dtype)
    batch = jnp.broadcast_shapes(c.shape[:-1], s.shape[:-1], jnp.shape(lam))
    flat = jnp.broadcast_to(c, batch + (8,)).reshape(-1, 8)
    lam_flat = jnp.broadcast_to(jnp.asarray(lam, c.dtype), batch).reshape(-1)
    variance = jnp.exp(jnp.broadcast_to(s, batch + (8,))).reshape(-1, 1, 8)
    t_jac, r_jac = jax.vmap(_decode_jacobians)(flat, lam_flat)
    cov = lambda j: jnp.einsum("nik,njk->nij", j * variance, j).reshape(batch + (3, 3))  # noqa: E731
    return cov(t_jac), cov(r_jac)


def chi3_quantile_factor(level: float) -> float:
    """``q / sigma`` at ``level`` in the isotropic model (module docstring): ``chi(3).ppf(level) / sqrt(3)``."""
    return float(scipy.stats.chi(3).ppf(level)) / math.sqrt(3.0)


def predicted_error_quantiles(pred_motor, log_variance, lam, levels: Sequence[float] = LEVELS) -> dict:
    """The predicted error distribution of a learned motor variance, per frame (see :func:`pose_covariance`).

    Returns:
      ``{"position_sigma": (*batch,), "rotation_sigma_deg": (*batch,), "position_68": ...,
      "rotation_68_deg": ..., ...}``: the RMS predicted errors ``sqrt(trace(cov))`` (positions in the units
      of ``lam``, the training target space, not yet metres; rotation: of the
      rotation vector, whose norm is the geodesic angle ``2 arccos|<q^, q>|``, so the factor 2 of the
      quaternion's half-angle is included) and, per level, the error quantile under the isotropic chi-3
      model, ``sigma * chi(3).ppf(level) / sqrt(3)``. Keys name levels in percent (``0.68`` -> ``68``).
    """
    position_cov, rotation_cov = pose_covariance(pred_motor, log_variance, lam)
    trace = lambda cov: jnp.trace(cov, axis1=-2, axis2=-1)  # noqa: E731
    out = {
        "position_sigma": jnp.sqrt(trace(position_cov)),
        "rotation_sigma_deg": jnp.degrees(jnp.sqrt(trace(rotation_cov))),
    }
    for level in levels:
        factor = chi3_quantile_factor(level)
        out[f"position_{_percent(level)}"] = factor * out["position_sigma"]
        out[f"rotation_{_percent(level)}_deg"] = factor * out["rotation_sigma_deg"]
    return out


# ---------------------------------------------------------------------------------------------------
# Statistics over frames (host side, NumPy)


def _percent(fraction: float) -> str:
    return f"{100.0 * fraction:g}"


def _frames(*arrays) -> list[np.ndarray]:
    out = [np.asarray(a, np.float64).reshape(-1) for a in arrays]
    if len({a.size for a in out}) != 1 or out[0].size == 0:
        raise ValueError(f"expected non-empty per-frame arrays of one length, got {[a.size for a in out]}")
    return out


def spearman(uncertainty, error) -> float:
    """Spearman rank correlation of ``(N,)`` uncertainties and ``(N,)`` errors (ties get average ranks);
    in ``[-1, 1]``, NaN when either is constant."""
    u, e = _frames(uncertainty, error)
    ru, re = scipy.stats.rankdata(u), scipy.stats.rankdata(e)
    ru, re = ru - ru.mean(), re - re.mean()
    denominator = math.sqrt(float(np.sum(ru * ru) * np.sum(re * re)))
    return float(np.sum(ru * re) / denominator) if denominator > 0 else math.nan


def _kept(fraction: float, n: int) -> int:
    """Frames kept at ``fraction``: the fewest covering it, ``ceil(fraction * n)``, at least 1."""
    return max(1, int(math.ceil(round(fraction * n, 9))))


def _prefix_medians(errors_in_order: np.ndarray, fractions) -> np.ndarray:
    n = errors_in_order.size
    return np.array([np.median(errors_in_order[: _kept(f, n)]) for f in fractions])


def rejection_curve(uncertainty, error, fractions: Sequence[float] = (1.0, 0.75, 0.5, 0.25, 0.1)) -> dict:
    """Median error of the most confident ``fraction`` of frames, per fraction.

    Frames ``(N,)`` are ranked by ``uncertainty``, lowest first (ties in frame order); ``ceil(fraction N)``
    frames are kept (at least one). Returns ``{"100": ..., "75": ..., ...}`` (percent keys), in the units
    of ``error``.
    """
    u, e = _frames(uncertainty, error)
    medians = _prefix_medians(e[np.argsort(u, kind="stable")], fractions)
    return {_percent(f): float(m) for f, m in zip(fractions, medians)}


def rejection_curves(uncertainty, error, fractions: Sequence[float] = (1.0, 0.75, 0.5, 0.25, 0.1)) -> dict:
    """:func:`rejection_curve` for three orders of the frames ``(N,)``: ``{"uncertainty": ranked by it,
    "oracle": ranked by the error itself, "random": the mean over RANDOM_PERMUTATIONS seeded random
    orders}``, each ``{"100": median error, "75": ..., ...}`` in the units of ``error``."""
    u, e = _frames(uncertainty, error)
    rng = np.random.default_rng(RANDOM_SEED)
    random = np.mean([_prefix_medians(e[rng.permutation(e.size)], fractions) for _ in range(RANDOM_PERMUTATIONS)],
                     axis=0)
    return {"uncertainty": rejection_curve(u, e, fractions), "oracle": rejection_curve(e, e, fractions),
            "random": {_percent(f): float(m) for f, m in zip(fractions, random)}}


def rejection_area(uncertainty, error, num: int | None = 100) -> dict[str, float]:
    """Area under the median-error vs fraction-kept curve, for three orders of the frames ``(N,)``.

    The area is the mean of the curve over the fractions ``k / num``, ``k = 1 .. num`` (a right Riemann
    sum over ``(0, 1]``; ``num=None`` uses ``k / N``, every frame count), in the units of ``error``; lower
    is better. Returns ``{"uncertainty": ranked by uncertainty, "oracle": ranked by the error itself (the
    lowest possible), "random": the mean over RANDOM_PERMUTATIONS seeded random orders}``.
    """
    u, e = _frames(uncertainty, error)
    grid = np.arange(1, (num or e.size) + 1) / (num or e.size)
    area = lambda order: float(np.mean(_prefix_medians(e[order], grid)))  # noqa: E731
    rng = np.random.default_rng(RANDOM_SEED)
    random = [area(rng.permutation(e.size)) for _ in range(RANDOM_PERMUTATIONS)]
    return {
        "uncertainty": area(np.argsort(u, kind="stable")),
        "oracle": area(np.argsort(e, kind="stable")),
        "random": float(np.mean(random)),
    }


def calibration(position_error, position_sigma, rotation_error, rotation_sigma, levels=LEVELS) -> dict:
    """Share of frames whose error is within the predicted quantile, per level (isotropic chi-3 model).

    Args:
      position_error, position_sigma: ``(N,)`` metres; the sigma is the RMS predicted error.
      rotation_error, rotation_sigma: ``(N,)`` degrees (geodesic angle; RMS predicted angle).
      levels: probabilities in ``(0, 1)``.

    Returns:
      ``{"position_within_68": share, "rotation_within_68": share, "expected_within_68": 0.68, ...}``:
      within means ``error <= sigma * chi(3).ppf(level) / sqrt(3)`` (the position error a 3-D Gaussian
      with per-axis sigma ``sigma / sqrt(3)``; the rotation vector likewise, for small angles).
    """
    pe, ps, re, rs = _frames(position_error, position_sigma, rotation_error, rotation_sigma)
    out = {}
    for level in levels:
        key, factor = _percent(level), chi3_quantile_factor(level)
        out[f"position_within_{key}"] = float(np.mean(pe <= factor * ps))
        out[f"rotation_within_{key}"] = float(np.mean(re <= factor * rs))
        out[f"expected_within_{key}"] = float(level)
    return out


def reliability(sigma, error, bins: int = 10) -> dict[str, np.ndarray]:
    """Predicted vs observed RMS error in bins of equal frame count, for a reliability plot.

    Frames ``(N,)`` are sorted by ``sigma`` (RMS predicted error) and split into ``min(bins, N)`` groups
    whose sizes differ by at most one. Returns ``{"predicted_rms": (bins,), "observed_rms": (bins,),
    "count": (bins,)}``: ``sqrt(mean sigma^2)`` and ``sqrt(mean error^2)`` per bin, units of the inputs;
    a calibrated sigma puts the points on the diagonal.
    """
    s, e = _frames(sigma, error)
    groups = np.array_split(np.argsort(s, kind="stable"), min(bins, s.size))
    rms = lambda x: np.array([math.sqrt(float(np.mean(np.square(x[g])))) for g in groups])  # noqa: E731
    return {"predicted_rms": rms(s), "observed_rms": rms(e), "count": np.array([g.size for g in groups])}
