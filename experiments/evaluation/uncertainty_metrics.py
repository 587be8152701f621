"""An evaluation's uncertainty (issue 26): each estimator's predicted errors, judged against the actual ones.

Estimators (:data:`ESTIMATORS`), each giving per frame ``position_sigma_m`` and ``rotation_sigma_deg``
(predicted RMS errors, metres and degrees): ``"ensemble"`` (several workdirs: the members' spread about
their mean), ``"tta"`` (``tta > 1``: the views' spread), ``"learned"`` (a run trained with
``config.model.uncertainty = "motor_variance"``: its variance propagated through the decoding). For each,
:func:`entry` is ``results.json["uncertainty"][name]`` (Spearman correlations, error-rejection curves
against the oracle and random orders with their areas, and for the learned variance calibration and
reliability; :mod:`posenet.uncertainty` computes them), :func:`columns` its ``predictions.csv`` columns and
:func:`write_figures` ``figures/uncertainty_rejection.png`` (and ``uncertainty_reliability.png``). Given a
split-conformal calibration of an estimator (:mod:`experiments.inference.calibration`, fitted on other
frames), its entry adds the coverage of the calibrated bounds on these frames and its columns the bounds.
"""

from __future__ import annotations

import os

import numpy as np
from absl import logging

from experiments.evaluation import plots
from experiments.inference import calibration as conformal
from experiments.inference.estimate import ESTIMATORS, SIGMAS
from posenet import uncertainty

REJECTION_FIGURE = "uncertainty_rejection.png"
RELIABILITY_FIGURE = "uncertainty_reliability.png"
FIGURE_FRACTIONS = tuple(float(f) for f in np.linspace(1.0, 0.05, 20))  # kept shares drawn in the figure


def _finite(sigmas: dict, errors: dict) -> tuple[np.ndarray, ...]:
    """``(position_sigma, rotation_sigma, position_error, rotation_error, kept)``: the frames where all four
    are finite (``kept`` (N,) bools; the others are counted in :func:`entry`, never silently dropped)."""
    arrays = [np.asarray(a, np.float64) for a in (sigmas["position_sigma_m"], sigmas["rotation_sigma_deg"],
                                                   errors["position_error_m"], errors["rotation_error_deg"])]
    kept = np.logical_and.reduce([np.isfinite(a) for a in arrays])
    return (*(a[kept] for a in arrays), kept)


def calibrated_on(calibration: dict) -> str:
    """What a calibration is, in words: ``"split-conformal scales of position and rotation sigmas at 68/95 %,
    <its fitted_on>"``."""
    levels = "/".join(str(conformal.percent(a)) for a in calibration["levels"])
    return f"split-conformal scales of position and rotation sigmas at {levels} %, {calibration['fitted_on']}"


def entry(name: str, sigmas: dict, errors: dict, calibration: dict | None = None) -> dict:
    """``results.json["uncertainty"][name]`` for per-frame ``sigmas`` (:data:`SIGMAS` ``(N,)``) and the
    evaluation's per-frame ``errors`` (``position_error_m``, ``rotation_error_deg`` ``(N,)``).

    Keys: ``num_frames``, ``num_nonfinite`` (frames left out: a non-finite sigma or error),
    ``median_position_sigma_m``, ``median_rotation_sigma_deg``, ``spearman_position``,
    ``spearman_rotation``, ``rejection_position_m`` / ``rejection_rotation_deg`` (median error of the most
    confident 100/75/50/25/10 %, keys ``"100"`` ...), the same with ``_oracle`` and ``_random`` appended,
    ``rejection_area_position_m`` / ``rejection_area_rotation_deg`` (``{"uncertainty", "oracle",
    "random"}``, lower is better) and, for ``"learned"``, ``calibration`` (shares within the 68 % and 95 %
    quantiles of the chi-3 model, with the expected shares) and ``reliability_position_m`` /
    ``reliability_rotation_deg`` (predicted against observed RMS error in 10 bins). With ``calibration``
    (:func:`experiments.inference.calibration.fit` of this estimator on other frames), also
    ``coverage_position_68``, ``coverage_position_95``, ``coverage_rotation_68``, ``coverage_rotation_95``
    (shares of these frames within the calibrated bounds; nominal: the level) and ``calibrated_on``
    (:func:`calibrated_on`). The learned variance's ``calibration`` is its chi-3 model, a different thing.
    """
    if calibration is not None and calibration["estimator"] != name:
        raise ValueError(f"uncertainty {name!r}: given the calibration of {calibration['estimator']!r}")
    ps, rs, pe, re, kept = _finite(sigmas, errors)
    if not kept.any():
        raise ValueError(f"uncertainty {name!r}: no frame has a finite sigma and error")
    if not kept.all():
        logging.warning("uncertainty %r: %d of %d frames left out (non-finite sigma or error)", name,
                        int((~kept).sum()), kept.size)
    out = {"num_frames": int(kept.sum()), "num_nonfinite": int((~kept).sum()),
           "median_position_sigma_m": float(np.median(ps)), "median_rotation_sigma_deg": float(np.median(rs)),
           "spearman_position": uncertainty.spearman(ps, pe), "spearman_rotation": uncertainty.spearman(rs, re)}
    for key, sigma, error in (("position_m", ps, pe), ("rotation_deg", rs, re)):
        curves = uncertainty.rejection_curves(sigma, error)
        out[f"rejection_{key}"] = curves["uncertainty"]
        out[f"rejection_{key}_oracle"] = curves["oracle"]
        out[f"rejection_{key}_random"] = curves["random"]
        out[f"rejection_area_{key}"] = uncertainty.rejection_area(sigma, error)
    if name == "learned":
        out["calibration"] = uncertainty.calibration(pe, ps, re, rs)
        for key, sigma, error in (("position_m", ps, pe), ("rotation_deg", rs, re)):
            out[f"reliability_{key}"] = {k: v.tolist() for k, v in uncertainty.reliability(sigma, error).items()}
    if calibration is not None:
        out.update(conformal.coverage(calibration, sigmas, errors))
        out["calibrated_on"] = calibrated_on(calibration)
    return out


def _check_calibrations(all_sigmas: dict[str, dict], calibrations: dict[str, dict] | None) -> dict[str, dict]:
    calibrations = calibrations or {}
    stray = set(calibrations) - set(all_sigmas)
    if stray:
        raise ValueError(f"calibrations of estimators {sorted(stray)} without their sigmas "
                         f"(the sigmas are of {sorted(all_sigmas)})")
    return calibrations


def columns(all_sigmas: dict[str, dict], calibrations: dict[str, dict] | None = None) -> dict[str, np.ndarray]:
    """``predictions.csv`` columns ``<estimator>_position_sigma_m`` and ``<estimator>_rotation_sigma_deg``
    and, for an estimator in ``calibrations`` (name -> calibration), its bounds
    ``<estimator>_position_bound_68_m``, ``..._95_m``, ``<estimator>_rotation_bound_68_deg``, ``..._95_deg``."""
    calibrations = _check_calibrations(all_sigmas, calibrations)
    out = {}
    for name, sigmas in all_sigmas.items():
        out.update({f"{name}_{key}": np.asarray(sigmas[key], np.float64) for key in SIGMAS})
        if name in calibrations:
            out.update({f"{name}_{key}": bound
                        for key, bound in conformal.bounds(calibrations[name], sigmas).items()})
    return out


def report(all_sigmas: dict[str, dict], errors: dict, calibrations: dict[str, dict] | None = None) -> dict:
    """``results.json["uncertainty"]``: :func:`entry` of every estimator in ``all_sigmas`` (name -> sigmas),
    with its calibration where ``calibrations`` (name -> :func:`experiments.inference.calibration.fit`) has one."""
    unknown = set(all_sigmas) - set(ESTIMATORS)
    if unknown:
        raise ValueError(f"unknown uncertainty estimators {sorted(unknown)}: expected some of {ESTIMATORS}")
    calibrations = _check_calibrations(all_sigmas, calibrations)
    return {name: entry(name, sigmas, errors, calibrations.get(name)) for name, sigmas in all_sigmas.items()}


def write_figures(figures_dir: str, title: str, all_sigmas: dict[str, dict], errors: dict) -> list[str]:
    """The rejection curves of every estimator (position and rotation, with the oracle and random orders)
    and, for the learned variance, its reliability plot, into ``figures_dir``; returns the paths."""
    if not all_sigmas:
        return []
    os.makedirs(figures_dir, exist_ok=True)
    curves = {}
    for name, sigmas in all_sigmas.items():
        ps, rs, pe, re, _ = _finite(sigmas, errors)
        curves[name] = {key: uncertainty.rejection_curves(sigma, error, FIGURE_FRACTIONS)
                        for key, sigma, error in (("position", ps, pe), ("rotation", rs, re))}
    paths = [os.path.join(figures_dir, REJECTION_FIGURE)]
    plots.rejection_curves(curves, FIGURE_FRACTIONS, paths[0], f"{title}: error rejection")
    if "learned" in all_sigmas:
        ps, rs, pe, re, _ = _finite(all_sigmas["learned"], errors)
        paths.append(os.path.join(figures_dir, RELIABILITY_FIGURE))
        plots.reliability(uncertainty.reliability(ps, pe), uncertainty.reliability(rs, re), paths[-1],
                          f"{title}: learned variance")
    return paths
