"""Split-conformal calibration of the uncertainty sigmas: bounds that hold a frame's error with a known chance.

An estimator's sigmas (:data:`experiments.inference.estimate.SIGMAS`: predicted RMS errors, metres and
degrees) rank frames well but are not calibrated: ``sigma`` is not the error's 68 % quantile. On ``n``
calibration frames (held out from training, e.g. the validation split) :func:`fit` takes for each metric the
nonconformity scores ``error_i / sigma_i`` and, for each level ``alpha``, the scale
``s_alpha`` = the ``ceil((n + 1) alpha)``-th smallest score (``inf`` when that rank exceeds ``n``). For a new
frame exchangeable with the calibration frames, ``error <= s_alpha * sigma`` holds with probability
``>= alpha`` (split conformal prediction; the guarantee is marginal, averaged over frames and calibration
sets, not per frame). :func:`bounds` gives the per-frame bounds, :func:`coverage` the share of frames that
they hold (:func:`within_bounds` per frame), :func:`coverage_interval` a Wilson interval for such a share.

A run's calibrations live in one JSON file, ``<workdir>/calibration.json`` (:data:`FILENAME`, or a map
directory's): ``{"kind": KIND, "version": 1, "entries": {key: calibration}}``, the key naming the estimator
and everything its sigmas depend on (:func:`context_key`). :func:`store` adds or replaces one key, atomically,
and refuses a file that is not such a file; :func:`load` reads one key back.

Frames are kept where the sigma is finite and positive and the error finite, in both metrics; the others are
counted (``num_excluded``), never silently dropped. Levels come from ``config.calibration.levels``.
"""

from __future__ import annotations

import fractions
import hashlib
import json
import math
import os
import tempfile
from typing import Sequence

import numpy as np
import scipy.stats

from experiments.inference.estimate import ESTIMATORS, SIGMAS

FILENAME = "calibration.json"  # in a run's workdir (or a map directory)
KIND = "cga-posenet calibration"  # the marker of a calibration file: store() writes only files that carry it
VERSION = 1
LEVELS = (0.68, 0.95)  # mirrors configs/default.py config.calibration.levels; pass the config's where there is one
# metric -> (sigma key, error key, unit suffix of its bounds)
METRICS = {"position": (SIGMAS[0], "position_error_m", "m"), "rotation": (SIGMAS[1], "rotation_error_deg", "deg")}
METHOD = ("split-conformal: scale_alpha = the ceil((n + 1) alpha)-th smallest of error / sigma over the n "
          "calibration frames (inf when that rank exceeds n); the bound scale_alpha * sigma holds a new "
          "exchangeable frame's error with probability >= alpha")
_ENTRY_KEYS = ("estimator", "fitted_on", "levels", "num_frames", "num_excluded", "scales", "method")


def percent(level: float) -> int:
    """A level's name in keys: ``0.68 -> 68``."""
    return round(100 * level)


def _check_levels(levels: Sequence[float]) -> tuple[float, ...]:
    levels = tuple(float(a) for a in levels)
    if not levels or not all(0.0 < a < 1.0 for a in levels):
        raise ValueError(f"calibration levels {levels}: expected one or more numbers in (0, 1)")
    if len({percent(a) for a in levels}) != len(levels):
        raise ValueError(f"calibration levels {levels}: two round to the same whole percent (their key names)")
    return levels


def _kept(sigmas: dict, errors: dict) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], np.ndarray]:
    """``({metric: (sigma (n,), error (n,))}, kept (N,) bools)``: the frames whose sigmas are finite and
    positive and whose errors are finite, in every metric (float64)."""
    arrays = {m: (np.asarray(sigmas[s], np.float64), np.asarray(errors[e], np.float64))
              for m, (s, e, _) in METRICS.items()}
    shapes = {a.shape for pair in arrays.values() for a in pair}
    if len(shapes) != 1 or len(next(iter(shapes))) != 1:
        raise ValueError(f"calibration: expected (N,) arrays of one length, got shapes {sorted(shapes)}")
    kept = np.logical_and.reduce([np.isfinite(s) & (s > 0) & np.isfinite(e) for s, e in arrays.values()])
    return {m: (s[kept], e[kept]) for m, (s, e) in arrays.items()}, kept


def rank(n: int, level: float) -> int:
    """The 1-based rank ``ceil((n + 1) level)`` of the conformal quantile among ``n`` scores, with ``level``
    taken as the decimal it is written as (``0.95``, not its binary neighbour ``0.94999...``)."""
    return math.ceil(fractions.Fraction(repr(float(level))) * (n + 1))


def frames_fingerprint(image_paths: Sequence[str], positions: np.ndarray) -> str:
    """What a calibration was fitted on, as ``"<n> frames, sha1 <12 hex digits>"`` of the frames' image paths
    and true camera centres ``positions`` ``(n, 3)`` (to a micrometre), independent of their order: a
    calibration stored with it can be checked against the validation frames of today."""
    positions = np.asarray(positions, np.float64).reshape(-1, 3)
    if len(positions) != len(image_paths):
        raise ValueError(f"frames_fingerprint: {len(image_paths)} paths but {len(positions)} positions")
    lines = sorted(f"{p} {x:.6f} {y:.6f} {z:.6f}" for p, (x, y, z) in zip(image_paths, positions))
    digest = hashlib.sha1("\n".join(lines).encode()).hexdigest()
    return f"{len(lines)} frames, sha1 {digest[:12]}"


def fit(sigmas: dict, errors: dict, levels: Sequence[float], *, estimator: str, fitted_on: str,
        frames: str | None = None) -> dict:
    """The split-conformal scales of one estimator's sigmas on calibration frames.

    Args:
      sigmas: :data:`SIGMAS` ``(N,)`` (metres, degrees) of the calibration frames.
      errors: ``position_error_m``, ``rotation_error_deg`` ``(N,)``: their actual errors.
      levels: coverage levels ``alpha`` in (0, 1) (``config.calibration.levels``).
      estimator: the estimator the sigmas are of (one of ``estimate.ESTIMATORS``).
      fitted_on: free text saying what the frames were, e.g. ``"validation split of
        synthetic_scene/courtyard, 150 frames, tta=5"``.
      frames: the frames' :func:`frames_fingerprint`, stored as ``frames`` (None: not stored).

    Returns:
      A JSON-ready dict: ``estimator``, ``fitted_on``, ``levels``, ``num_frames`` (kept), ``num_excluded``
      (a non-finite or non-positive sigma or a non-finite error), ``scales`` (``{"position_68": s, ...}``,
      dimensionless; ``inf`` where ``ceil((n + 1) alpha) > n``: too few frames for that level), ``method``
      and, when given, ``frames``.
    """
    if estimator not in ESTIMATORS:
        raise ValueError(f"calibration: unknown estimator {estimator!r}, expected one of {ESTIMATORS}")
    levels = _check_levels(levels)
    kept_arrays, kept = _kept(sigmas, errors)
    n = int(kept.sum())
    if n == 0:
        raise ValueError(f"calibration of {estimator!r}: no frame has a finite positive sigma and a finite error")
    ranks = np.array([rank(n, a) for a in levels])
    scales = {}
    for metric, (sigma, error) in kept_arrays.items():
        scores = np.sort(error / sigma)
        picked = np.where(ranks <= n, scores[np.minimum(ranks, n) - 1], np.inf)
        scales.update({f"{metric}_{percent(a)}": float(s) for a, s in zip(levels, picked)})
    out = {"estimator": estimator, "fitted_on": str(fitted_on), "levels": list(levels), "num_frames": n,
           "num_excluded": int(kept.size - n), "scales": scales, "method": METHOD}
    if frames is not None:
        out["frames"] = str(frames)
    return out


def bounds(calibration: dict, sigmas: dict) -> dict[str, np.ndarray]:
    """Per-frame error bounds ``scale_alpha * sigma`` (N,) float64: ``position_bound_68_m`` (metres),
    ``rotation_bound_68_deg`` (degrees), ... for each level of ``calibration`` (:func:`fit`). A frame whose
    sigma is non-finite or not positive gets NaN (no bound); an ``inf`` scale gives ``inf`` bounds."""
    out = {}
    for metric, (sigma_key, _, unit) in METRICS.items():
        sigma = np.asarray(sigmas[sigma_key], np.float64)
        usable = np.isfinite(sigma) & (sigma > 0)
        for a in calibration["levels"]:
            scale = calibration["scales"][f"{metric}_{percent(a)}"]
            out[f"{metric}_bound_{percent(a)}_{unit}"] = np.where(usable, scale * np.where(usable, sigma, 1.0),
                                                                  np.nan)
    return out


def within_bounds(calibration: dict, sigmas: dict, errors: dict) -> dict[str, np.ndarray]:
    """``{"coverage_position_68": (n,) bools, ...}``: whether each kept frame's error is within its bound
    (:func:`bounds`), over the ``n`` frames with a finite positive sigma and finite error in both metrics."""
    kept_arrays, kept = _kept(sigmas, errors)
    if not kept.any():
        raise ValueError("calibration coverage: no frame has a finite positive sigma and a finite error")
    return {f"coverage_{metric}_{percent(a)}": error <= calibration["scales"][f"{metric}_{percent(a)}"] * sigma
            for metric, (sigma, error) in kept_arrays.items() for a in calibration["levels"]}


def coverage(calibration: dict, sigmas: dict, errors: dict) -> dict[str, float]:
    """The share of frames whose error is within its bound, per metric and level: exactly the keys
    ``coverage_position_68``, ``coverage_position_95``, ``coverage_rotation_68``, ``coverage_rotation_95``
    (for the default levels), over the frames :func:`within_bounds` keeps. Nominal: the level."""
    return {key: float(np.mean(h)) for key, h in within_bounds(calibration, sigmas, errors).items()}


def coverage_interval(hits: np.ndarray, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval ``(low, high)`` at ``confidence`` of the share of True in ``hits``
    (``(n,)`` bools, e.g. one entry of :func:`within_bounds`): what a coverage measured on n frames tells."""
    hits = np.asarray(hits, bool).ravel()
    if hits.size == 0:
        raise ValueError("coverage_interval: no frames")
    ci = scipy.stats.binomtest(int(hits.sum()), int(hits.size)).proportion_ci(confidence, method="wilson")
    return float(ci.low), float(ci.high)


def context_key(estimator: str, **context) -> str:
    """The key of a calibration in :data:`FILENAME`: the estimator and, sorted by name, everything its sigmas
    depend on, e.g. ``context_key("tta", tta=5, checkpoint=1200)`` -> ``'tta[checkpoint=1200,tta=5]'``.
    Values are JSON scalars or lists of them (written as JSON, so ``"1"`` and ``1`` differ)."""
    if estimator not in ESTIMATORS:
        raise ValueError(f"calibration: unknown estimator {estimator!r}, expected one of {ESTIMATORS}")
    parts = []
    for name in sorted(context):
        value = context[name]
        if isinstance(value, tuple):
            value = list(value)
        if not all(v is None or isinstance(v, (str, int, float, bool))
                   for v in (value if isinstance(value, list) else [value])):
            raise ValueError(f"calibration context {name}={value!r}: expected a string, number, bool, None "
                             "or a list of them")
        parts.append(f"{name}={json.dumps(value)}")
    return f"{estimator}[{','.join(parts)}]"


def file_in(directory: str) -> str:
    """The calibration file of a run's workdir or a map directory."""
    return os.path.join(directory, FILENAME)


def _read(path: str) -> dict | None:
    """The calibration file at ``path`` (None when there is none); ValueError when it is another file."""
    if not os.path.exists(path):
        return None
    try:
        with open(path) as f:
            content = json.load(f)
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"{path} is not a calibration file (not JSON: {error}); it is left as it is") from error
    if not (isinstance(content, dict) and content.get("kind") == KIND and isinstance(content.get("entries"), dict)):
        raise ValueError(f"{path} is not a calibration file (expected {{'kind': {KIND!r}, 'entries': {{...}}}}); "
                         "it is left as it is")
    if content.get("version") != VERSION:
        raise ValueError(f"{path}: calibration file version {content.get('version')!r}, this code reads {VERSION}")
    return content


def load(path: str, key: str) -> dict | None:
    """The calibration stored under ``key`` (:func:`context_key`) in the file ``path``; None when the file or
    the key is absent. Raises ValueError when ``path`` is not a calibration file."""
    content = _read(path)
    return None if content is None else content["entries"].get(key)


def store(path: str, key: str, calibration: dict) -> None:
    """Adds or replaces ``key``'s calibration (:func:`fit`) in the file ``path``, creating it if need be; the
    other keys stay. Written to a temporary file in the same folder and moved over ``path`` (``os.replace``),
    so a reader sees the old file or the new one, never half of one (an ``inf`` scale is written as
    ``Infinity``, the JSON extension Python's ``json`` reads back). Raises ValueError, leaving the file as
    it is, when ``path`` holds something that is not a calibration file or ``calibration`` is not one."""
    missing = [k for k in _ENTRY_KEYS if k not in calibration]
    if missing:
        raise ValueError(f"store {key!r}: not a calibration (missing {missing}); see calibration.fit")
    if not key.startswith(f"{calibration['estimator']}["):
        raise ValueError(f"store {key!r}: the calibration is of estimator {calibration['estimator']!r}")
    content = _read(path) or {"kind": KIND, "version": VERSION, "entries": {}}
    content["entries"][key] = calibration
    folder = os.path.dirname(os.path.abspath(path))
    handle, temporary = tempfile.mkstemp(prefix=f".{FILENAME}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(handle, "w") as f:
            json.dump(content, f, indent=2, sort_keys=True)
            f.flush()
            os.fsync(f.fileno())
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.remove(temporary)
        raise
