"""Evaluation of a trained workdir: metrics of both kinds, the mean-pose baseline, files and figures.

``evaluate(workdir, checkpoint, split)`` restores a checkpoint, predicts every frame of the split (padded
batches, padding masked out, nothing dropped), decodes positions to world metres, and writes
``results.json``, ``predictions.csv``, ``table1_row.md`` and ``figures/``; for datasets with observed points
also the paper's point-cloud error (``experiments.evaluation.point_cloud``) and its Figure 8. Single process
(multi-host training runs are evaluated afterwards by one process). Its steps: restore (``experiments.inference.run``)
and predict (``experiments.evaluation.predictions``: views, ensembles, smoothing, the uncertainty
estimators' sigmas),
:func:`frame_errors`, :func:`results_of` (and :func:`retrieval_results`, the ``"uncertainty"`` entries of
``experiments.evaluation.uncertainty_metrics``), :func:`write_reports`.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Sequence

import jax
import numpy as np
import scipy.spatial
from absl import logging

import cga
from datasets import frames
from experiments.core import sharding
from experiments.evaluation import baselines, plots, point_cloud, refined, reporting, uncertainty_metrics
from experiments.evaluation import retrieval as retrieval_lib  # evaluate()'s argument is named retrieval
from experiments.evaluation.predictions import Scene, predict, scene_of
from experiments.inference import calibration
from experiments.inference.run import Run, restore_members
from experiments.refinement import refine as refine_lib
from posenet import metrics

FIGURES_DIR = plots.FIGURES_DIR


def standard_summary(position_err: np.ndarray, rotation_err: np.ndarray) -> dict:
    """``posenet.metrics.summarize`` with result keys named ``<stat>_position_m`` / ``<stat>_rotation_deg``."""
    raw = metrics.summarize(position_err, rotation_err)
    out = {"num_frames": int(raw.pop("count")), "num_nonfinite": int(raw.pop("nonfinite"))}
    for key, value in raw.items():
        if key.startswith("position_"):
            out[f"{key[len('position_'):]}_position_m"] = value
        elif key.startswith("rotation_"):
            out[f"{key[len('rotation_'):]}_rotation_deg"] = value
        else:
            out[key] = value
    return out


def mean_pose_errors(train_position, train_orientation, gt_position, gt_orientation):
    """Standard per-frame errors of always predicting the training mean pose (see poses.mean_pose)."""
    t, q = baselines.mean_pose(train_position, train_orientation)
    n = len(gt_position)
    pos = np.asarray(metrics.position_error(np.broadcast_to(t, (n, 3)), gt_position))
    rot = np.asarray(metrics.rotation_error(np.broadcast_to(q, (n, 4)), gt_orientation))
    return pos, rot, t, q


def default_output_dir(workdir: str, split: str) -> str:
    """Where :func:`evaluate` writes without ``output_dir``: the workdir itself for the test split, and
    ``<workdir>/eval_<split>`` for ``train``/``validation``, so that they never overwrite the test reports."""
    return workdir if split == "test" else os.path.join(workdir, f"eval_{split}")


@dataclasses.dataclass(frozen=True)
class Poses:
    """The evaluated frames' poses, float64: positions (N, 3) in world metres (the scene's units) and unit
    quaternions (N, 4) ``(w, x, y, z)``, ground truth (``gt_*``) and predicted."""

    gt_position: np.ndarray
    gt_orientation: np.ndarray
    position: np.ndarray
    orientation: np.ndarray

    @classmethod
    def of(cls, pred: dict, normalization) -> "Poses":
        """From :func:`predict_split`'s arrays; predicted positions decoded from the target space."""
        return cls(pred["position"].astype(np.float64), pred["orientation"].astype(np.float64),
                   normalization.decode(pred["pred_position"].astype(np.float64)),
                   pred["pred_orientation"].astype(np.float64))


def _paper_decode(config) -> str:
    """The ``decode`` of ``posenet.metrics.paper_compatible_errors`` that ``config`` asks for."""
    return "ground_truth_norm" if config.paper_decode_with_gt_norm else "exact"


def frame_errors(run: Run, pred: dict, motors, position, orientation) -> dict[str, np.ndarray]:
    """Per-frame errors (N,) float64 of predictions of the evaluated frames (``pred``: their labels):
    ``motors`` (N, 8) in the target space, ``position`` (N, 3) world metres, ``orientation`` (N, 4).

    Keys (the ``predictions.csv`` columns): ``position_error_m``, ``rotation_error_deg`` (standard) and
    ``paper_position_error_m``, ``paper_rotation_error_deg`` (paper-compatible).
    """
    paper = metrics.paper_compatible_errors(motors, pred["target_position"], pred["orientation"],
                                            float(run.config.lam), decode=_paper_decode(run.config))
    return {
        "position_error_m": np.asarray(metrics.position_error(position, pred["position"].astype(np.float64)),
                                       np.float64),
        "rotation_error_deg": np.asarray(metrics.rotation_error(orientation, pred["orientation"].astype(np.float64)),
                                         np.float64),
        "paper_position_error_m": np.asarray(paper["position"], np.float64) * run.normalization.scale,  # -> m
        "paper_rotation_error_deg": np.asarray(paper["rotation"], np.float64),
    }


def _summaries(errors: dict[str, np.ndarray]) -> dict:
    """``{"standard": ..., "paper": ...}``: :func:`standard_summary` of :func:`frame_errors`' two metrics."""
    return {"standard": standard_summary(errors["position_error_m"], errors["rotation_error_deg"]),
            "paper": standard_summary(errors["paper_position_error_m"], errors["paper_rotation_error_deg"])}


def results_of(run: Run, scene: Scene, split: str, pred: dict, poses: Poses, errors: dict, *, tta: int,
               sequence_smoothing: int, seconds: float) -> dict:
    """The ``results.json`` entries of the network's predictions (``errors``: :func:`frame_errors`) and of
    the mean-pose baseline (errors m and deg; summaries as :func:`standard_summary`)."""
    config = run.config
    base_pos, base_rot, base_t, base_q = mean_pose_errors(scene.train.position, scene.train.orientation,
                                                          poses.gt_position, poses.gt_orientation)
    summaries = _summaries(errors)
    return {
        "dataset": config.dataset,
        "split": split,
        "checkpoint": run.checkpoint,
        "checkpoint_step": run.step,
        "num_test_frames": int(len(pred["image_path"])),
        "lam": float(config.lam),
        "loss": config.loss,
        "tta": int(tta),
        "sequence_smoothing": int(sequence_smoothing),
        "mean_eval_loss": float(np.mean(pred["loss"])),
        "standard": {
            "metric": "position ||t^ - t||_2 (m); rotation 2 arccos|<q^, q>| (deg), geodesic",
            **summaries["standard"],
        },
        "paper": {
            "metric": "paper-compatible (authors' notebook): position mean over axes |t^ - t| (m); rotation "
                      f"arccos(<R R^~>_0) (deg, half angle); decode={_paper_decode(config)}. Comparison with "
                      "the paper only.",
            **summaries["paper"],
        },
        "mean_pose_baseline": {
            "metric": "standard; constant prediction = training mean position and chordal mean rotation",
            "position": base_t.tolist(),
            "orientation": base_q.tolist(),
            **standard_summary(base_pos, base_rot),
        },
        "paper_table1": dict(zip(("median_position_m", "median_rotation_deg"), reporting.PAPER_TABLE1[config.dataset]))
        if config.dataset in reporting.PAPER_TABLE1 else None,
        "eval_seconds": seconds,
    }


def split_features(run: Run, batches) -> np.ndarray:
    """``(N, F)``: the run's retrieval features (``retrieval.make_feature_fn``) of the real frames of an
    evaluated split's padded ``batches``, in order."""
    features_fn = retrieval_lib.make_feature_fn(run.state)
    parts = []
    for b in batches:
        out = sharding.to_host(features_fn(sharding.global_batch({"image": b["image"]}, run.mesh)["image"]))
        parts.append(np.asarray(out)[np.asarray(b["mask"]) > 0])
    return np.concatenate(parts)


def retrieval_results(run: Run, pred: dict, batches,
                      ks: Sequence[int]) -> tuple[dict, dict[str, np.ndarray]]:
    """``(entries, columns)``: the ``results.json`` entries of retrieval with ``ks`` neighbours and of the
    nearest-training-pose oracle (``experiments.evaluation.retrieval.evaluate_retrieval``) for the evaluated frames
    (``pred``, ``batches``: :func:`predict`'s), and their per-frame standard errors (N,) as
    ``predictions.csv`` columns ``<name>_position_error_m`` (m) and ``<name>_rotation_error_deg``."""
    columns = {}

    def summaries(name, motors, position, orientation):
        errors = frame_errors(run, pred, motors, position, orientation)
        columns[f"{name}_position_error_m"] = errors["position_error_m"]
        columns[f"{name}_rotation_error_deg"] = errors["rotation_error_deg"]
        return _summaries(errors)

    test = {"position": pred["position"].astype(np.float64), "features": split_features(run, batches)}
    entries = retrieval_lib.evaluate_retrieval(run.config, run.state, run.normalization, run.mesh, test,
                                               retrieval_lib.parse_ks(ks), summaries)
    return entries, columns


def mark_units(results: dict, units: str, out_dir: str) -> None:
    """For a scene whose positions are not in metres (a user's scene reconstructed without a scale): says
    so in ``results`` (``"units"`` and the standard metric's words) and in the log."""
    results["units"] = units
    results["standard"]["metric"] = f"POSITIONS IN {units.upper()}; " + results["standard"]["metric"]
    logging.warning("%s: positions are in %s, not metres: every position error of %s is in those units",
                    results["dataset"], units, out_dir)


def write_reports(out_dir: str, title: str, run: Run, scene: Scene, results: dict, pred: dict, poses: Poses,
                  columns: dict[str, np.ndarray], cloud_figure: dict | None) -> str:
    """Writes ``results.json``, ``predictions.csv`` (the per-frame error ``columns``), ``table1_row.md`` and
    the figures into ``out_dir``; returns the table's Markdown."""
    table = reporting.table1_row(title, run.config.dataset, results)
    if scene.units != "metres":
        table += f"\nPosition errors (labelled m) are in {scene.units}: the scene has no metric scale.\n"
    reporting.write_results(out_dir, results)
    reporting.write_predictions(out_dir, list(pred["image_path"]), poses.gt_position, poses.gt_orientation,
                                poses.position, poses.orientation, pred["pred_motor"], columns)
    reporting.write_table_row(out_dir, table)
    write_figures(os.path.join(out_dir, FIGURES_DIR), title, run.config, poses, columns, cloud_figure)
    return table


def write_figures(figures_dir: str, title: str, config, poses: Poses, errors: dict[str, np.ndarray],
                  cloud_figure: dict | None) -> None:
    """``plots.write_all`` of the trajectories, the rotors (the notebook's quaternion -> rotor map, its
    Fig. 4, with ``config.figure_rotor_convention = "notebook"``), the standard ``errors`` and Figure 8."""
    quaternions = (poses.gt_orientation.astype(np.float32), poses.orientation.astype(np.float32))
    if config.figure_rotor_convention == "notebook":
        gt_rotor, pred_rotor = (np.asarray(metrics.notebook_rotor_from_quaternion(q)) for q in quaternions)
    else:
        gt_rotor, pred_rotor = (np.asarray(cga.rotor_from_quaternion(q).coeffs) for q in quaternions)
    plots.write_all(figures_dir, title, poses.gt_position, poses.position, gt_rotor, pred_rotor,
                    errors["position_error_m"], errors["rotation_error_deg"], cloud_figure)


def _workdirs(workdir, output_dir: str | None) -> list[str]:
    """``workdir`` (one or a list) as absolute paths; ValueError for several processes, no workdir, or an
    ensemble without ``output_dir``."""
    if jax.process_count() > 1:
        raise ValueError("experiments.evaluate runs in one process: start it without --coordinator_address")
    workdirs = [os.path.abspath(w) for w in ([workdir] if isinstance(workdir, (str, os.PathLike)) else workdir)]
    if not workdirs:
        raise ValueError("evaluate: no workdir given")
    if len(workdirs) > 1 and not output_dir:
        raise ValueError(f"an ensemble of {len(workdirs)} workdirs needs output_dir (--output_dir): its reports "
                         "belong to none of the members")
    return workdirs


@dataclasses.dataclass
class Estimates:
    """A split's predictions as ``evaluate`` reports them: :func:`predict`'s ``pred``, ``sigmas`` (estimator ->
    ``SIGMAS`` (N,)), ``batches`` and ``seconds``; the decoded ``poses``; the per-frame ``columns`` of
    :func:`frame_errors`; and with a map, the refinement's output ``refined`` and its poses' errors
    ``refined_errors`` (``experiments.evaluation.refined``), else None."""

    pred: dict
    sigmas: dict
    batches: object
    seconds: float
    poses: Poses
    columns: dict
    refined: dict | None = None
    refined_errors: dict | None = None

    def estimator_errors(self, name: str) -> dict[str, np.ndarray]:
        """The errors ``(N,)`` an estimator's sigmas predict: the refined poses' for ``"refinement"``."""
        source = self.refined_errors if name == refine_lib.ESTIMATOR else self.columns
        return {k: source[k] for k in ("position_error_m", "rotation_error_deg")}

    def all_sigmas(self) -> dict:
        out = dict(self.sigmas)
        if self.refined is not None:
            out[refine_lib.ESTIMATOR] = refined.sigmas(self.refined)
        return out


def estimates(runs: Sequence[Run], split: str, tta: int, sequence_smoothing: int, map_=None,
              settings: refine_lib.Settings | None = None) -> Estimates:
    """:class:`Estimates` of ``split`` (the one path of ``evaluate`` and of its calibration)."""
    run = runs[0]
    pred, sigmas, batches, seconds = predict(runs, split, tta, sequence_smoothing)
    poses = Poses.of(pred, run.normalization)
    columns = frame_errors(run, pred, pred["pred_motor"], poses.position, poses.orientation)
    out = Estimates(pred, sigmas, batches, seconds, poses, columns)
    if map_ is not None:
        out.refined = refined.refine_split(run.config, split, pred["image_path"], poses.position, poses.orientation,
                                           map_, settings)
        out.refined_errors = refined.errors(out.refined, poses.gt_position, poses.gt_orientation)
    return out


def _calibration_context(runs: Sequence[Run], name: str, tta: int, sequence_smoothing: int, map_,
                         settings) -> tuple[str, str]:
    """``(file, key)`` of estimator ``name``'s calibration: in the map's folder for the refinement, else in
    the first run's workdir; the key names what the sigmas depend on."""
    context = dict(dataset=str(runs[0].config.dataset), members=[r.workdir for r in runs],
                   checkpoints=[int(r.step) for r in runs], tta=int(tta), sequence_smoothing=int(sequence_smoothing))
    if name == refine_lib.ESTIMATOR:
        context.update(map=map_.directory, **{f"refine_{k}": v for k, v in settings.to_dict().items()})
        folder = map_.directory
    else:
        folder = runs[0].workdir
    return calibration.file_in(folder), calibration.context_key(name, **context)


def validation_fingerprint(config) -> str:
    """The :func:`calibration.frames_fingerprint` of the run's validation frames (needs the dataset)."""
    validation = frames.select_frames(config, "validation")
    return calibration.frames_fingerprint(list(validation.image_path), validation.position)


def calibrations(runs: Sequence[Run], names: Sequence[str], tta: int, sequence_smoothing: int, map_=None,
                 settings=None, validation: Estimates | None = None) -> dict[str, dict]:
    """Each estimator of ``names``' split-conformal calibration (``experiments.inference.calibration``),
    read from where it is stored when it was fitted on today's validation frames (its ``frames``
    fingerprint), else fitted on the validation split (its :class:`Estimates`, made here once when not
    given) and stored; a stale or unfingerprinted one is logged and replaced. An empty validation split
    gives no calibrations (logged)."""
    if not len(frames.select_frames(runs[0].config, "validation")):
        logging.warning("no validation frames: the %s sigmas are not calibrated", ", ".join(names))
        return {}
    fingerprint = validation_fingerprint(runs[0].config)
    out, missing = {}, []
    for name in names:
        path, key = _calibration_context(runs, name, tta, sequence_smoothing, map_, settings)
        found = calibration.load(path, key)
        if found is not None and found.get("frames") == fingerprint:
            logging.info("calibration of %s: %s (%s)", name, path, key)
            out[name] = found
            continue
        if found is not None:
            logging.warning("%s: the stored calibration of %s was fitted on %s, the validation frames now are %s: "
                            "fitting it again", path, name, found.get("frames", "frames it does not name"),
                            fingerprint)
        missing.append((name, path, key))
    if not missing:
        return out
    if validation is None:
        logging.info("fitting the calibration of %s on the validation split", ", ".join(n for n, _, _ in missing))
        validation = estimates(runs, "validation", tta, sequence_smoothing, map_, settings)
    sigmas = validation.all_sigmas()
    for name, path, key in missing:
        refined_on = f", refined on {map_.directory}" if name == refine_lib.ESTIMATOR else ""
        fitted_on = (f"validation split of {runs[0].config.dataset} ({len(validation.pred['image_path'])} frames; "
                     f"{len(runs)} run(s), tta={tta}{refined_on})")
        usable = np.isfinite(np.asarray(sigmas[name]["position_sigma_m"], np.float64)).sum()
        if not usable:
            logging.warning("no validation frame has a %s sigma (e.g. none was refined): its bounds are not "
                            "calibrated", name)
            continue
        out[name] = calibration.fit(sigmas[name], validation.estimator_errors(name), runs[0].config.calibration.levels,
                                    estimator=name, fitted_on=fitted_on, frames=fingerprint)
        calibration.store(path, key, out[name])
        logging.info("calibration of %s fitted on %d validation frames: %s (%s)", name, out[name]["num_frames"], path,
                     key)
    return out


def nearest_training_distance(train: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """``(N,)``: the distance from each camera centre of ``positions`` ``(N, 3)`` to the nearest of ``train``
    ``(M, 3)`` (world, the scene's units)."""
    return scipy.spatial.cKDTree(np.asarray(train, np.float64).reshape(-1, 3)).query(
        np.asarray(positions, np.float64).reshape(-1, 3))[0]


def calibration_distance(train: np.ndarray, validation: np.ndarray, evaluated: np.ndarray, split: str,
                         warning_ratio: float) -> dict | None:
    """How far the calibration's frames and the evaluated ones are from training: the median distance from
    each true camera centre of ``validation`` ``(V, 3)`` and of ``evaluated`` ``(N, 3)`` (the ``split``
    frames) to the nearest of ``train`` ``(M, 3)``, and their ratio. The split-conformal guarantee needs the
    two sets alike (exchangeable); a ratio above ``warning_ratio`` (``config.calibration.
    distance_warning_ratio``) is logged as a warning. None when either set is empty."""
    if not len(validation) or not len(evaluated) or not len(train):
        return None
    near = float(np.median(nearest_training_distance(train, validation)))
    far = float(np.median(nearest_training_distance(train, evaluated)))
    ratio = far / near if near > 0 else float("inf")
    if ratio > float(warning_ratio):
        logging.warning("the %s frames are a median %.3g from the nearest training camera, the validation frames the "
                        "bounds were calibrated on %.3g (x%.2g): the bounds will likely hold fewer frames than they "
                        "claim (a validation split as far from training as these frames fits them better)", split,
                        far, near, ratio)
    return {"what": "median distance from each frame's true camera centre to the nearest training camera centre",
            "evaluated_split": split, "validation_median_m": near, "evaluated_median_m": far, "ratio": ratio}


def localizer_calibrations(localizer, tta: int, sequence_smoothing: int, map_=None, settings=None) -> dict[str, dict]:
    """The calibrations ``localize`` applies: of ``localizer``'s estimator (``Localizer.estimator(tta)``) and,
    with a map, of the refinement. Where the run's dataset is prepared on this machine, :func:`calibrations`
    (checked against its validation frames, fitted when missing or stale); otherwise those stored, as they
    are (logged; the missing ones: run ``evaluate`` once where the dataset is)."""
    runs = list(getattr(localizer, "members", [localizer]))
    names = [n for n in (localizer.estimator(tta), refine_lib.ESTIMATOR if map_ is not None else None) if n]
    if not names:
        return {}
    if frames.DatasetLocation.of(runs[0].config).builder().is_prepared():
        return calibrations(runs, names, tta, sequence_smoothing, map_, settings)
    stored = {}
    for name in names:
        path, key = _calibration_context(runs, name, tta, sequence_smoothing, map_, settings)
        found = calibration.load(path, key)
        if found is not None:
            stored[name] = found
    if len(stored) < len(names):
        logging.warning("%s: no stored calibration of %s and the dataset %s is not prepared here: the bounds are not "
                        "written (run experiments.evaluate once where the dataset is)", runs[0].workdir,
                        ", ".join(sorted(set(names) - set(stored))), runs[0].config.dataset)
    else:
        logging.info("%s: the stored calibrations of %s, unchecked (the dataset %s is not prepared here)",
                     runs[0].workdir, ", ".join(names), runs[0].config.dataset)
    return stored


def _use_dataset(runs: Sequence[Run], dataset: str | None) -> None:
    """Points every run at ``dataset`` (another builder config whose training split is the run's: its
    statistics are checked by ``scene_of``)."""
    if dataset:
        for r in runs:
            r.config.dataset = str(dataset)


def evaluate(workdir, checkpoint: str | int | None = None, split: str = "test",
             output_dir: str | None = None, title: str | None = None, tta: int = 1,
             sequence_smoothing: int = 0, retrieval: Sequence[int] = (), refine=None,
             refine_frames: int | None = None, refine_min_inliers: int | None = None,
             dataset: str | None = None) -> dict:
    """Evaluates ``workdir``'s ``checkpoint`` ("best", "latest" or a step; default config.eval_checkpoint).

    Args:
      workdir: an ``experiments.train`` run directory, or a list of them: an ensemble (one config, other
        seeds), whose poses are the members' mean motor; it needs ``output_dir``.
      checkpoint: which checkpoint; "best" falls back to the latest when the run has no best one.
      split: "test", "validation" or "train" (the training frames, without augmentation).
      output_dir: where the reports go (default :func:`default_output_dir`).
      title: the scene's name in the table and figures (default: the dataset's TFDS name).
      tta: test-time views averaged on the motor manifold (``experiments.inference.estimate``; 1 = off).
      sequence_smoothing: window (frames) of the smoother over each sequence's motors, frames in
        sequence order (0 or 1 = off).
      retrieval: neighbour counts k (e.g. ``(1, 5)``; () = off): also report retrieval in the run's feature
        space and the nearest-training-pose oracle (:func:`retrieval_results`: an ensemble's first member's
        features; every training frame is a reference, also the walks a bagged member left out).
      refine: a map directory (``experiments.build_map``): also refine each frame's pose on it
        (``experiments.evaluation.refined``; ``refine_frames``, ``refine_min_inliers`` in place of
        ``config.refinement.frames``, ``min_inliers``): ``results.json["refinement"]``, the ``refined*``
        and ``inliers`` columns, and the estimator ``"refinement"``.
      dataset: evaluate on this dataset instead of the run's (e.g. ``synthetic_scene/courtyard_unlike``,
        whose training split is the run's; checked by the training statistics).

    Returns the results dict (also written as ``results.json``) with an extra ``table_markdown`` entry.
    With an uncertainty estimator on (an ensemble, ``tta > 1``, a learned variance, a refinement) it has
    ``"uncertainty": {estimator: experiments.evaluation.uncertainty_metrics.entry}``, with the coverage of
    the bounds calibrated on the validation split (:func:`calibrations`); ``predictions.csv`` the
    estimators' sigma and bound columns and ``figures/`` their rejection curves.

    Raises:
      ValueError: not a training workdir, no such checkpoint, an invalid run config, or a dataset whose
        training statistics no longer match the run's ``position_normalization.json``; an ensemble without
        ``output_dir`` or whose members differ; ``refine`` not a complete map.
    """
    workdirs = _workdirs(workdir, output_dir)
    map_ = refine_lib.load(refine) if refine is not None else None  # a bad map is refused before any work
    runs = restore_members(workdirs, checkpoint)
    _use_dataset(runs, dataset)
    run, config = runs[0], runs[0].config
    settings = refine_lib.Settings.of(config.refinement, refine_frames, refine_min_inliers) if map_ else None
    scene = scene_of(run)
    out_dir = os.path.abspath(output_dir) if output_dir else default_output_dir(run.workdir, split)
    os.makedirs(out_dir, exist_ok=True)
    title = title or config.dataset

    found = estimates(runs, split, tta, sequence_smoothing, map_, settings)
    pred, sigmas, poses, columns = found.pred, found.all_sigmas(), found.poses, found.columns
    averaged = tta > 1 or sequence_smoothing > 1 or len(runs) > 1
    cloud, cloud_figure = point_cloud.report(pred, run.normalization, run.lam, averaged, title)
    results = results_of(run, scene, split, pred, poses, columns, tta=tta, sequence_smoothing=sequence_smoothing,
                         seconds=found.seconds)
    if len(runs) > 1:
        results["ensemble"] = [{"workdir": r.workdir, "checkpoint": r.checkpoint, "step": r.step} for r in runs]
    if map_ is not None:
        regressed = {k: columns[k] for k in ("position_error_m", "rotation_error_deg")}
        results["refinement"] = refined.block(found.refined, found.refined_errors, regressed, map_)
        results["refinement_settings"] = {"map_dir": map_.directory, **settings.to_dict()}
    fitted = calibrations(runs, list(sigmas), tta, sequence_smoothing, map_, settings,
                          validation=found if split == "validation" else None) if sigmas else {}
    if sigmas:
        results["calibration_distance"] = calibration_distance(
            scene.train.position, frames.select_frames(config, "validation").position,
            poses.gt_position, split, config.calibration.distance_warning_ratio)
        results["uncertainty"] = {name: uncertainty_metrics.entry(name, value, found.estimator_errors(name),
                                                                  fitted.get(name))
                                  for name, value in sigmas.items()}
    if cloud is not None:
        results["point_cloud"] = cloud
        columns["point_sq_error_m2"] = np.array([np.nan if v is None else v for v in cloud["per_frame_m2"]])
    if retrieval:
        entries, reference_columns = retrieval_results(run, pred, found.batches, retrieval)
        results.update(entries)
        columns.update(reference_columns)
    if scene.units != "metres":
        mark_units(results, scene.units, out_dir)
    errors = {k: columns[k] for k in ("position_error_m", "rotation_error_deg")}
    if map_ is not None:
        columns.update(refined.columns(found.refined, found.refined_errors))
    columns.update(uncertainty_metrics.columns(sigmas, fitted))
    table = write_reports(out_dir, title, run, scene, results, pred, poses, columns, cloud_figure)
    regressor_sigmas = {k: v for k, v in sigmas.items() if k != refine_lib.ESTIMATOR}
    uncertainty_metrics.write_figures(os.path.join(out_dir, FIGURES_DIR), title, regressor_sigmas, errors)
    logging.info("evaluated %s step %d on %d %s frames in %.1f s", ", ".join(workdirs), run.step,
                 len(pred["image_path"]), split, found.seconds)
    results["table_markdown"] = table
    return results
