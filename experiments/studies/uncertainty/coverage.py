"""Coverage and ranking of each estimator's sigmas on evaluated test walks, before and after the
split-conformal calibration (docs/uncertainty.md, issue 37).

Reads an evaluation's ``predictions.csv`` (``experiments.evaluate`` with an estimator on and its
calibration fitted on the validation split): per estimator, the frames' sigmas
``<estimator>_position_sigma_m`` / ``_rotation_sigma_deg``, their calibrated bounds
``<estimator>_position_bound_68_m`` ... and the errors they predict (``position_error_m`` /
``rotation_error_deg``; for ``refinement`` the refined poses' ``refined_*``, over the refined frames).
For each metric: Spearman's rank correlation of sigma and error (a calibration scales every sigma by one
factor, so it leaves the ranking as it is), the share of frames within the raw sigma read as a Gaussian's
1 and 2 sigma (before calibration) and within the 68 % and 95 % calibrated bounds (after). Intervals: 95 %
block bootstrap over each walk's frames (``experiments.studies.statistics.block_resample``, the study's
block length for the scene), ``samples`` resamples.

:func:`leave_one_walk_out` answers how close to nominal a calibration can be expected to come on a few test
walks, without the test walks: on an evaluation of the *validation* split, each walk's coverage when the
scales are fitted on the other walks (``experiments.inference.calibration.fit``). Their frame-weighted mean
says whether the method is biased, their spread how much one walk's (and so a few walks') coverage varies.

:func:`compare` answers whether one way of making an estimator's sigma beats another on the same frames
(e.g. an ensemble bagged by walk against one over seeds): A minus B of the median error, Spearman and the
calibrated coverages, with the frames resampled together in blocks within their walks, and Holm's
correction over every difference of one :func:`compare_table`.
"""

from __future__ import annotations

import csv
import os

import numpy as np
from scipy import stats

from experiments.inference import calibration
from experiments.studies import statistics

METRICS = {"position": ("position_sigma_m", "position_error_m", "m"),
           "rotation": ("rotation_sigma_deg", "rotation_error_deg", "deg")}
NAIVE = {68: 1.0, 95: 2.0}  # before calibration: the sigma read as a Gaussian's 1 and 2 sigma


def read_columns(eval_dir: str) -> dict[str, np.ndarray]:
    """``predictions.csv`` of an evaluation as float64 columns ``(N,)`` (``image_path`` as str)."""
    with open(os.path.join(eval_dir, "predictions.csv")) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{eval_dir}/predictions.csv: no frames")
    return {k: (np.array([r[k] for r in rows], object) if k == "image_path"
                else np.array([float(r[k]) for r in rows], np.float64)) for k in rows[0]}


def estimators(columns: dict) -> list[str]:
    """The estimators with sigma and bound columns in ``columns``."""
    return [k[: -len("_position_sigma_m")] for k in columns
            if k.endswith("_position_sigma_m") and k.replace("_sigma_m", "_bound_68_m") in columns]


def walks_of(image_paths: np.ndarray) -> np.ndarray:
    """``(N,)`` each frame's walk: the folder of its ``image_path`` (``"all"`` for a path without one)."""
    return np.array([os.path.dirname(str(p)) or "all" for p in image_paths], object)


def _interval(values_fn, groups, block: int, samples: int, seed: int) -> list[float]:
    rng = np.random.default_rng(seed)
    indices = statistics.block_resample(rng, groups, block, (samples,))
    replicates = np.array([values_fn(i) for i in indices])
    return [float(v) for v in np.nanpercentile(replicates, [2.5, 97.5])]


def estimator_rows(columns: dict, name: str, block: int, samples: int = 2000, seed: int = 0) -> dict:
    """``{metric: {"frames", "spearman", "spearman_ci", "naive_<level>", "naive_<level>_ci",
    "calibrated_<level>", "calibrated_<level>_ci", "calibrated_<level>_per_walk"}}`` of estimator ``name``
    (module docstring); ``calibrated_<level>_per_walk`` is ``{walk: share}``, each test walk's own coverage."""
    prefix = "refined_" if name == "refinement" else ""
    out = {}
    for metric, (sigma_key, error_key, unit) in METRICS.items():
        sigma = columns[f"{name}_{sigma_key}"]
        error = columns[f"{prefix}{error_key}"]
        bounds = {level: columns[f"{name}_{metric}_bound_{level}_{unit}"] for level in NAIVE}
        keep = np.isfinite(sigma) & (sigma > 0) & np.isfinite(error)
        walks = walks_of(columns["image_path"])[keep]
        sigma, error = sigma[keep], error[keep]
        bounds = {level: b[keep] for level, b in bounds.items()}
        groups = statistics.walk_blocks(walks, block)
        row = {"frames": int(len(sigma)), "spearman": float(stats.spearmanr(sigma, error)[0])}
        row["spearman_ci"] = _interval(lambda i: stats.spearmanr(sigma[i], error[i])[0], groups, block, samples, seed)
        for level, factor in NAIVE.items():
            naive = error <= factor * sigma
            calibrated = error <= bounds[level]
            row[f"naive_{level}"] = float(naive.mean())
            row[f"naive_{level}_ci"] = _interval(lambda i: naive[i].mean(), groups, block, samples, seed)
            row[f"calibrated_{level}"] = float(calibrated.mean())
            row[f"calibrated_{level}_ci"] = _interval(lambda i: calibrated[i].mean(), groups, block, samples, seed)
            row[f"calibrated_{level}_wilson_iid"] = list(calibration.coverage_interval(calibrated))
            row[f"calibrated_{level}_per_walk"] = {str(w): float(calibrated[walks == w].mean())
                                                   for w in sorted(set(walks))}
        row["median_error_over_sigma"] = float(np.median(error / sigma))
        out[metric] = row
    return out


def _estimator_arrays(columns: dict, name: str) -> tuple[dict, dict, np.ndarray]:
    """``(sigmas, errors, walks)`` of estimator ``name`` over the frames with usable sigmas and errors, as
    ``experiments.inference.calibration.fit`` takes them, and each frame's walk ``(n,)``."""
    prefix = "refined_" if name == "refinement" else ""
    sigmas = {sigma_key: columns[f"{name}_{sigma_key}"] for sigma_key, _, _ in METRICS.values()}
    errors = {error_key: columns[f"{prefix}{error_key}"] for _, error_key, _ in METRICS.values()}
    keep = np.logical_and.reduce([np.isfinite(v) & (v > 0) for v in sigmas.values()]
                                 + [np.isfinite(v) for v in errors.values()])
    return ({k: v[keep] for k, v in sigmas.items()}, {k: v[keep] for k, v in errors.items()},
            walks_of(columns["image_path"])[keep])


def leave_one_walk_out(columns: dict, name: str, levels=calibration.LEVELS) -> dict:
    """``{"coverage_position_68": {"per_walk": {walk: share}, "frames": {walk: n}, "mean": m, "sd": s,
    "expected_sd_of_3_walks": t}, ...}`` for estimator ``name`` of ``columns`` (an evaluation of the
    validation split): each walk's coverage with the scales fitted on every other walk. ``mean`` weighs the
    walks by their frames, ``sd`` is the walks' unweighted standard deviation (ddof 1), and
    ``expected_sd_of_3_walks`` ``= sd / sqrt(3)``: how far a three-walk test set's coverage may fall from the
    mean by the choice of walks alone."""
    sigmas, errors, walks = _estimator_arrays(columns, name)
    names = sorted(set(walks))
    if len(names) < 3:
        raise ValueError(f"leave_one_walk_out: {name} has frames of {len(names)} walk(s), expected at least 3")
    per_walk: dict[str, dict[str, float]] = {}
    for walk in names:
        fit_on, held = walks != walk, walks == walk
        fitted = calibration.fit({k: v[fit_on] for k, v in sigmas.items()}, {k: v[fit_on] for k, v in errors.items()},
                                 levels, estimator=name, fitted_on=f"every validation walk but {walk}")
        for key, share in calibration.coverage(fitted, {k: v[held] for k, v in sigmas.items()},
                                               {k: v[held] for k, v in errors.items()}).items():
            per_walk.setdefault(key, {})[walk] = share
    frames = {w: int((walks == w).sum()) for w in names}
    out = {}
    for key, shares in per_walk.items():
        values = np.array([shares[w] for w in names])
        sd = float(np.std(values, ddof=1))
        out[key] = {"per_walk": shares, "frames": frames,
                    "mean": float(np.average(values, weights=[frames[w] for w in names])),
                    "sd": sd, "expected_sd_of_3_walks": sd / np.sqrt(3.0)}
    return out


def _paired_quantities(columns: dict, name: str) -> dict[str, tuple]:
    """Per metric ``(sigma, error, within_68, within_95)`` ``(N,)`` of estimator ``name``, NaN-free frames
    marked by a last entry ``keep`` ``(N,)``."""
    prefix = "refined_" if name == "refinement" else ""
    out = {}
    for metric, (sigma_key, error_key, unit) in METRICS.items():
        sigma, error = columns[f"{name}_{sigma_key}"], columns[f"{prefix}{error_key}"]
        keep = np.isfinite(sigma) & (sigma > 0) & np.isfinite(error)
        out[metric] = (sigma, error, *(error <= columns[f"{name}_{metric}_bound_{level}_{unit}"]
                                       for level in NAIVE), keep)
    return out


def compare(columns_a: dict, columns_b: dict, name: str, block: int, samples: int = 2000, seed: int = 0) -> dict:
    """``{"<metric>_<quantity>": {"difference", "ci95", "p_value", "samples"}}``: A minus B for estimator
    ``name`` of two evaluations of the same frames (``predictions.csv`` columns, :func:`read_columns`), for
    ``quantity`` in ``median_error``, ``spearman``, ``calibrated_68``, ``calibrated_95`` and ``metric`` in
    position, rotation; over the frames usable in both. Both are resampled with the same frames, in blocks of
    ``block`` within each walk (``experiments.studies.statistics``), ``samples`` times.

    Raises:
      ValueError: the evaluations are not of the same frames in the same order.
    """
    paths_a, paths_b = columns_a["image_path"], columns_b["image_path"]
    if len(paths_a) != len(paths_b) or not np.array_equal(paths_a, paths_b):
        raise ValueError(f"compare {name}: the two evaluations are not of the same frames in the same order "
                         f"({len(paths_a)} and {len(paths_b)} frames)")
    a, b = _paired_quantities(columns_a, name), _paired_quantities(columns_b, name)
    out = {}
    for metric in METRICS:
        keep = a[metric][-1] & b[metric][-1]
        (sa, ea, a68, a95), (sb, eb, b68, b95) = ([v[keep] for v in x[metric][:-1]] for x in (a, b))
        rng = np.random.default_rng(seed)
        indices = statistics.block_resample(rng, statistics.walk_blocks(walks_of(paths_a)[keep], block), block,
                                            (samples,))
        quantities = {"median_error": lambda i: np.median(ea[i]) - np.median(eb[i]),
                      "spearman": lambda i: stats.spearmanr(sa[i], ea[i])[0] - stats.spearmanr(sb[i], eb[i])[0],
                      "calibrated_68": lambda i: a68[i].mean() - b68[i].mean(),
                      "calibrated_95": lambda i: a95[i].mean() - b95[i].mean()}
        for quantity, difference in quantities.items():
            replicates = np.array([difference(i) for i in indices])
            out[f"{metric}_{quantity}"] = statistics.bootstrap_interval(
                float(difference(np.arange(len(ea)))), replicates)
    return out


def compare_table(comparisons, samples: int = 2000, alpha: float = 0.05) -> dict:
    """``{label: {estimator: compare}}`` for ``comparisons``, a sequence of ``(label, eval dir A, eval dir
    B, block)`` (every estimator the two share), each difference with ``holm_adjusted_p`` and
    ``holm_significant`` added: Holm's correction over all the differences of the table."""
    out: dict[str, dict] = {}
    for label, dir_a, dir_b, block in comparisons:
        columns_a, columns_b = read_columns(dir_a), read_columns(dir_b)
        shared = [n for n in estimators(columns_a) if n in estimators(columns_b)]
        if not shared:
            raise ValueError(f"{label}: {dir_a} and {dir_b} have no estimator in common")
        out[label] = {name: compare(columns_a, columns_b, name, block, samples) for name in shared}
    entries = [e for by_estimator in out.values() for diffs in by_estimator.values() for e in diffs.values()]
    if entries:
        adjusted, significant = statistics.holm([e["p_value"] for e in entries], alpha)
        for entry, p, sig in zip(entries, adjusted, significant):
            entry["holm_adjusted_p"], entry["holm_significant"] = float(p), bool(sig)
    return out


def compare_markdown(results: dict) -> str:
    """The table of :func:`compare_table`: one row per comparison, estimator and difference."""
    lines = ["| comparison (A - B) | estimator | difference | A - B [95 %] | Holm p |", "|---|---|---|---|---|"]
    for label, by_estimator in results.items():
        for name, diffs in by_estimator.items():
            for key, e in diffs.items():
                mark = " (significant)" if e["holm_significant"] else ""
                lines.append(f"| {label} | {name} | {key} | {e['difference']:+.3f} [{e['ci95'][0]:+.3f}, "
                             f"{e['ci95'][1]:+.3f}] | {e['holm_adjusted_p']:.3f}{mark} |")
    return "\n".join(lines)


def table(evaluations, samples: int = 2000) -> dict:
    """``{label: {estimator: estimator_rows}}`` for ``evaluations``, a sequence of ``(label, eval dir, block
    length of its scene)``; several evaluations may share a label (the estimators of each are merged)."""
    out: dict[str, dict] = {}
    for label, eval_dir, block in evaluations:
        columns = read_columns(eval_dir)
        found = {name: estimator_rows(columns, name, block, samples) for name in estimators(columns)}
        clash = set(found) & set(out.get(label, {}))
        if clash:
            raise ValueError(f"{label}: estimator {sorted(clash)[0]} given twice ({eval_dir})")
        out.setdefault(label, {}).update(found)
    return out


def markdown(results: dict) -> str:
    """The coverage table of :func:`table` (one row per evaluation, estimator and metric)."""
    def ci(row, key):
        lo, hi = row[f"{key}_ci"]
        return f"{row[key]:.2f} [{lo:.2f}, {hi:.2f}]"

    def walks(row, key):
        shares = row[f"{key}_per_walk"].values()
        return f"{min(shares):.2f}-{max(shares):.2f}"

    lines = ["| test walks | estimator | metric | frames | Spearman | within 1 / 2 sigma (raw) | within 68 % / 95 % "
             "bound (calibrated) | range of walks, 68 % / 95 % |", "|---|---|---|---|---|---|---|---|"]
    for label, by_estimator in results.items():
        for name, metrics in by_estimator.items():
            for metric, row in metrics.items():
                lines.append(f"| {label} | {name} | {metric} | {row['frames']} | {ci(row, 'spearman')} | "
                             f"{ci(row, 'naive_68')} / {ci(row, 'naive_95')} | "
                             f"{ci(row, 'calibrated_68')} / {ci(row, 'calibrated_95')} | "
                             f"{walks(row, 'calibrated_68')} / {walks(row, 'calibrated_95')} |")
    return "\n".join(lines)


def leave_one_walk_out_table(validations) -> dict:
    """``{label: {estimator: leave_one_walk_out}}`` for ``validations``, a sequence of ``(label, eval dir)``
    (evaluations of the validation split; several may share a label)."""
    out: dict[str, dict] = {}
    for label, eval_dir in validations:
        columns = read_columns(eval_dir)
        out.setdefault(label, {}).update({name: leave_one_walk_out(columns, name) for name in estimators(columns)})
    return out


def leave_one_walk_out_markdown(results: dict) -> str:
    """The table of :func:`leave_one_walk_out_table`: per estimator and coverage, the frame-weighted mean
    of the walks' held-out coverages, their range and the spread expected of three walks."""
    lines = ["| validation walks | estimator | coverage | mean over walks | range of walks | sd of 3 walks |",
             "|---|---|---|---|---|---|"]
    for label, by_estimator in results.items():
        for name, entries in by_estimator.items():
            for key, entry in entries.items():
                shares = list(entry["per_walk"].values())
                lines.append(f"| {label} | {name} | {key[len('coverage_'):]} | {entry['mean']:.2f} | "
                             f"{min(shares):.2f}-{max(shares):.2f} | {entry['expected_sd_of_3_walks']:.3f} |")
    return "\n".join(lines)
