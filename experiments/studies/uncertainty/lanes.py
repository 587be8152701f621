"""Where across the lane band a regressor puts each walk of a synthetic lane scene, and whether its features
carry the lane at all (docs/uncertainty.md, fourth and fifth passes; issue 37).

A walk of ``synthetic_scene`` goes round one lane, a superellipse a fraction ``f`` of the way from the
inner to the outer lane (``datasets.synthetic_scene.trajectories.lane_fraction``). Reading ``f`` off the true
and the predicted camera centres of every frame says whether the network resolves the lane (predicted
``f`` following the true one) or puts every walk near the middle of the band (a bias that every member of
an ensemble trained on the same walks shares, so that their spread cannot see it).

- :func:`walk_lanes`: per walk of an evaluation (``experiments.evaluate``'s ``predictions.csv``), the
  median true and predicted ``f``, the median position error and each estimator's median position sigma.
- :func:`probe`: a read-out of the lane from the run's features
  (``experiments.evaluation.retrieval.make_feature_fn``), fitted on the training or the validation frames
  and applied to test frames: a ridge regression from the standardised features to the world ``(x, y)`` of
  the camera (:func:`ridge`), or the mean ``(x, y)`` of the nearest fitted frames in cosine
  (:func:`nearest`). If read-outs fitted on walks between the training lanes (validation) still put the
  test walks near the middle, the lane is not in the features there, and no sigma computed from those
  features can follow it.

Positions are world metres (``pred_x``, ``pred_y`` of the regressed pose; the refined pose is not used).
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from datasets import streams
from datasets.synthetic_scene import synthetic_scene_dataset_builder as scene_builder
from datasets.synthetic_scene import trajectories
from experiments.evaluation import pipeline, retrieval
from experiments.inference import run as run_lib
from experiments.studies.uncertainty import coverage

_BUILDER = "synthetic_scene/"


def trajectory_of(dataset: str) -> trajectories.TrajectoryConfig:
    """The lanes of a ``synthetic_scene/<config>`` TFDS name (its training and validation walks' lanes; a
    config's own test walks, lane or polyline, are read against the same band)."""
    configs = {c.name: c for c in scene_builder.Builder.BUILDER_CONFIGS}
    name = dataset[len(_BUILDER):] if dataset.startswith(_BUILDER) else None
    if name not in configs or configs[name].trajectory is None:
        raise ValueError(f"lane fractions need a synthetic_scene lane dataset ({sorted(_BUILDER + c for c in configs)}), "
                         f"got {dataset!r}")
    return configs[name].trajectory


def walk_lanes(walks: np.ndarray, true_xy: np.ndarray, predicted_xy: np.ndarray, error: np.ndarray,
               trajectory: trajectories.TrajectoryConfig, sigmas: dict[str, np.ndarray] | None = None) -> list[dict]:
    """One row per walk (sorted by name): ``walk``, ``frames``, ``true_lane`` and ``predicted_lane`` (median
    lane fractions), ``median_error_m`` (of ``error``) and ``median_<estimator>_position_sigma_m`` for each
    ``sigmas`` entry. ``walks (N,)`` names each frame's walk; ``true_xy``, ``predicted_xy`` ``(N, 2)`` world m;
    ``error (N,)`` m; ``sigmas``: estimator -> ``(N,)`` position sigma (m)."""
    true_f = trajectories.lane_fraction(trajectory, true_xy)
    predicted_f = trajectories.lane_fraction(trajectory, predicted_xy)
    rows = []
    for walk in sorted(set(walks.tolist())):
        m = walks == walk
        row = {"walk": str(walk), "frames": int(m.sum()), "true_lane": float(np.median(true_f[m])),
               "predicted_lane": float(np.median(predicted_f[m])), "median_error_m": float(np.median(error[m]))}
        for name, sigma in (sigmas or {}).items():
            row[f"median_{name}_position_sigma_m"] = float(np.nanmedian(sigma[m]))
        rows.append(row)
    return rows


def evaluation_lanes(eval_dir: str, dataset: str) -> list[dict]:
    """:func:`walk_lanes` of the evaluation in ``eval_dir`` of ``dataset`` (its ``predictions.csv``: the
    regressed pose's standard position error, every estimator's position sigma)."""
    columns = coverage.read_columns(eval_dir)
    sigmas = {name: columns[f"{name}_position_sigma_m"] for name in coverage.estimators(columns)}
    xy = lambda prefix: np.stack([columns[f"{prefix}_x"], columns[f"{prefix}_y"]], axis=-1)
    return walk_lanes(coverage.walks_of(columns["image_path"]), xy("gt"), xy("pred"), columns["position_error_m"],
                      trajectory_of(dataset), sigmas)


def ridge(features: np.ndarray, targets: np.ndarray, strength: float):
    """A ridge regression ``(N, F) -> (N, T)`` on standardised features with an unpenalised intercept;
    returns ``predict(features (M, F)) -> (M, T)``."""
    mean, scale = features.mean(axis=0), features.std(axis=0) + 1e-6
    z = (features - mean) / scale
    centre = targets.mean(axis=0)
    weights = np.linalg.solve(z.T @ z + strength * np.eye(z.shape[1]), z.T @ (targets - centre))
    return lambda x: ((x - mean) / scale) @ weights + centre


@dataclasses.dataclass(frozen=True)
class Frames:
    """One set of frames of a run: ``features (N, F)``, world ``xy (N, 2)`` (m), ``walks (N,)``."""

    features: np.ndarray
    xy: np.ndarray
    walks: np.ndarray


def run_frames(run, subset: str, dataset: str | None = None) -> Frames:
    """The run's features of ``subset`` (``"train"`` with every training walk, ``"validation"``, ``"test"``)
    of its dataset or of ``dataset`` (another config of the same scene), evaluation preparation."""
    config = run.config.copy_and_resolve_references()
    if dataset:
        config.dataset = dataset
    batches, table = streams.make_eval_dataset(config, subset, run.normalization, all_sequences=True, num_workers=0)
    return Frames(pipeline.split_features(run, batches), np.asarray(table.position)[:, :2],
                  np.array(table.sequence, object))


def nearest(features: np.ndarray, targets: np.ndarray, k: int):
    """A nearest-neighbour read-out: the mean target of the ``k`` frames of ``features (N, F)`` nearest in
    cosine (``experiments.evaluation.retrieval.cosine_neighbours``, as ``evaluate --retrieval``); returns
    ``predict(features (M, F)) -> (M, T)``."""
    return lambda x: targets[retrieval.cosine_neighbours(features, x, k)[0]].mean(axis=1)


def probe(fit: Frames, targets: dict[str, Frames], trajectory, predict_fn) -> dict[str, list[dict]]:
    """:func:`walk_lanes` of a read-out ``predict_fn(features, xy) -> predict`` (:func:`ridge`,
    :func:`nearest`) fitted on ``fit`` and applied to each of ``targets`` (label -> frames); the error is the
    planar distance of the read-out ``(x, y)``."""
    predict = predict_fn(fit.features, fit.xy)
    out = {}
    for label, frames in targets.items():
        xy = predict(frames.features)
        out[label] = walk_lanes(frames.walks, frames.xy, xy, np.linalg.norm(xy - frames.xy, axis=-1), trajectory)
    return out


def probe_run(workdir: str, fit_subsets, datasets, strength: float, neighbours: int = 0) -> dict:
    """The read-outs of the run in ``workdir`` (latest checkpoint when it has no best one), fitted on each of
    ``fit_subsets`` and applied to its training, validation and test frames and to the test split of each
    of ``datasets``: the ridge read-out (strength ``strength``) and, for ``neighbours`` > 0, the mean of the
    ``neighbours`` nearest fitted frames.
    Returns ``{"run", "strength", "neighbours", "fits": {read_out: {subset: {"<dataset> <subset>": rows}}}}``
    with ``read_out`` ``"ridge"`` or ``"nearest_<k>"``; the fitted subset's own rows are included (how well
    the read-out fits; a nearest-neighbour read-out finds each fitted frame itself)."""
    run = run_lib.restore(workdir, checkpoint="best")
    trajectory = trajectory_of(run.config.dataset)
    frames = {s: run_frames(run, s) for s in set(fit_subsets) | {"train", "validation"}}
    targets = {f"{run.config.dataset} {s}": frames[s] for s in ("train", "validation")}
    targets[f"{run.config.dataset} test"] = run_frames(run, "test")
    for dataset in datasets:
        trajectory_of(dataset)
        targets[f"{dataset} test"] = run_frames(run, "test", dataset)
    read_outs = {"ridge": lambda x, y: ridge(x, y, strength)}
    if neighbours > 0:
        read_outs[f"nearest_{neighbours}"] = lambda x, y: nearest(x, y, neighbours)
    fits = {name: {s: probe(frames[s], targets, trajectory, fn) for s in fit_subsets} for name, fn in read_outs.items()}
    return {"run": os.path.abspath(workdir), "strength": strength, "neighbours": neighbours, "fits": fits}


def markdown(evaluations: dict[str, list[dict]], probes: dict | None = None) -> str:
    """Tables of :func:`evaluation_lanes` (label -> rows) and of :func:`probe_run`'s result."""
    lines = ["| evaluation | walk | frames | true lane | predicted lane | median error | median sigmas |",
             "|---|---|---|---|---|---|---|"]
    for label, rows in evaluations.items():
        for r in rows:
            sigmas = ", ".join(f"{k[len('median_'):-len('_position_sigma_m')]} {v:.2f} m"
                               for k, v in r.items() if k.endswith("_position_sigma_m"))
            lines.append(f"| {label} | {r['walk']} | {r['frames']} | {r['true_lane']:.2f} | {r['predicted_lane']:.2f} "
                         f"| {r['median_error_m']:.2f} m | {sigmas} |")
    if probes:
        lines += ["", f"Read-outs of the lane from {probes['run']} (ridge {probes['strength']:g}; nearest: the mean "
                  "of the k nearest fitted frames): predicted lane by true lane (median over each lane's walks)", "",
                  "| read-out, fitted on | applied to | lanes: true -> read out | median planar error (of walk medians) |",
                  "|---|---|---|---|"]
        for read_out, subset, targets in ((r, s, t) for r, fits in probes["fits"].items() for s, t in fits.items()):
            for label, rows in targets.items():
                lanes: dict[float, list[float]] = {}
                for r in rows:
                    lanes.setdefault(round(r["true_lane"], 2), []).append(r["predicted_lane"])
                text = ", ".join(f"{k:.2f} -> {np.median(v):.2f}" for k, v in sorted(lanes.items()))
                error = np.median([r["median_error_m"] for r in rows])
                lines.append(f"| {read_out}, {subset} | {label} | {text} | {error:.2f} m |")
    return "\n".join(lines)
