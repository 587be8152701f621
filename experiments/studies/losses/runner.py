"""The loss study's runner: tuning trials on validation, the selected settings on fresh seeds.

For each scene of ``study.scenes`` and each method in ``study.order`` (``configs/studies/losses.py`` says
what they hold): every trial of the method's grid (learning rates x its own hyperparameter) trains with
``study.tuning_seed`` and is evaluated on the validation split only; the trial with the lowest
:func:`grid.validation_score` is selected (:func:`grid.select`, which reads nothing but validation results); then
the selected settings train once per seed of ``study.seeds`` and are evaluated on the test split (with
retrieval in the run's features and the nearest-training-pose oracle) and on validation. A method with
``init_from`` fine-tunes: its trials start from the selected trial of that method, its final runs from
that method's final run of the same seed.

Runs are keyed by their settings, not by their place in a grid (``grid.settings_key``): a trial is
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

import gc
import os
import shutil
import time

import jax
import numpy as np
from absl import logging

from datasets import frames, targets
from experiments.core import rundir
from experiments.evaluation import pipeline, reporting
from experiments.own_scene import lam_rule
from experiments.studies import statistics
from experiments.studies.losses import grid, records
from experiments.training import loop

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
        path = os.path.join(self.results_dir, scene, records.LAMBDA_FILE)
        if not os.path.exists(path):
            config = grid.run_config(self.study, scene, self.study.order[0], {}, 0, float(self.study.base.lam))
            result = lam_rule.run(config, os.path.join(self.workdir, scene, "lambda"))
            lam = result["recommendation"]["lam"]
            if lam is None:
                raise ValueError(f"lambda_analysis recommends no lam for {scene} within its grid: widen "
                                 "study.base.lambda_analysis.lams")
            records.write_json(path, {"lam": float(lam), "recommendation": result["recommendation"]})
        self._lams[scene] = float(records.read_json(path)["lam"])
        logging.info("study: %s lam %g (%s)", scene, self._lams[scene], path)
        return self._lams[scene]

    def scene_beta(self, scene: str, method: str) -> float | None:
        """The balanced beta of the scene's training poses (:func:`balanced_beta`, kept in
        ``results_dir/<scene>/beta.json``), or None when ``method`` does not tune ``beta_factor``."""
        if self.study.methods[method].grid.field != "beta_factor":
            return None
        path = os.path.join(self.results_dir, scene, records.BETA_FILE)
        if not os.path.exists(path):
            config = grid.run_config(self.study, scene, method, {}, 0, float(self.study.base.lam))
            train = frames.select_frames(config, "train")
            normalization = targets.PositionNormalization.from_positions(train.position, config.position_normalization)
            records.write_json(path, dict(grid.balanced_beta(normalization.encode(train.position), train.orientation),
                              frames=len(train.position), position_normalization=config.position_normalization))
        beta = float(records.read_json(path)["beta"])
        logging.info("study: %s balanced beta %g (%s)", scene, beta, path)
        return beta

    def record(self, scene: str, method: str, name: str) -> dict | None:
        return records.read_record(self.results_dir, scene, method, name)

    def start_key(self, scene: str, method: str) -> str:
        """The key of the setting a fine-tune starts from (the selected one of its ``init_from``), or ""."""
        entry = self.study.methods[method]
        return self.selected_key(scene, entry.init_from) if entry.init_from else ""

    def selected_key(self, scene: str, method: str) -> str:
        """The :func:`run_key` of the method's selected setting (its start's included)."""
        return grid.run_key(self.selected(scene, method)[1], self.start_key(scene, method))

    def trial_names(self, scene: str, method: str) -> list[str]:
        """The directory names of the method's trials, in grid order."""
        start = self.start_key(scene, method)
        return [grid.trial_name(grid.run_key(settings, start)) for settings in grid.trials(self.study, method)]

    def trial_records(self, scene: str, method: str) -> list[dict]:
        """The method's finished trial records, in grid order (raises if one is missing)."""
        names = self.trial_names(scene, method)
        found = [self.record(scene, method, name) for name in names]
        missing = [name for name, r in zip(names, found) if r is None]
        if missing:
            raise ValueError(f"study: {scene}/{method} trials {missing} have not run: no selection yet")
        return found

    def selected(self, scene: str, method: str) -> tuple[int, dict]:
        """``(index in the grid, settings)`` of the method's selected trial (:func:`select`)."""
        i = grid.select(self.trial_records(scene, method))
        return i, grid.trials(self.study, method)[i]

    def final_names(self, scene: str, method: str) -> list[str]:
        """The directory names of the method's final runs (its selected setting), one per seed."""
        key = self.selected_key(scene, method)
        return [grid.final_name(key, seed) for seed in self.study.seeds]

    def start_name(self, scene: str, method: str, final: bool, seed: int) -> str:
        """The run a fine-tune starts from: its start method's selected trial, or (``final``) that method's
        final run of the same seed; "" for a method trained from scratch."""
        entry = self.study.methods[method]
        if not entry.init_from:
            return ""
        key = self.selected_key(scene, entry.init_from)
        return os.path.join(scene, entry.init_from, grid.final_name(key, seed) if final else grid.trial_name(key))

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
        config = grid.run_config(self.study, scene, method, settings, seed, self.scene_lam(scene),
                            self.ensure_start(scene, method, final, seed), self.scene_beta(scene, method),
                            final=final)
        if not config.compilation_cache_dir:  # runs of one shape compile once for the whole study
            config.compilation_cache_dir = os.path.join(self.workdir, "xla_cache")
        return config

    def _train(self, config, directory: str) -> float:
        t0 = time.perf_counter()
        loop.train_and_evaluate(config, directory)
        release_memory()
        return time.perf_counter() - t0

    def _start_steps(self, scene: str, method: str, final: bool) -> int | None:
        entry = self.study.methods[method]
        return grid.total_steps(self.study, scene, entry.init_from, final) if entry.init_from else None

    def _check_done(self, done: dict, scene: str, method: str, name: str, settings: dict, seed: int,
                    final: bool) -> dict:
        start_steps = self._start_steps(scene, method, final)
        if start_steps is not None:
            done = {"start_steps": grid.legacy_start_steps(self.study, method), **done}
        records.check_record(done, grid.run_config(self.study, scene, method, settings, seed, self.scene_lam(scene),
                                      scene_beta=self.scene_beta(scene, method), final=final),
                     os.path.join(scene, method, name), settings, start_steps,
                     self.start_name(scene, method, final, seed) or None)
        return done

    def run(self, scene: str, method: str, name: str, settings: dict, seed: int, final: bool) -> dict:
        """Trains and evaluates one run (``name``: :func:`trial_name` or :func:`final_name`) unless its record
        exists (then checks that it was made with these settings); returns the record."""
        done = self.record(scene, method, name)
        if done is not None:
            done = self._check_done(done, scene, method, name, settings, seed, final)
            logging.info("study: %s/%s/%s finished earlier: skipped", scene, method, name)
            return done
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
        record["validation"] = dict(records.medians(validation), score=grid.validation_score(validation))
        os.makedirs(out, exist_ok=True)
        records.write_errors(os.path.join(pipeline.default_output_dir(directory, "validation"), reporting.PREDICTIONS_FILE),
                     os.path.join(out, records.VALIDATION_ERRORS_FILE))
        if final:
            test = pipeline.evaluate(directory, split="test", retrieval=tuple(self.study.retrieval_k))
            record["test"] = records.medians(test)
            record["test"]["retrieval"] = {k: {"median_position_m": v["standard"]["median_position_m"],
                                               "median_rotation_deg": v["standard"]["median_rotation_deg"]}
                                           for k, v in test["retrieval"].items()}
            oracle = test["nearest_training_pose_oracle"]["standard"]
            record["test"]["oracle"] = {"median_position_m": oracle["median_position_m"],
                                        "median_rotation_deg": oracle["median_rotation_deg"]}
            records.write_errors(os.path.join(directory, reporting.PREDICTIONS_FILE), os.path.join(out, records.ERRORS_FILE))
        record["eval_seconds"] = time.perf_counter() - t0
        curve = os.path.join(directory, rundir.VALIDATION_CURVE_FILE)
        if os.path.exists(curve):
            shutil.copyfile(curve, os.path.join(out, rundir.VALIDATION_CURVE_FILE))
        records.write_json(os.path.join(out, records.RUN_FILE), record)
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
        records.write_json(os.path.join(out, records.RUN_FILE), record)
        release_memory()
        return record

    def run_scene(self, scene: str) -> None:
        """Every method of ``scene`` in order: its trials, the selection, its final seeds."""
        if scene not in self.study.scenes:
            raise ValueError(f"--scenes: {scene!r} is not a scene of the study (its scenes: {sorted(self.study.scenes)})")
        t0 = time.perf_counter()
        for method in grid.check_order(self.study):
            for name, settings in zip(self.trial_names(scene, method), grid.trials(self.study, method)):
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
            found = records.walk_series(path)
            series += found
            sources[method] = {"errors": os.path.relpath(path, self.results_dir), "series": len(found)}
        out = dict(statistics.block_length(series), **{"from": sources, "series": len(series)})
        records.write_json(os.path.join(self.results_dir, scene, records.BLOCK_LENGTH_FILE), out)
        logging.info("study: %s block length %d frames (estimates %s)", scene, out["block"],
                     ", ".join(f"{e:.1f}" for e in out["estimates"]))
        return out

    def validation_errors(self, scene: str, method: str, settings: dict) -> str:
        """The ``validation_errors.csv`` of the method's finished trial of ``settings`` (a trial trained from
        scratch): written when missing by retraining the trial here (same config and seed) and evaluating
        it on validation (a retrained score other than the recorded one, to 1e-4 relative, is logged)."""
        name = grid.trial_name(grid.run_key(settings))
        record = self.record(scene, method, name)
        if record is None:
            raise ValueError(f"study: {scene}/{method}/{name} has not run: no validation errors to read")
        path = os.path.join(self.result_dir(scene, method, name), records.VALIDATION_ERRORS_FILE)
        if os.path.exists(path):
            return path
        directory = self.run_dir(scene, method, name)
        if not os.path.isdir(os.path.join(directory, "checkpoints")):
            self._train(self._config(scene, method, record["settings"], record["seed"], False), directory)
        score = grid.validation_score(pipeline.evaluate(directory, split="validation"))
        if not np.isclose(score, record["validation"]["score"], rtol=1e-4):
            logging.warning("study: %s/%s/%s retrained here scores %.6f on validation, its record %.6f (another "
                            "jax or machine): its validation errors are this run's", scene, method, name, score,
                            record["validation"]["score"])
        records.write_errors(os.path.join(pipeline.default_output_dir(directory, "validation"), reporting.PREDICTIONS_FILE),
                     path)
        return path


def release_memory() -> None:
    """Drops the finished run's compiled programs and buffers: one process makes every run, and without
    this XLA's caches grow until the OS refuses memory (after about 20 runs)."""
    jax.clear_caches()
    gc.collect()
