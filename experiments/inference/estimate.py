"""One pose estimate from a network's motors: test-time views, ensemble members, smoothing, sigmas.

Every prediction of the package comes through :func:`combine` (``evaluate`` over a dataset split,
``localize`` and ``experiments.load_run`` over photos, the studies): motors ``(V, N, 8)`` of ``V``
test-time views of ``N`` images, one such array per ensemble member, in the network's target space.
A member's views are averaged on the motor manifold (``posenet.uncertainty.ensemble_pose``, the
``cga.mean``), then the members' view-averaged motors are. The uncertainty estimators (their sigmas are
:data:`SIGMAS`, the predicted RMS errors in metres and degrees):

- ``"ensemble"``: the members' spread about their mean (an ensemble of two or more runs);
- ``"tta"``: the views' spread about their mean (one run, ``V > 1``);
- ``"learned"``: the learned variance of the first view (one run trained with
  ``config.model.uncertainty = "motor_variance"``), propagated to the pose
  (``posenet.uncertainty.predicted_error_quantiles``);
- ``"refinement"``: not made here: a refined pose's PnP covariance (``experiments.refinement.refine``).

:func:`primary` is the one ``localize`` reports when several are on (``ensemble``, then ``tta``, then
``learned``; ``evaluate`` reports them all). :func:`smooth` replaces each motor by the ``cga.mean`` of a
window of frames of its sequence.
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

import cga
from posenet import uncertainty

SIGMAS = ("position_sigma_m", "rotation_sigma_deg")  # an estimator's per-image sigmas, metres and degrees
ESTIMATORS = ("ensemble", "tta", "learned", "refinement")  # in the order primary() prefers them; "refinement":
#                                                            the PnP covariance of a refined pose
#                                                            (experiments.refinement.refine)


def in_metres(position_sigma, rotation_sigma_deg, scale) -> dict:
    """:data:`SIGMAS` ``(N,)`` from a position sigma in target-space units (times ``scale``, metres per
    unit: ``datasets.targets.PositionNormalization.scale``) and a rotation sigma in degrees: the one place
    a sigma becomes metres. NumPy arrays give float64 NumPy arrays; JAX arrays stay JAX arrays (inside a
    traced function, ``experiments.inference.exporter``)."""
    if isinstance(position_sigma, jax.Array):
        return {"position_sigma_m": position_sigma * scale, "rotation_sigma_deg": rotation_sigma_deg}
    return {"position_sigma_m": np.asarray(position_sigma, np.float64) * float(scale),
            "rotation_sigma_deg": np.asarray(rotation_sigma_deg, np.float64)}


def spread(motors: np.ndarray, lam: float, scale: float) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """``(K, N, 8)`` motors of K views or members -> their mean ``(N, 8)`` and :data:`SIGMAS` ``(N,)``, the
    RMS spread about it (``posenet.uncertainty.ensemble_pose``; positions times ``scale``)."""
    mean, position_sigma, rotation_sigma = uncertainty.ensemble_pose(jnp.asarray(motors, jnp.float32), float(lam))
    return np.asarray(mean), in_metres(np.asarray(position_sigma), np.asarray(rotation_sigma), scale)


def learned(motors: np.ndarray, log_variance: np.ndarray, lam: float, scale: float) -> dict[str, np.ndarray]:
    """:data:`SIGMAS` ``(N,)`` of a learned variance: motors ``(N, 8)`` with log-variances ``(N, 8)``
    propagated to the pose (``posenet.uncertainty.predicted_error_quantiles``), positions times ``scale``."""
    out = uncertainty.predicted_error_quantiles(jnp.asarray(motors, jnp.float32), jnp.asarray(log_variance),
                                                float(lam), levels=())
    return in_metres(np.asarray(out["position_sigma"]), np.asarray(out["rotation_sigma_deg"]), scale)


def combine(members: Sequence[np.ndarray], lam: float, scale: float,
            log_variance: np.ndarray | None = None) -> tuple[np.ndarray, dict[str, dict[str, np.ndarray]]]:
    """The estimate of ``members`` (one ``(V, N, 8)`` array of view motors per run, see the module
    docstring) and ``log_variance`` ``(N, 8)`` (the first run's first view, None without a learned
    variance): ``(motor (N, 8), {estimator: SIGMAS (N,)})``. One run and one view: its motors as they are."""
    if not members:
        raise ValueError("combine: no run's motors")
    sigmas: dict[str, dict[str, np.ndarray]] = {}
    averaged = []
    for views in members:
        views = np.asarray(views)
        if views.ndim != 3 or views.shape[-1] != 8:
            raise ValueError(f"combine: expected (views, N, 8) motors per run, got {views.shape}")
        if len(views) == 1:
            averaged.append(views[0])
            continue
        mean, view_sigmas = spread(views, lam, scale)
        averaged.append(mean)
        if len(members) == 1:
            sigmas["tta"] = view_sigmas
    if len(members) > 1:
        motor, sigmas["ensemble"] = spread(np.stack(averaged), lam, scale)
        return motor, sigmas
    if log_variance is not None:
        sigmas["learned"] = learned(np.asarray(members[0])[0], log_variance, lam, scale)
    return averaged[0], sigmas


def primary(sigmas: dict[str, dict[str, np.ndarray]]) -> str | None:
    """The estimator ``localize`` reports: the first of :data:`ESTIMATORS` in ``sigmas``, or None."""
    return next((name for name in ESTIMATORS if name in sigmas), None)


def smooth(motors: np.ndarray, window: int, sequences: np.ndarray | None = None) -> np.ndarray:
    """``(N, 8)`` motors of consecutive frames -> ``(N, 8)``: each the ``cga.mean`` of the ``window`` frames
    centred on it within its sequence (``sequences`` ``(N,)`` labels, consecutive frames of one sequence
    adjacent; None: one sequence), fewer at a sequence's ends. ``window <= 1``: unchanged."""
    motors = np.asarray(motors)
    if window <= 1 or len(motors) < 2:
        return motors
    labels = np.zeros(len(motors)) if sequences is None else np.asarray(sequences)
    starts = np.flatnonzero(np.r_[True, labels[1:] != labels[:-1]])
    out = np.array(motors)
    for start, stop in zip(starts, np.r_[starts[1:], len(motors)]):
        out[start:stop] = _smooth_one(motors[start:stop], window)
    return out


def _smooth_one(motors: np.ndarray, window: int) -> np.ndarray:
    if len(motors) < 2:
        return motors
    half = window // 2
    offsets = np.arange(-half, window - half)
    index = np.arange(len(motors))[:, None] + offsets[None, :]
    weights = ((index >= 0) & (index < len(motors))).astype(motors.dtype)
    windows = motors[np.clip(index, 0, len(motors) - 1)]  # (N, window, 8); out-of-range frames weigh 0
    return np.asarray(cga.mean(jnp.asarray(windows), weights=jnp.asarray(weights), axis=1).coeffs)


def decode(motors: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Motors ``(N, 8)`` -> target-space positions ``(N, 3)`` and quaternions ``(N, 4)`` (float32, as the
    network decodes its own)."""
    position, quaternion = cga.pose_from_motor(jnp.asarray(motors, jnp.float32), float(lam))
    return np.asarray(position), np.asarray(quaternion)
