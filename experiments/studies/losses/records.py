"""The loss study's records: what a finished run leaves in the results directory, read and checked.

``results_dir/<scene>/<method>/<run>`` holds ``study_run.json`` (:data:`RUN_FILE`: settings, times,
validation and test medians), ``validation_curve.jsonl``, ``validation_errors.csv`` and, for final runs,
``test_errors.csv`` (per-frame errors of the regression, retrieval and the oracle); a scene folder holds
``lambda.json``, ``beta.json`` and ``block_length.json``. :func:`check_record` refuses a record made with
other settings or budget than the study asks for; :func:`walk_series` gives an errors file's walks.
"""

from __future__ import annotations

import csv
import json
import os

import numpy as np

RUN_FILE = "study_run.json"
ERRORS_FILE = "test_errors.csv"
VALIDATION_ERRORS_FILE = "validation_errors.csv"
LAMBDA_FILE = "lambda.json"
BETA_FILE = "beta.json"
BLOCK_LENGTH_FILE = "block_length.json"


def read_json(path: str) -> dict:
    with open(path) as f:
        return json.load(f)


def write_json(path: str, value: dict) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path + ".tmp", "w") as f:
        json.dump(value, f, indent=2)
    os.replace(path + ".tmp", path)


def medians(results: dict) -> dict:
    s, b = results["standard"], results["mean_pose_baseline"]
    return {"median_position_m": s["median_position_m"], "median_rotation_deg": s["median_rotation_deg"],
            "mean_pose": {"median_position_m": b["median_position_m"], "median_rotation_deg": b["median_rotation_deg"]},
            "num_frames": results["num_test_frames"]}


def budget(config) -> dict:
    return {"steps": int(config.num_train_steps), "decay_steps": int(config.optimizer.decay_steps),
            "floor_rate": float(config.optimizer.floor_rate), "lam": float(config.lam)}


def plain(settings: dict) -> dict:
    """Settings with numbers as floats (a record's JSON may hold 1 where the grid says 1.0)."""
    return {k: float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v for k, v in settings.items()}


def check_record(record: dict, config, where: str, settings: dict | None = None,
                 start_steps: int | None = None, init_from: str | None = None) -> None:
    """Raises when a finished run's record was made with another budget, schedule, lam or trial settings
    than ``config`` and ``settings``, or (a fine-tune) from a start of other than ``start_steps`` steps or
    other than the run ``init_from`` (``<scene>/<method>/<run>``) (a study config changed after the run): its
    results must not be mixed into this study. ``beta`` is compared where the record has it (records
    before 2026-12-22 do not)."""
    expected = budget(config)
    if "beta" in record:
        expected["beta"] = float(config.beta)
    if settings is not None:
        expected["settings"] = plain(settings)
    if start_steps is not None:
        expected["start_steps"] = int(start_steps)
    if init_from is not None:
        expected["init_from"] = init_from
    found = {key: record.get(key) for key in expected}
    if isinstance(found.get("settings"), dict):
        found["settings"] = plain(found["settings"])
    if found != expected:
        raise ValueError(f"study: {where}/{RUN_FILE} was made with {found}, but the study now asks for {expected}: "
                         "delete that directory (and the run's workdir) to rerun it, or restore the old config")


def read_record(results_dir: str, scene: str, method: str, name: str) -> dict | None:
    """The ``study_run.json`` of ``results_dir/<scene>/<method>/<name>``, or None when it has not finished."""
    path = os.path.join(results_dir, scene, method, name, RUN_FILE)
    return read_json(path) if os.path.exists(path) else None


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
