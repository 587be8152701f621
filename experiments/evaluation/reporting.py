"""Evaluation outputs: ``results.json``, ``predictions.csv`` and a Markdown row of the paper's Table 1.

Two kinds of error are always reported side by side (see README, "Metrics"):

* ``standard``: the field's usual per-frame errors, ``||t^ - t||_2`` in metres and the geodesic angle
  ``2 arccos |<q^, q>|`` in degrees, summarised over the test frames;
* ``paper``: the authors' notebook's computation (mean over axes of ``|t^ - t|``, ``arccos <R R^~>_0``,
  i.e. half the geodesic angle), only for comparison with the paper's Table 1;
* ``point_cloud`` (datasets with observed points): the paper's point-cloud error per frame (m^2,
  ``experiments.evaluation.point_cloud``), its median and mean, in ``results.json``, the CSV and the table row.
"""

from __future__ import annotations

import csv
import json
import os
from typing import Mapping, Sequence

import numpy as np

import cga

# The paper's Table 1, CGA-PoseNet column: median position (m) and rotation (deg), keyed by TFDS name.
PAPER_TABLE1 = {
    "cambridge_landmarks/great_court": (3.77, 4.27),
    "cambridge_landmarks/kings_college": (1.36, 1.85),
    "cambridge_landmarks/old_hospital": (2.52, 2.90),
    "cambridge_landmarks/st_marys_church": (2.12, 2.97),
    "cambridge_landmarks/shop_facade": (0.74, 5.84),
    "cambridge_landmarks/street": (19.6, 19.9),
    "seven_scenes/chess": (0.26, 6.34),
    "seven_scenes/pumpkin": (0.22, 5.18),
    "seven_scenes/fire": (0.28, 10.3),
    "seven_scenes/heads": (0.17, 7.98),
    "seven_scenes/office": (0.26, 7.23),
    "seven_scenes/redkitchen": (0.55, 16.7),
    "seven_scenes/stairs": (0.17, 12.0),
}

RESULTS_FILE = "results.json"
PREDICTIONS_FILE = "predictions.csv"
TABLE_FILE = "table1_row.md"


def _jsonable(x):
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return x


def write_results(out_dir: str, results: Mapping) -> str:
    """Writes ``results.json`` (numpy scalars converted) and returns its path."""
    path = os.path.join(out_dir, RESULTS_FILE)
    with open(path, "w") as f:
        json.dump(_jsonable(results), f, indent=2)
    return path


def write_predictions(
    out_dir: str,
    image_path: Sequence[str],
    gt_position: np.ndarray,
    gt_orientation: np.ndarray,
    pred_position: np.ndarray,
    pred_orientation: np.ndarray,
    pred_motor: np.ndarray,
    errors: Mapping[str, np.ndarray],
) -> str:
    """Writes one row per test frame; returns the path.

    Columns: ``image_path``; ground truth ``gt_x gt_y gt_z`` (world, m) and ``gt_qw gt_qx gt_qy gt_qz``
    (camera-to-world); predictions ``pred_*`` likewise (position decoded to world metres); the raw
    network motor ``motor_<blade>`` (8, motor order, in the training's target space; NaN for heads
    without a motor); then one column per entry of ``errors`` (per-frame arrays (N,)).
    """
    path = os.path.join(out_dir, PREDICTIONS_FILE)
    n = len(image_path)
    names = ["x", "y", "z"]
    qnames = ["qw", "qx", "qy", "qz"]
    header = (
        ["image_path"]
        + [f"gt_{a}" for a in names + qnames]
        + [f"pred_{a}" for a in names + qnames]
        + [f"motor_{b}" for b in cga.MOTOR_BLADE_NAMES]
        + list(errors)
    )
    columns = [gt_position, gt_orientation, pred_position, pred_orientation, pred_motor] + [
        np.asarray(v).reshape(n, 1) for v in errors.values()
    ]
    table = np.concatenate([np.asarray(c, np.float64).reshape(n, -1) for c in columns], axis=1)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for p, row in zip(image_path, table):
            w.writerow([p] + [f"{v:.6g}" for v in row])
    return path


def table1_row(title: str, dataset: str, results: Mapping) -> str:
    """A Markdown header + row in the format of the paper's Table 1 (median position m, rotation deg).

    Columns: our standard metric, our paper-compatible metric, the paper's published number (when the
    dataset is one of its 13 scenes), the mean-pose baseline (standard metric) and the median of the
    paper's point-cloud error (``results["point_cloud"]``: m^2, with the median per-frame RMS in m; "n/a"
    without it, e.g. for a dataset without observed points).
    """

    def cell(d):
        return f"{d['median_position_m']:.2f} m, {d['median_rotation_deg']:.2f}°"

    paper = PAPER_TABLE1.get(dataset)
    published = f"{paper[0]:.2f} m, {paper[1]:.2f}°" if paper else "n/a"
    cloud = results.get("point_cloud") or {}
    points = (f"{cloud['median_m2']:.3g} m², {cloud['median_rms_m']:.3g} m" if cloud.get("median_m2") is not None
              else "n/a")
    header = (
        "| Scene | CGA-PoseNet, standard (L2 m, geodesic °) | CGA-PoseNet, paper-compatible "
        "(mean-axis m, half-angle °) | Paper Table 1 (paper's metric) | Mean-pose baseline, standard "
        "| Point-cloud error, median (m², RMS m) |\n"
        "|---|---|---|---|---|---|\n"
    )
    row = (
        f"| {title} | {cell(results['standard'])} | {cell(results['paper'])} | {published} "
        f"| {cell(results['mean_pose_baseline'])} | {points} |\n"
    )
    return header + row


def write_table_row(out_dir: str, text: str) -> str:
    """Writes the Markdown table row file and returns its path."""
    path = os.path.join(out_dir, TABLE_FILE)
    with open(path, "w") as f:
        f.write(text)
    return path
