"""The runs of ``experiments.uncertainty_measure`` (its docstring says what and why): their configs and
the measurement. :func:`run_config` is the loss study's selected courtyard motor recipe with ``steps``
steps and, for one run, the learned variance; :func:`measure` trains what is missing and evaluates the
ensemble, the test-time views and the learned variance on the test split.
"""

from __future__ import annotations

import csv
import json
import os
import time

import numpy as np

from configs.studies import losses as study_config
from experiments.evaluation import pipeline
from experiments.studies.losses import runner
from experiments.studies.losses import grid
from experiments.studies import statistics
from experiments.training import loop
from posenet import uncertainty

_LEARNING_RATE = 3e-3  # the study's selected motor trial on the courtyard (docs/study/runs)
_LAM_FACTOR = 0.1  # ditto: lam = a tenth of the lambda_analysis rule's


def run_config(scene: str, seed: int, steps: int, learned: bool, workdir: str, validation_split: bool = False):
    """The config of one run (``experiments.uncertainty_measure``'s docstring). ``validation_split``: validate
    (and calibrate) on the dataset's own validation split, walks made like the test walks
    (``config.validation_mode = "split"``; the courtyard, 1.5.0), training on every training walk, instead of
    the study's held-out reverse walks."""
    study = study_config.get_config()
    study.base = study_config.base(steps)
    study.methods.motor_mse.steps = steps
    runs = runner.Study(study, os.path.join(workdir, "study"), os.path.join(workdir, "lams"))
    config = grid.run_config(study, scene, "motor_mse", {"optimizer.learning_rate": _LEARNING_RATE,
                                                               "lam_factor": _LAM_FACTOR}, seed,
                                  runs.scene_lam(scene))
    config.model.uncertainty = "motor_variance" if learned else "none"
    config.eval_every_epochs = 0  # no validation curve: these runs measure the uncertainty, not the loss
    if validation_split:
        config.validation_mode, config.validation_sequences = "split", ()
    return config


TRAINED_FILE = "uncertainty_trained.json"  # written after a run finishes: its training seconds


def _train(config, workdir: str, seconds: dict, name: str) -> str:
    """Trains ``config`` in ``workdir`` unless :data:`TRAINED_FILE` says it finished; records its seconds."""
    marker = os.path.join(workdir, TRAINED_FILE)
    if not os.path.exists(marker):
        t0 = time.perf_counter()
        loop.train_and_evaluate(config, workdir)
        with open(marker, "w") as f:
            json.dump({"seconds": time.perf_counter() - t0}, f)
    with open(marker) as f:
        seconds[name] = json.load(f)["seconds"]
    return workdir


def _summary(results: dict, estimator: str) -> dict:
    return {"median_position_m": results["standard"]["median_position_m"],
            "median_rotation_deg": results["standard"]["median_rotation_deg"],
            "mean_pose_median_position_m": results["mean_pose_baseline"]["median_position_m"],
            "uncertainty": results["uncertainty"][estimator]}


BOOTSTRAP_SAMPLES = 2000  # frame resamples of the Spearman intervals
BOOTSTRAP_SEED = 0


def read_columns(eval_dir: str, estimator: str) -> dict[str, np.ndarray]:
    """An evaluation's ``predictions.csv``: ``image_path`` and, for ``estimator``, the sigmas and errors (N,)."""
    with open(os.path.join(eval_dir, "predictions.csv")) as f:
        rows = list(csv.DictReader(f))
    out = {"image_path": np.array([r["image_path"] for r in rows])}
    for part, unit in (("position", "m"), ("rotation", "deg")):
        out[f"{part}_sigma"] = np.array([float(r[f"{estimator}_{part}_sigma_{unit}"]) for r in rows])
        out[f"{part}_error"] = np.array([float(r[f"{part}_error_{unit}"]) for r in rows])
    return out


def spearman_intervals(columns: dict[str, dict], samples: int = BOOTSTRAP_SAMPLES, seed: int = BOOTSTRAP_SEED,
                       alpha: float = 0.05) -> dict:
    """Frame-bootstrap 95 % intervals of each estimator's Spearman correlation with its own errors, and of
    the paired differences between estimators (the same resampled frames for all), with bootstrap p-values
    and Holm's correction over the pairs of each metric.

    ``columns``: estimator -> :func:`read_columns` of its evaluation, all over the same frames in the same
    order. Returns ``{"position"|"rotation": {"estimators": {name: {"spearman", "ci95"}}, "pairs": [{"a", "b",
    "difference", "ci95", "p", "holm_significant"}]}}``.
    """
    names = list(columns)
    paths = [columns[n]["image_path"] for n in names]
    if any(not np.array_equal(paths[0], p) for p in paths[1:]):
        raise ValueError(f"spearman_intervals: the evaluations of {names} are not over the same frames in order")
    index = np.random.default_rng(seed).integers(0, paths[0].size, size=(samples, paths[0].size))
    out = {}
    for part in ("position", "rotation"):
        data = {n: (columns[n][f"{part}_sigma"], columns[n][f"{part}_error"]) for n in names}
        boot = {n: np.array([uncertainty.spearman(s[i], e[i]) for i in index]) for n, (s, e) in data.items()}
        entry = {"estimators": {n: {"spearman": uncertainty.spearman(*data[n]),
                                    "ci95": np.percentile(boot[n], [2.5, 97.5]).tolist()} for n in names}}
        pairs = [(a, b) for k, a in enumerate(names) for b in names[k + 1:]]
        rows = []
        for a, b in pairs:
            diff = boot[a] - boot[b]
            below, above = ((np.sum(diff <= 0) + 1) / (samples + 1), (np.sum(diff >= 0) + 1) / (samples + 1))
            p = float(min(1.0, 2.0 * min(below, above)))  # as experiments.studies.statistics.paired_bootstrap
            rows.append({"a": a, "b": b, "difference": entry["estimators"][a]["spearman"] -
                         entry["estimators"][b]["spearman"], "ci95": np.percentile(diff, [2.5, 97.5]).tolist(), "p": p})
        if rows:
            _, significant = statistics.holm([r["p"] for r in rows], alpha)
            for r, sig in zip(rows, significant):
                r["holm_significant"] = bool(sig)
        entry["pairs"] = rows
        out[part] = entry
    return out


def measure(scene: str, workdir: str, steps: int, seeds: list[int], tta: int) -> dict:
    """Trains what is missing in ``workdir``, evaluates the three estimators; returns the summary that
    ``experiments.uncertainty_measure`` writes."""
    seconds: dict[str, float] = {}
    members = [_train(run_config(scene, s, steps, False, workdir), os.path.join(workdir, f"seed_{s}"), seconds,
                      f"train_seed_{s}") for s in seeds]
    learned = _train(run_config(scene, seeds[0], steps, True, workdir), os.path.join(workdir, "learned"), seconds,
                     "train_learned")
    out = {"scene": scene, "steps": steps, "seeds": seeds, "tta": tta, "estimators": {}}
    for name, target, kwargs in (("ensemble", members, {}), ("tta", members[0], {"tta": tta}),
                                 ("learned", learned, {})):
        t0 = time.perf_counter()
        results = pipeline.evaluate(target, output_dir=os.path.join(workdir, f"eval_{name}"), **kwargs)
        seconds[f"eval_{name}"] = time.perf_counter() - t0
        out["estimators"][name] = _summary(results, name)
    columns = {name: read_columns(os.path.join(workdir, f"eval_{name}"), name) for name in out["estimators"]}
    out["intervals"] = spearman_intervals(columns)
    out["seconds"] = seconds
    return out
