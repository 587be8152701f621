"""Evaluation of a trained workdir: metrics of both kinds, the mean-pose baseline, files and figures.

``evaluate(workdir, checkpoint, split)`` restores a checkpoint, predicts every frame of the split (padded
batches, padding masked out, nothing dropped), decodes positions to world metres, and writes
``results.json``, ``predictions.csv``, ``table1_row.md`` and ``figures/``; for datasets with observed points
also the paper's point-cloud error (``experiments.point_cloud``) and its Figure 8. Single process
(multi-host training runs are evaluated afterwards by one process).
"""

from __future__ import annotations

import os
import time
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from absl import logging

import cga
from datasets import frames, streams, targets
from experiments import config_check, inference, plots, point_cloud, poses as poses_lib, reporting, rundir, runtime
from experiments import retrieval as retrieval_lib
from experiments import sharding
from posenet import metrics, train as posenet_train

FIGURES_DIR = "figures"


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
    t, q = poses_lib.mean_pose(train_position, train_orientation)
    n = len(gt_position)
    pos = np.asarray(metrics.position_error(np.broadcast_to(t, (n, 3)), gt_position))
    rot = np.asarray(metrics.rotation_error(np.broadcast_to(q, (n, 4)), gt_orientation))
    return pos, rot, t, q


def predict_split(p_eval, state, batches, mesh) -> dict[str, np.ndarray]:
    """Runs ``p_eval`` over padded batches; returns the real frames' arrays (host), in batch order.

    Besides the predictions and labels: ``point_sq_error`` when ``p_eval`` gives it, and the batches'
    ``points`` (N, K, 3) and ``points_valid`` (N, K) when the dataset has them (for Figure 8 and for the
    point-cloud error of averaged motors)."""
    keep = {"pred_motor", "pred_position", "pred_orientation", "loss"}
    collected: dict[str, list] = {}
    for batch in batches:
        out = sharding.to_host(p_eval(state, sharding.global_batch(batch, mesh)))
        real = np.asarray(batch["mask"]) > 0
        for key in keep | ({"point_sq_error"} & set(out)):
            collected.setdefault(key, []).append(np.asarray(out[key])[real])
        labels = ("position", "orientation", "target_position", "motor", "points", "points_valid")
        for key in (k for k in labels if k in batch):
            collected.setdefault(key, []).append(np.asarray(batch[key])[real])
        collected.setdefault("image_path", []).append(np.asarray(batch["image_path"], dtype=object)[real])
    return {k: np.concatenate(v) for k, v in collected.items()}


def _averaged_predictions(config, split, norm, tta, window, table, motors, predict) -> dict[str, np.ndarray]:
    """``pred_motor``, ``pred_position``, ``pred_orientation`` (target space) after averaging ``tta`` views
    (``predict(batches)`` runs the network over another view's batches) and smoothing each sequence."""
    inference.check_tta(tta)
    views = [motors] + [predict(streams.make_eval_dataset(config, split, norm, view=v, num_workers=0)[0])["pred_motor"]
                        for v in range(1, tta)]
    motor = views[0] if tta == 1 else inference.average_views(np.stack(views))
    smoothed = np.array(motor)
    starts = np.flatnonzero(np.r_[True, table.sequence[1:] != table.sequence[:-1]])
    for start, stop in zip(starts, np.r_[starts[1:], len(motor)]):
        smoothed[start:stop] = inference.smooth_sequence(motor[start:stop], window)
    position, orientation = cga.pose_from_motor(jnp.asarray(smoothed, jnp.float32), float(config.lam))
    return {"pred_motor": smoothed, "pred_position": np.asarray(position), "pred_orientation": np.asarray(orientation)}


def point_cloud_report(pred: dict, norm, lam: float, averaged: bool, title: str) -> tuple[dict | None, dict | None]:
    """The ``results.json`` ``"point_cloud"`` block and Figure 8's arguments, from :func:`predict_split`'s
    arrays (``pred_motor`` possibly replaced by averaged motors: ``averaged``); ``(None, None)`` when the
    outputs have neither ``point_sq_error`` nor points.

    Per-frame errors come from ``eval_step``, except that they are recomputed on the host
    (:func:`experiments.point_cloud.point_sq_errors`) from the averaged motors (``averaged``) or when
    ``eval_step`` gave none; with averaged motors but no points to recompute them, the block is omitted
    and a warning logged. Figure 8 shows the frame at the median (:func:`point_cloud.median_frame`): its
    valid points moved by ``M`` and ``M^``, decoded to world metres, with both camera centres. The block's
    ``figure8`` entry names that frame, its reported error and the error of the drawn points (m^2).
    """
    has_points = "points" in pred and "points_valid" in pred
    if "point_sq_error" not in pred and not has_points:
        return None, None
    args = (pred["target_position"], pred["orientation"], pred["pred_motor"])
    if has_points and (averaged or "point_sq_error" not in pred):
        err = point_cloud.point_sq_errors(pred["points"], pred["points_valid"], *args, lam)
        source = ("recomputed on the host from the averaged motors (tta / sequence_smoothing)" if averaged
                  else "computed on the host (eval_step gave no point_sq_error)")
    elif averaged:
        logging.warning("point-cloud error omitted: the motors were averaged (tta / sequence_smoothing) and the "
                        "batches have no points to recompute it from")
        return None, None
    else:
        err, source = pred["point_sq_error"], "eval_step"
    num_valid = (np.asarray(pred["points_valid"]) > 0).sum(axis=-1) if has_points else None
    block = point_cloud.summary(err, norm.scale, num_valid, source)
    i = point_cloud.median_frame(err)
    if i is None or not has_points:
        logging.warning("no Figure 8: %s", "no frame has a point-cloud error" if i is None else "no points")
        return block, None
    valid = np.asarray(pred["points_valid"][i]) > 0
    by_gt, by_pred = point_cloud.moved_points(pred["points"][i][valid], *(a[i] for a in args), lam)
    by_gt, by_pred = norm.decode(by_gt), norm.decode(by_pred)
    error = block["per_frame_m2"][i]
    block["figure8"] = {
        "file": os.path.join(FIGURES_DIR, plots.POINT_CLOUD_FIGURE),
        "frame_index": i,
        "image_path": str(pred["image_path"][i]),
        "error_m2": error,
        "drawn_error_m2": float(np.mean(np.sum((by_gt - by_pred) ** 2, axis=-1))),
        "num_points": int(valid.sum()),
    }
    cameras = (norm.decode(np.asarray(pred["target_position"][i], np.float64)),
               norm.decode(np.asarray(pred["pred_position"][i], np.float64)))
    figure = {"by_gt": by_gt, "by_pred": by_pred, "cameras": cameras,
              "title": f"{title}: {pred['image_path'][i]}\npoint-cloud error {error:.3g} m² "
                       f"(RMS {np.sqrt(error):.3g} m), the median frame"}
    return block, figure


def default_output_dir(workdir: str, split: str) -> str:
    """Where :func:`evaluate` writes without ``output_dir``: the workdir itself for the test split, and
    ``<workdir>/eval_<split>`` for ``train``/``validation``, so that they never overwrite the test reports."""
    return workdir if split == "test" else os.path.join(workdir, f"eval_{split}")


def evaluate(workdir: str, checkpoint: str | int | None = None, split: str = "test",
             output_dir: str | None = None, title: str | None = None, tta: int = 1,
             sequence_smoothing: int = 0, retrieval: Sequence[int] = ()) -> dict:
    """Evaluates ``workdir``'s ``checkpoint`` ("best", "latest" or a step; default config.eval_checkpoint).

    Args:
      workdir: an ``experiments.train`` run directory.
      checkpoint: which checkpoint; "best" falls back to the latest when the run has no best one.
      split: "test", "validation" or "train" (the training frames, without augmentation).
      output_dir: where the reports go (default :func:`default_output_dir`).
      title: the scene's name in the table and figures (default: the dataset's TFDS name).
      tta: test-time views averaged on the motor manifold (``experiments.inference``; 1 = off).
      sequence_smoothing: window (frames) of the smoother over each sequence's motors, frames in
        sequence order (0 or 1 = off).
      retrieval: neighbour counts k (e.g. ``(1, 5)``): also report retrieval in the run's feature space
        and the nearest-training-pose oracle (``experiments.retrieval``), as ``results["retrieval"]``
        and ``results["nearest_training_pose_oracle"]`` (standard and paper-compatible), and their per-frame
        standard errors as ``predictions.csv`` columns ``retrieval_k<k>_position_error_m`` ... and
        ``nearest_training_pose_oracle_*``; () = off.

    Returns the results dict (also written as ``results.json``) with an extra ``table_markdown`` entry.

    Raises:
      ValueError: not a training workdir, no such checkpoint, an invalid run config, or a dataset whose
        training statistics no longer match the run's ``position_normalization.json``.
    """
    if jax.process_count() > 1:
        raise ValueError("experiments.evaluate runs in one process: start it without --coordinator_address")
    workdir = os.path.abspath(workdir)
    config = rundir.read_config(workdir)
    config_check.validate(config)
    runtime.configure(config)
    out_dir = os.path.abspath(output_dir) if output_dir else default_output_dir(workdir, split)
    os.makedirs(out_dir, exist_ok=True)
    which = checkpoint if checkpoint is not None else config.eval_checkpoint
    title = title or config.dataset

    mesh = sharding.make_mesh()
    units = str(frames.prepare(config).info.metadata.get("units", "metres"))
    train = frames.select_frames(config, "train")
    norm = targets.PositionNormalization.from_positions(train.position, config.position_normalization)
    rundir.check_normalization(workdir, norm)
    repl = sharding.replicated(mesh)
    template = jax.device_put(rundir.template_state(config), repl)
    state, _, step, which = rundir.restore(workdir, template, which, config.checkpoint_keep)
    batches, table = streams.make_eval_dataset(config, split, norm, num_workers=0)

    p_eval = jax.jit(posenet_train.eval_step, in_shardings=(repl, sharding.batch_sharded(mesh)))
    t0 = time.perf_counter()
    pred = predict_split(p_eval, state, batches, mesh)
    if tta > 1 or sequence_smoothing > 1:
        pred.update(_averaged_predictions(config, split, norm, tta, sequence_smoothing, table, pred["pred_motor"],
                                          lambda view_batches: predict_split(p_eval, state, view_batches, mesh)))
    elapsed = time.perf_counter() - t0
    n = len(pred["image_path"])
    gt_t, gt_q = pred["position"].astype(np.float64), pred["orientation"].astype(np.float64)
    pred_t = norm.decode(pred["pred_position"].astype(np.float64))
    pred_q = pred["pred_orientation"].astype(np.float64)

    decode = "ground_truth_norm" if config.paper_decode_with_gt_norm else "exact"

    def errors(motors, t, q):
        """Standard and paper-compatible per-frame errors of predictions (motors in the target space,
        positions in world metres, quaternions) of the evaluated frames."""
        paper = metrics.paper_compatible_errors(motors, pred["target_position"], pred["orientation"],
                                                float(config.lam), decode=decode)
        return (np.asarray(metrics.position_error(t, gt_t), np.float64),
                np.asarray(metrics.rotation_error(q, gt_q), np.float64),
                np.asarray(paper["position"], np.float64) * norm.scale,  # target units -> metres
                np.asarray(paper["rotation"], np.float64))

    reference_errors = {}  # per-frame standard errors of retrieval and the oracle, for predictions.csv

    def summaries(name, motors, t, q):
        pos, rot, ppos, prot = errors(motors, t, q)
        reference_errors[f"{name}_position_error_m"], reference_errors[f"{name}_rotation_error_deg"] = pos, rot
        return {"standard": standard_summary(pos, rot), "paper": standard_summary(ppos, prot)}

    pos_err, rot_err, paper_pos, paper_rot = errors(pred["pred_motor"], pred_t, pred_q)

    cloud, cloud_figure = point_cloud_report(pred, norm, float(config.lam), tta > 1 or sequence_smoothing > 1, title)
    base_pos, base_rot, base_t, base_q = mean_pose_errors(train.position, train.orientation, gt_t, gt_q)
    results = {
        "dataset": config.dataset,
        "split": split,
        "checkpoint": str(which),
        "checkpoint_step": int(step),
        "num_test_frames": int(n),
        "lam": float(config.lam),
        "loss": config.loss,
        "tta": int(tta),
        "sequence_smoothing": int(sequence_smoothing),
        "mean_eval_loss": float(np.mean(pred["loss"])),
        "standard": {
            "metric": "position ||t^ - t||_2 (m); rotation 2 arccos|<q^, q>| (deg), geodesic",
            **standard_summary(pos_err, rot_err),
        },
        "paper": {
            "metric": "paper-compatible (authors' notebook): position mean over axes |t^ - t| (m); rotation "
                      f"arccos(<R R^~>_0) (deg, half angle); decode={decode}. Comparison with the paper only.",
            **standard_summary(paper_pos, paper_rot),
        },
        "mean_pose_baseline": {
            "metric": "standard; constant prediction = training mean position and chordal mean rotation",
            "position": base_t.tolist(),
            "orientation": base_q.tolist(),
            **standard_summary(base_pos, base_rot),
        },
        "paper_table1": dict(zip(("median_position_m", "median_rotation_deg"), reporting.PAPER_TABLE1[config.dataset]))
        if config.dataset in reporting.PAPER_TABLE1 else None,
        "eval_seconds": elapsed,
    }
    if cloud is not None:
        results["point_cloud"] = cloud
    if retrieval:
        features_fn = retrieval_lib.make_feature_fn(state)
        features = [np.asarray(sharding.to_host(features_fn(sharding.global_batch({"image": b["image"]}, mesh)["image"])))
                    [np.asarray(b["mask"]) > 0] for b in batches]
        results.update(retrieval_lib.evaluate_retrieval(
            config, state, norm, mesh, {"position": gt_t, "features": np.concatenate(features)},
            retrieval_lib.parse_ks(retrieval), summaries))
    if units != "metres":  # a user's scene reconstructed without a scale: say so wherever a figure goes
        results["units"] = units
        results["standard"]["metric"] = f"POSITIONS IN {units.upper()}; " + results["standard"]["metric"]
        logging.warning("%s: positions are in %s, not metres: every position error of %s is in those units",
                        config.dataset, units, out_dir)
    table = reporting.table1_row(title, config.dataset, results)
    if units != "metres":
        table += f"\nPosition errors (labelled m) are in {units}: the scene has no metric scale.\n"
    reporting.write_results(out_dir, results)
    reporting.write_predictions(
        out_dir, list(pred["image_path"]), gt_t, gt_q, pred_t, pred_q, pred["pred_motor"],
        {
            "position_error_m": pos_err,
            "rotation_error_deg": rot_err,
            "paper_position_error_m": paper_pos,
            "paper_rotation_error_deg": paper_rot,
            **({"point_sq_error_m2": np.array([np.nan if v is None else v for v in cloud["per_frame_m2"]])}
               if cloud is not None else {}),
            **reference_errors,
        },
    )
    reporting.write_table_row(out_dir, table)
    if config.figure_rotor_convention == "notebook":  # the notebook's quaternion -> rotor map (its Fig. 4)
        gt_rotor, pred_rotor = (np.asarray(metrics.notebook_rotor_from_quaternion(q.astype(np.float32)))
                                for q in (gt_q, pred_q))
    else:
        gt_rotor, pred_rotor = (np.asarray(cga.rotor_from_quaternion(q.astype(np.float32)).coeffs)
                                for q in (gt_q, pred_q))
    plots.write_all(os.path.join(out_dir, FIGURES_DIR), title, gt_t, pred_t, gt_rotor, pred_rotor, pos_err, rot_err,
                    cloud_figure)
    logging.info("evaluated %s step %d on %d %s frames in %.1f s", workdir, step, n, split, elapsed)
    results["table_markdown"] = table
    return results
