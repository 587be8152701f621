"""The loss study's runner: tuning trials on validation, the selected settings on fresh seeds.

For each scene of ``study.scenes`` and each method in ``study.order`` (``configs/studies/losses.py`` says
what they hold): every trial of the method's grid (learning rates x its own hyperparameter) trains with
``study.tuning_seed`` and is evaluated on the validation split only; the trial with the lowest
:func:`validation_score` is selected (:func:`select`, which reads nothing but validation results); then
the selected settings train once per seed of ``study.seeds`` and are evaluated on the test split (with
retrieval in the run's features and the nearest-training-pose oracle) and on validation. A method with
``init_from`` fine-tunes: its trials start from the selected trial of that method, its final runs from
that method's final run of the same seed.

Runs are keyed by their settings, not by their place in a grid (:func:`settings_key`): a trial is
``<scene>/<method>/trial_<key>``, the final runs of a setting ``<scene>/<method>/final_<key>/seed_<k>``; a
fine-tune's key ends with ``_from_<its start's key>``. A grid that gains a value reuses the runs it already
has; a run whose record holds other settings than its key says is refused; finals of a setting that is no
longer selected stay where they are and are not read.

Directories: ``workdir/<scene>/<method>/<run>`` hold the runs (checkpoints, reports);
``results_dir/<scene>/<method>/<run>`` their small outputs, written when a run finishes and meant to be
committed: ``study_run.json`` (settings, times, validation and test medians), ``validation_curve.jsonl``,
``validation_errors.csv`` (per-frame validation errors) and, for final runs, ``test_errors.csv`` (per-frame
errors of the regression, retrieval and the oracle). A run whose ``study_run.json`` is in ``results_dir``
is finished and skipped, so a study resumes from committed results on a fresh machine; a fine-tune whose
start has no checkpoint in ``workdir`` retrains that start first (same config and seed: the same
weights). ``--scenes`` runs one scene at a time. :mod:`experiments.studies.losses.report` turns ``results_dir``
into the summary and the plots.
"""

from __future__ import annotations

import csv
import itertools
import json
import os
import shutil
import time

import ml_collections
import numpy as np
from absl import logging

from experiments.evaluation import reporting
from experiments.core import rundir
from experiments.studies import statistics

RUN_FILE = "study_run.json"
ERRORS_FILE = "test_errors.csv"
VALIDATION_ERRORS_FILE = "validation_errors.csv"
LAMBDA_FILE = "lambda.json"
BETA_FILE = "beta.json"
BLOCK_LENGTH_FILE = "block_length.json"
FACTORS = {"lam_factor": "lam", "beta_factor": "beta"}  # grid fields that multiply a scene's own value
SHORT_NAMES = {"optimizer.learning_rate": "lr", "lam_factor": "lam_x", "beta_factor": "beta_x",
               "homoscedastic_init_s_q": "s_q"}  # in run keys; other fields by their last part


def balanced_beta(position: np.ndarray, orientation: np.ndarray) -> dict:
    """The ``beta`` at which PoseNet's two terms are equal for the mean pose of training baselines.

    ``beta = median_i ||t_i - t_mean|| / median_i d(q_i, q_mean)``, ``d`` the sign-invariant quaternion
    distance ``min(||q - q_mean||, ||q + q_mean||)``, the mean pose that of ``experiments.evaluation.baselines.mean_pose``.
    PoseNet asks that beta keep the expected position and orientation errors about equal; this is that
    balance before training (at the end, rotations fall further, so a larger beta balances them).

    Args:
      position: ``(N, 3)`` camera centres in the regressed space (metres for ``"center"``).
      orientation: ``(N, 4)`` unit quaternions ``(w, x, y, z)``.

    Returns:
      ``{"beta", "median_position", "median_quaternion_distance"}``.
    """
    from experiments.evaluation import baselines

    t_mean, q_mean = baselines.mean_pose(position, orientation)
    q = np.asarray(orientation, np.float64)
    spread = float(np.median(np.linalg.norm(np.asarray(position, np.float64) - t_mean, axis=-1)))
    turn = float(np.median(np.minimum(np.linalg.norm(q - q_mean, axis=-1), np.linalg.norm(q + q_mean, axis=-1))))
    if not (spread > 0 and turn > 0):
        raise ValueError(f"balanced_beta: the training poses do not vary (median distances {spread}, {turn})")
    return {"beta": spread / turn, "median_position": spread, "median_quaternion_distance": turn}


def trials(study, method: str) -> list[dict]:
    """The method's tuning grid, one ``{field: value}`` per trial (``optimizer.learning_rate`` crossed
    with its own field; a method without ``learning_rates`` tunes its own field alone)."""
    entry = study.methods[method]
    own = [(entry.grid.field, v) for v in entry.grid.choices]
    if not entry.learning_rates:
        return [dict([pair]) for pair in own]
    return [{"optimizer.learning_rate": float(lr), field: value}
            for lr, (field, value) in itertools.product(entry.learning_rates, own)]


def check_order(study) -> list[str]:
    """``study.order``: every method once, each fine-tune after the method it starts from."""
    names = list(study.order)
    if sorted(names) != sorted(study.methods):
        raise ValueError(f"study.order {names} must list every method of study.methods {sorted(study.methods)} once")
    for i, name in enumerate(names):
        start = study.methods[name].init_from
        if start and start not in names[:i]:
            raise ValueError(f"study method {name!r} fine-tunes {start!r}, which must come before it in study.order")
    return names


def _ordered(settings: dict) -> list[tuple[str, object]]:
    """The learning rate first, then the other fields by name."""
    rate = [(k, v) for k, v in settings.items() if k == "optimizer.learning_rate"]
    return rate + sorted((k, v) for k, v in settings.items() if k != "optimizer.learning_rate")


def settings_key(settings: dict) -> str:
    """A run's settings as a directory name: ``{"optimizer.learning_rate": 0.003, "lam_factor": 0.1}`` ->
    ``"lr0.003_lam_x0.1"`` (:data:`SHORT_NAMES`, values in ``%g``; the learning rate first)."""
    if not settings:
        raise ValueError("settings_key: no settings")
    parts = []
    for field, value in _ordered(settings):
        name = SHORT_NAMES.get(field, field.split(".")[-1])
        parts.append(f"{name}{float(value):g}" if isinstance(value, (int, float)) else f"{name}{value}")
    return "_".join(parts)


def run_key(settings: dict, start_key: str = "") -> str:
    """The key of a run: its :func:`settings_key`, and for a fine-tune ``_from_<start_key>`` (the key of the
    setting it starts from), so that a fine-tune of another start is another run."""
    return settings_key(settings) + (f"_from_{start_key}" if start_key else "")


def trial_name(key: str) -> str:
    """A tuning trial's directory under ``<scene>/<method>``."""
    return f"trial_{key}"


def final_name(key: str, seed: int) -> str:
    """A final run's directory under ``<scene>/<method>``: ``final_<key>/seed_<k>``."""
    return os.path.join(f"final_{key}", f"seed_{int(seed)}")


def selected_interior(study, method: str, settings: dict) -> bool:
    """True when the selected ``settings`` lie inside the method's grid on every axis (neither its smallest
    nor its largest value; an axis of fewer than three values has no inside)."""
    entry = study.methods[method]
    axes = {entry.grid.field: [float(v) for v in entry.grid.choices]}
    if entry.learning_rates:
        axes["optimizer.learning_rate"] = [float(v) for v in entry.learning_rates]
    for field, values in axes.items():
        value = float(settings[field])
        if len(values) < 3 or value in (min(values), max(values)):
            return False
    return True


def steps_of(study, scene: str, method: str, final: bool) -> int:
    """Training steps of one run of ``method`` on ``scene``: the method's ``steps``, or, for a final run
    (``final``) of a method trained from scratch, the scene's ``final_steps`` where it sets one (trials
    are then tuned at the shorter budget, the same for every method)."""
    entry = study.methods[method]
    final_steps = int(study.scenes[scene].get("final_steps", 0) or 0)
    if final and final_steps and not entry.init_from:
        return final_steps
    return int(entry.steps)


def total_steps(study, scene: str, method: str, final: bool) -> int:
    """Steps behind a run's model: its own (:func:`steps_of`) plus those of the run it fine-tunes."""
    entry = study.methods[method]
    start = total_steps(study, scene, entry.init_from, final) if entry.init_from else 0
    return steps_of(study, scene, method, final) + start


def legacy_start_steps(study, method: str) -> int | None:
    """The start's steps of a fine-tune record written before ``start_steps`` was recorded (2026-12-22):
    then every start had its own method's ``steps``. None for a method trained from scratch."""
    entry = study.methods[method]
    if not entry.init_from:
        return None
    return int(study.methods[entry.init_from].steps) + (legacy_start_steps(study, entry.init_from) or 0)


def run_config(study, scene: str, method: str, settings: dict, seed: int, scene_lam: float,
               init_from: str = "", scene_beta: float | None = None, final: bool = False) -> ml_collections.ConfigDict:
    """The run config of one trial or final run (``final``): ``study.base`` with the scene, the method's
    loss, last layer and steps (:func:`steps_of`), ``settings`` (``lam_factor`` multiplies ``scene_lam``,
    ``beta_factor`` ``scene_beta``), the seed and the start."""
    entry, where = study.methods[method], study.scenes[scene]
    config = ml_collections.ConfigDict(study.base.to_dict())
    config.dataset = where.dataset
    config.lambda_analysis.depths = tuple(where.depths)
    if where.validation_sequences:
        config.validation_mode = "sequences"
        config.validation_sequences = tuple(where.validation_sequences)
    config.loss = entry.loss
    config.model.outputs = entry.outputs
    steps = steps_of(study, scene, method, final)
    config.num_train_steps = steps
    config.optimizer.decay_steps = max(1, round(float(study.get("decay_fraction", 1.0)) * steps))
    config.monitor_train_frames = int(entry.get("monitor_train_frames", 0))
    config.eval_every_epochs = int(entry.get("eval_every_epochs", config.eval_every_epochs))
    config.lam = float(scene_lam)
    for field, value in settings.items():
        if field == "lam_factor":
            config.lam = float(scene_lam) * float(value)
            continue
        if field == "beta_factor":
            if scene_beta is None:
                raise ValueError(f"study method {method!r}: beta_factor needs the scene's balanced beta")
            config.beta = float(scene_beta) * float(value)
            continue
        *parents, leaf = field.split(".")
        target = config
        for part in parents:
            target = target[part]
        target[leaf] = value
    config.seed = int(seed)
    config.init_from_workdir = init_from
    return config


def validation_score(results: dict) -> float:
    """``median_pos / mean_pose_pos + median_rot / mean_pose_rot`` of a validation ``results.json``
    (standard medians, each divided by the mean-pose baseline's on the same frames; lower is better)."""
    if results.get("split") != "validation":
        raise ValueError(f"validation_score: expected validation results, got split {results.get('split')!r}")
    s, b = results["standard"], results["mean_pose_baseline"]
    return s["median_position_m"] / b["median_position_m"] + s["median_rotation_deg"] / b["median_rotation_deg"]


def select(records: list[dict]) -> int:
    """Index of the selected trial: the lowest ``validation.score`` of the trial records (their
    ``study_run.json``); only the ``validation`` block of each is read. A non-finite score (a diverged
    trial) is never selected; the first of equal scores is."""
    scores = np.array([r["validation"]["score"] for r in records], np.float64)
    if not len(scores) or not np.any(np.isfinite(scores)):
        raise ValueError(f"study selection: no finite validation scores among {len(scores)} trials")
    return int(np.argmin(np.where(np.isfinite(scores), scores, np.inf)))


def _read(path: str) -> dict:
    with open(path) as f:
        return json.load(f)


def _write(path: str, value: dict) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path + ".tmp", "w") as f:
        json.dump(value, f, indent=2)
    os.replace(path + ".tmp", path)


def _medians(results: dict) -> dict:
    s, b = results["standard"], results["mean_pose_baseline"]
    return {"median_position_m": s["median_position_m"], "median_rotation_deg": s["median_rotation_deg"],
            "mean_pose": {"median_position_m": b["median_position_m"], "median_rotation_deg": b["median_rotation_deg"]},
            "num_frames": results["num_test_frames"]}


class Study:
    """One study's runs: ``study`` (the config), ``workdir`` (runs) and ``results_dir`` (small outputs)."""

    def __init__(self, study, workdir: str, results_dir: str):
        self.study, self.workdir, self.results_dir = study, os.path.abspath(workdir), os.path.abspath(results_dir)
        self._lams: dict[str, float] = {}

    def run_dir(self, scene: str, method: str, name: str) -> str:
        return os.path.join(self.workdir, scene, method, name)

    def result_dir(self, scene: str, method: str, name: str) -> str:
        return os.path.join(self.results_dir, scene, method, name)

    def scene_lam(self, scene: str) -> float:
        """The lam ``experiments.lambda_analysis`` recommends for the scene's training poses (kept in
        ``results_dir/<scene>/lambda.json``)."""
        if scene in self._lams:
            return self._lams[scene]
        path = os.path.join(self.results_dir, scene, LAMBDA_FILE)
        if not os.path.exists(path):
            from experiments import lambda_analysis

            config = run_config(self.study, scene, self.study.order[0], {}, 0, float(self.study.base.lam))
            result = lambda_analysis.run(config, os.path.join(self.workdir, scene, "lambda"))
            lam = result["recommendation"]["lam"]
            if lam is None:
                raise ValueError(f"lambda_analysis recommends no lam for {scene} within its grid: widen "
                                 "study.base.lambda_analysis.lams")
            _write(path, {"lam": float(lam), "recommendation": result["recommendation"]})
        self._lams[scene] = float(_read(path)["lam"])
        logging.info("study: %s lam %g (%s)", scene, self._lams[scene], path)
        return self._lams[scene]

    def scene_beta(self, scene: str, method: str) -> float | None:
        """The balanced beta of the scene's training poses (:func:`balanced_beta`, kept in
        ``results_dir/<scene>/beta.json``), or None when ``method`` does not tune ``beta_factor``."""
        if self.study.methods[method].grid.field != "beta_factor":
            return None
        path = os.path.join(self.results_dir, scene, BETA_FILE)
        if not os.path.exists(path):
            from datasets import frames, targets

            config = run_config(self.study, scene, method, {}, 0, float(self.study.base.lam))
            train = frames.select_frames(config, "train")
            normalization = targets.PositionNormalization.from_positions(train.position, config.position_normalization)
            _write(path, dict(balanced_beta(normalization.encode(train.position), train.orientation),
                              frames=len(train.position), position_normalization=config.position_normalization))
        beta = float(_read(path)["beta"])
        logging.info("study: %s balanced beta %g (%s)", scene, beta, path)
        return beta

    def record(self, scene: str, method: str, name: str) -> dict | None:
        return read_record(self.results_dir, scene, method, name)

    def start_key(self, scene: str, method: str) -> str:
        """The key of the setting a fine-tune starts from (the selected one of its ``init_from``), or ""."""
        entry = self.study.methods[method]
        return self.selected_key(scene, entry.init_from) if entry.init_from else ""

    def selected_key(self, scene: str, method: str) -> str:
        """The :func:`run_key` of the method's selected setting (its start's included)."""
        return run_key(self.selected(scene, method)[1], self.start_key(scene, method))

    def trial_names(self, scene: str, method: str) -> list[str]:
        """The directory names of the method's trials, in grid order."""
        start = self.start_key(scene, method)
        return [trial_name(run_key(settings, start)) for settings in trials(self.study, method)]

    def trial_records(self, scene: str, method: str) -> list[dict]:
        """The method's finished trial records, in grid order (raises if one is missing)."""
        names = self.trial_names(scene, method)
        records = [self.record(scene, method, name) for name in names]
        missing = [name for name, r in zip(names, records) if r is None]
        if missing:
            raise ValueError(f"study: {scene}/{method} trials {missing} have not run: no selection yet")
        return records

    def selected(self, scene: str, method: str) -> tuple[int, dict]:
        """``(index in the grid, settings)`` of the method's selected trial (:func:`select`)."""
        records = self.trial_records(scene, method)
        i = select(records)
        return i, trials(self.study, method)[i]

    def final_names(self, scene: str, method: str) -> list[str]:
        """The directory names of the method's final runs (its selected setting), one per seed."""
        key = self.selected_key(scene, method)
        return [final_name(key, seed) for seed in self.study.seeds]

    def start_name(self, scene: str, method: str, final: bool, seed: int) -> str:
        """The run a fine-tune starts from: its start method's selected trial, or (``final``) that method's
        final run of the same seed; "" for a method trained from scratch."""
        entry = self.study.methods[method]
        if not entry.init_from:
            return ""
        key = self.selected_key(scene, entry.init_from)
        return os.path.join(scene, entry.init_from, final_name(key, seed) if final else trial_name(key))

    def ensure_start(self, scene: str, method: str, final: bool, seed: int) -> str:
        """The run directory a fine-tune starts from, retrained first when it has no checkpoint here."""
        name = self.start_name(scene, method, final, seed)
        if not name:
            return ""
        directory = os.path.join(self.workdir, name)
        if not os.path.isdir(os.path.join(directory, "checkpoints")):
            start_scene, start_method, start_run = name.split(os.sep, 2)
            record = self.record(start_scene, start_method, start_run)
            if record is None:
                raise ValueError(f"study: {scene}/{method} starts from {name}, which has not run")
            logging.warning("study: %s has no checkpoint here (a fresh machine?): retraining it, same config and "
                            "seed, for the fine-tune of %s/%s", directory, scene, method)
            self._train(self._config(start_scene, start_method, record["settings"], record["seed"], final), directory)
        return directory

    def _config(self, scene, method, settings, seed, final):
        config = run_config(self.study, scene, method, settings, seed, self.scene_lam(scene),
                            self.ensure_start(scene, method, final, seed), self.scene_beta(scene, method),
                            final=final)
        if not config.compilation_cache_dir:  # runs of one shape compile once for the whole study
            config.compilation_cache_dir = os.path.join(self.workdir, "xla_cache")
        return config

    def _train(self, config, directory: str) -> float:
        from experiments.training import loop

        t0 = time.perf_counter()
        loop.train_and_evaluate(config, directory)
        release_memory()
        return time.perf_counter() - t0

    def _start_steps(self, scene: str, method: str, final: bool) -> int | None:
        entry = self.study.methods[method]
        return total_steps(self.study, scene, entry.init_from, final) if entry.init_from else None

    def _check_done(self, done: dict, scene: str, method: str, name: str, settings: dict, seed: int,
                    final: bool) -> dict:
        start_steps = self._start_steps(scene, method, final)
        if start_steps is not None:
            done = {"start_steps": legacy_start_steps(self.study, method), **done}
        check_record(done, run_config(self.study, scene, method, settings, seed, self.scene_lam(scene),
                                      scene_beta=self.scene_beta(scene, method), final=final),
                     os.path.join(scene, method, name), settings, start_steps,
                     self.start_name(scene, method, final, seed) or None)
        return done

    def run(self, scene: str, method: str, name: str, settings: dict, seed: int, final: bool) -> dict:
        """Trains and evaluates one run (``name``: :func:`trial_name` or :func:`final_name`) unless its record
        exists (then checks that it was made with these settings); returns the record."""
        from experiments.evaluation import pipeline

        done = self.record(scene, method, name)
        if done is not None:
            done = self._check_done(done, scene, method, name, settings, seed, final)
            logging.info("study: %s/%s/%s finished earlier: skipped", scene, method, name)
            return done
        from experiments.training import loop

        directory = self.run_dir(scene, method, name)
        config = self._config(scene, method, settings, seed, final)
        logging.info("study: training %s/%s/%s (%s, seed %d) in %s", scene, method, name, settings, seed, directory)
        record = {"scene": scene, "method": method, "name": name, "kind": "final" if final else "trial",
                  "settings": settings, "seed": int(seed), "lam": float(config.lam), "beta": float(config.beta),
                  "steps": int(config.num_train_steps),
                  "decay_steps": int(config.optimizer.decay_steps),
                  "floor_rate": float(config.optimizer.floor_rate),
                  "start_steps": self._start_steps(scene, method, final),
                  "init_from": config.init_from_workdir and os.path.relpath(config.init_from_workdir, self.workdir)}
        out = self.result_dir(scene, method, name)
        t0 = time.perf_counter()
        try:
            record["train_seconds"] = self._train(config, directory)
        except loop.NonFiniteLossError as error:
            if final:
                raise
            return self._diverged(record, out, str(error), time.perf_counter() - t0)
        t0 = time.perf_counter()
        validation = pipeline.evaluate(directory, split="validation")
        record["validation"] = dict(_medians(validation), score=validation_score(validation))
        os.makedirs(out, exist_ok=True)
        write_errors(os.path.join(pipeline.default_output_dir(directory, "validation"), reporting.PREDICTIONS_FILE),
                     os.path.join(out, VALIDATION_ERRORS_FILE))
        if final:
            test = pipeline.evaluate(directory, split="test", retrieval=tuple(self.study.retrieval_k))
            record["test"] = _medians(test)
            record["test"]["retrieval"] = {k: {"median_position_m": v["standard"]["median_position_m"],
                                               "median_rotation_deg": v["standard"]["median_rotation_deg"]}
                                           for k, v in test["retrieval"].items()}
            oracle = test["nearest_training_pose_oracle"]["standard"]
            record["test"]["oracle"] = {"median_position_m": oracle["median_position_m"],
                                        "median_rotation_deg": oracle["median_rotation_deg"]}
            write_errors(os.path.join(directory, reporting.PREDICTIONS_FILE), os.path.join(out, ERRORS_FILE))
        record["eval_seconds"] = time.perf_counter() - t0
        curve = os.path.join(directory, rundir.VALIDATION_CURVE_FILE)
        if os.path.exists(curve):
            shutil.copyfile(curve, os.path.join(out, rundir.VALIDATION_CURVE_FILE))
        _write(os.path.join(out, RUN_FILE), record)
        release_memory()
        return record

    @staticmethod
    def _diverged(record: dict, out: str, error: str, seconds: float) -> dict:
        """The record of a trial whose training loss became non-finite: validation score +inf (never
        selected), medians +inf, the error kept; written like a finished run's."""
        logging.warning("study: %s/%s/%s diverged (%s): recorded with validation score inf", record["scene"],
                        record["method"], record["name"], error)
        record.update(train_seconds=seconds, eval_seconds=0.0, diverged=error,
                      validation={"median_position_m": float("inf"), "median_rotation_deg": float("inf"),
                                  "mean_pose": None, "num_frames": None, "score": float("inf")})
        _write(os.path.join(out, RUN_FILE), record)
        release_memory()
        return record

    def run_scene(self, scene: str) -> None:
        """Every method of ``scene`` in order: its trials, the selection, its final seeds."""
        if scene not in self.study.scenes:
            raise ValueError(f"--scenes: {scene!r} is not a scene of the study (its scenes: {sorted(self.study.scenes)})")
        t0 = time.perf_counter()
        for method in check_order(self.study):
            for name, settings in zip(self.trial_names(scene, method), trials(self.study, method)):
                self.run(scene, method, name, settings, int(self.study.tuning_seed), final=False)
            chosen, settings = self.selected(scene, method)
            logging.info("study: %s/%s selected trial %d %s on validation", scene, method, chosen, settings)
            for name, seed in zip(self.final_names(scene, method), self.study.seeds):
                self.run(scene, method, name, settings, int(seed), final=True)
        logging.info("study: %s finished in %.0f s (this invocation)", scene, time.perf_counter() - t0)

    def block_length(self, scene: str) -> dict:
        """The scene's bootstrap block length (:func:`experiments.studies.statistics.block_length`) from the
        validation errors of the trials ``study.block_length_from`` names (``(method, settings items)``
        pairs; :meth:`validation_errors`),
        written to ``results_dir/<scene>/block_length.json``: ``{"block", "estimates", "series", "from"}``
        (``series``: walk x metric per model, in ``from``'s order)."""
        series, sources = [], {}
        for method, settings in self.study.block_length_from:
            path = self.validation_errors(scene, method, dict(settings))
            found = walk_series(path)
            series += found
            sources[method] = {"errors": os.path.relpath(path, self.results_dir), "series": len(found)}
        out = dict(statistics.block_length(series), **{"from": sources, "series": len(series)})
        _write(os.path.join(self.results_dir, scene, BLOCK_LENGTH_FILE), out)
        logging.info("study: %s block length %d frames (estimates %s)", scene, out["block"],
                     ", ".join(f"{e:.1f}" for e in out["estimates"]))
        return out

    def validation_errors(self, scene: str, method: str, settings: dict) -> str:
        """The ``validation_errors.csv`` of the method's finished trial of ``settings`` (a trial trained from
        scratch): written when missing by retraining the trial here (same config and seed) and evaluating
        it on validation (a retrained score other than the recorded one, to 1e-4 relative, is logged)."""
        from experiments.evaluation import pipeline

        name = trial_name(run_key(settings))
        record = self.record(scene, method, name)
        if record is None:
            raise ValueError(f"study: {scene}/{method}/{name} has not run: no validation errors to read")
        path = os.path.join(self.result_dir(scene, method, name), VALIDATION_ERRORS_FILE)
        if os.path.exists(path):
            return path
        directory = self.run_dir(scene, method, name)
        if not os.path.isdir(os.path.join(directory, "checkpoints")):
            self._train(self._config(scene, method, record["settings"], record["seed"], False), directory)
        score = validation_score(pipeline.evaluate(directory, split="validation"))
        if not np.isclose(score, record["validation"]["score"], rtol=1e-4):
            logging.warning("study: %s/%s/%s retrained here scores %.6f on validation, its record %.6f (another "
                            "jax or machine): its validation errors are this run's", scene, method, name, score,
                            record["validation"]["score"])
        write_errors(os.path.join(pipeline.default_output_dir(directory, "validation"), reporting.PREDICTIONS_FILE),
                     path)
        return path


def _budget(config) -> dict:
    return {"steps": int(config.num_train_steps), "decay_steps": int(config.optimizer.decay_steps),
            "floor_rate": float(config.optimizer.get("floor_rate", 0.0)), "lam": float(config.lam)}


def _plain(settings: dict) -> dict:
    """Settings with numbers as floats (a record's JSON may hold 1 where the grid says 1.0)."""
    return {k: float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v for k, v in settings.items()}


def check_record(record: dict, config, where: str, settings: dict | None = None,
                 start_steps: int | None = None, init_from: str | None = None) -> None:
    """Raises when a finished run's record was made with another budget, schedule, lam or trial settings
    than ``config`` and ``settings``, or (a fine-tune) from a start of other than ``start_steps`` steps or
    other than the run ``init_from`` (``<scene>/<method>/<run>``) (a study config changed after the run): its
    results must not be mixed into this study. ``beta`` is compared where the record has it (records
    before 2026-12-22 do not)."""
    expected = _budget(config)
    if "beta" in record:
        expected["beta"] = float(config.beta)
    if settings is not None:
        expected["settings"] = _plain(settings)
    if start_steps is not None:
        expected["start_steps"] = int(start_steps)
    if init_from is not None:
        expected["init_from"] = init_from
    found = {key: record.get(key) for key in expected}
    if isinstance(found.get("settings"), dict):
        found["settings"] = _plain(found["settings"])
    if found != expected:
        raise ValueError(f"study: {where}/{RUN_FILE} was made with {found}, but the study now asks for {expected}: "
                         "delete that directory (and the run's workdir) to rerun it, or restore the old config")


def read_record(results_dir: str, scene: str, method: str, name: str) -> dict | None:
    """The ``study_run.json`` of ``results_dir/<scene>/<method>/<name>``, or None when it has not finished."""
    path = os.path.join(results_dir, scene, method, name, RUN_FILE)
    return _read(path) if os.path.exists(path) else None


def read_errors(path: str) -> dict[str, np.ndarray]:
    """An errors file (:data:`ERRORS_FILE`, :data:`VALIDATION_ERRORS_FILE`) as ``{"image_path": (N,) str,
    column: (N,) float}``, in the file's frame order."""
    with open(path) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path}: no frames")
    return {"image_path": np.array([r["image_path"] for r in rows], object),
            **{c: np.array([float(r[c]) for r in rows]) for c in rows[0] if c != "image_path"}}


def walk_of(image_path: str) -> str:
    """The walk (sequence) of a frame: its image path's folder (``test_01/frame00012.jpg`` -> ``test_01``;
    ``seq2/frame00001.png`` -> ``seq2``); frames without a folder form one walk, ``""``."""
    return os.path.dirname(str(image_path))


def walk_series(path: str, columns=("position_error_m", "rotation_error_deg")) -> list[np.ndarray]:
    """Each walk's per-frame errors of an errors file, frames in name order within the walk: one ``(n,)``
    series per walk and column (walks in order of first appearance, then the columns)."""
    errors = read_errors(path)
    walks = np.array([walk_of(p) for p in errors["image_path"]], object)
    out = []
    for walk in dict.fromkeys(walks.tolist()):
        index = np.flatnonzero(walks == walk)
        index = index[np.argsort(errors["image_path"][index].astype(str), kind="stable")]
        out += [errors[c][index] for c in columns]
    return out


def write_errors(predictions_csv: str, out_csv: str) -> None:
    """The per-frame error columns of an evaluation's ``predictions.csv`` (regression, retrieval, the
    oracle), with ``image_path``, as ``out_csv``."""
    with open(predictions_csv) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{predictions_csv}: no frames")
    columns = ["image_path"] + [c for c in rows[0] if c.endswith("_error_m") or c.endswith("_error_deg")]
    columns = [c for c in columns if not c.startswith("paper_")]
    with open(out_csv, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)


def release_memory() -> None:
    """Drops the finished run's compiled programs and buffers: one process makes every run, and without
    this XLA's caches grow until the OS refuses memory (after about 20 runs)."""
    import gc

    import jax

    jax.clear_caches()
    gc.collect()
