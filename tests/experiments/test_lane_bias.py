"""Where a regressor puts each walk across the lane band (``experiments.studies.uncertainty.lanes`` and
``python -m experiments.lane_bias``), on evaluations written with known true and predicted lanes, and the
linear read-out on features that carry the lane and on features that do not. The read-out of a trained
run's features is tested in test_refinement.py, on its trained courtyard run."""

from __future__ import annotations

import csv
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from datasets.synthetic_scene import trajectories
from experiments.studies.uncertainty import lanes

ROOT = pathlib.Path(__file__).resolve().parents[2]
COURTYARD = trajectories.COURTYARD


def _on_lane(fraction, theta: np.ndarray) -> np.ndarray:
    """``(N, 2)`` world points of the courtyard's lane ``fraction`` (without wobble) at angles ``theta (N,)``."""
    a = np.asarray(COURTYARD.inner) + np.asarray(fraction)[..., None] * (np.asarray(COURTYARD.outer) -
                                                                         np.asarray(COURTYARD.inner))
    e = 2.0 / COURTYARD.exponent
    unit = np.stack([np.sign(np.cos(theta)) * np.abs(np.cos(theta)) ** e,
                     np.sign(np.sin(theta)) * np.abs(np.sin(theta)) ** e], axis=-1)
    return unit * a


WALKS = {"test_00": (1 / 6, 0.45), "test_01": (0.5, 0.5), "test_02": (5 / 6, 0.55)}  # true lane, predicted lane


def _evaluation(folder: pathlib.Path, dataset: str = "synthetic_scene/courtyard") -> str:
    """An evaluation folder: each walk of :data:`WALKS` on its true lane, predicted on its predicted lane,
    an ensemble sigma of 0.1 m times the walk's number."""
    rows = []
    for w, (walk, (true, predicted)) in enumerate(WALKS.items()):
        theta = np.linspace(0.0, 2.0 * np.pi, 40, endpoint=False)
        gt, pred = _on_lane(true, theta), _on_lane(predicted, theta + 0.01)
        for i in range(len(theta)):
            rows.append({"image_path": f"{walk}/frame{i:05d}.png", "gt_x": gt[i, 0], "gt_y": gt[i, 1],
                         "pred_x": pred[i, 0], "pred_y": pred[i, 1], "position_error_m": float(i),
                         "ensemble_position_sigma_m": 0.1 * (w + 1), "ensemble_position_bound_68_m": 1.0})
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "predictions.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    (folder / "results.json").write_text(json.dumps({"dataset": dataset}))
    return str(folder)


def test_each_walk_reads_its_true_and_predicted_lane(tmp_path):
    rows = lanes.evaluation_lanes(_evaluation(tmp_path), "synthetic_scene/courtyard")
    assert [r["walk"] for r in rows] == list(WALKS) and all(r["frames"] == 40 for r in rows)
    for r, (true, predicted) in zip(rows, WALKS.values()):
        assert r["true_lane"] == pytest.approx(true, abs=1e-9)
        assert r["predicted_lane"] == pytest.approx(predicted, abs=1e-9)
        assert r["median_error_m"] == pytest.approx(19.5)  # the median of the error column, not a recomputed one
    assert [r["median_ensemble_position_sigma_m"] for r in rows] == pytest.approx([0.1, 0.2, 0.3])


def test_lanes_are_refused_for_a_dataset_without_them():
    assert lanes.trajectory_of("synthetic_scene/courtyard_many_walks") is COURTYARD
    for dataset in ("cambridge_landmarks/kings_college", "synthetic_scene/nowhere"):
        with pytest.raises(ValueError, match=f"lane dataset .*got '{dataset}'"):
            lanes.trajectory_of(dataset)


def _frames(lane_values, rng, informative: bool) -> lanes.Frames:
    """Frames on ``lane_values`` (one walk each, 60 frames): features ``[x, y, noise (30)]`` when
    ``informative``, else noise alone."""
    walks, xy = [], []
    for k, f in enumerate(lane_values):
        theta = rng.uniform(0.0, 2.0 * np.pi, 60)
        xy.append(_on_lane(np.full(60, f), theta))
        walks += [f"walk_{k:02d}"] * 60
    xy = np.concatenate(xy)
    noise = rng.normal(size=(len(xy), 30))
    features = np.concatenate([xy, noise], axis=1) if informative else noise
    return lanes.Frames(features, xy, np.array(walks, object))


@pytest.mark.parametrize("informative", [True, False])
def test_the_ridge_read_out_resolves_the_lane_only_where_the_features_carry_it(informative):
    rng = np.random.default_rng(0)
    fit = _frames([k / 9 for k in range(10)], rng, informative)
    test = _frames([1 / 6, 5 / 6], rng, informative)
    rows = lanes.probe(fit, {"test": test}, COURTYARD, lambda x, y: lanes.ridge(x, y, 1.0))["test"]
    read_out = [r["predicted_lane"] for r in rows]
    if informative:  # a linear map of (x, y) back to (x, y): the lanes come back
        assert read_out == pytest.approx([1 / 6, 5 / 6], abs=0.05)
    else:  # nothing to read: every walk is put at the training positions' mean, the centre
        assert max(read_out) < 0.0 and abs(read_out[0] - read_out[1]) < 0.3


def test_the_nearest_read_out_averages_the_positions_of_the_most_similar_frames():
    features = np.array([[1.0, 0.0], [0.9, 0.1], [0.0, 1.0]])
    xy = np.array([[10.0, 0.0], [12.0, 0.0], [0.0, 9.0]])
    np.testing.assert_allclose(lanes.nearest(features, xy, 2)(np.array([[2.0, 0.1], [0.1, 3.0]])),
                               [[11.0, 0.0], [6.0, 4.5]])  # cosine, not distance: the length does not count


def test_the_command_writes_every_walk_and_refuses_other_datasets(tmp_path):
    good = _evaluation(tmp_path / "good")
    out = tmp_path / "lanes.json"
    done = subprocess.run([sys.executable, "-m", "experiments.lane_bias", f"--eval=three={good}", f"--out={out}"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    written = json.loads(out.read_text())
    assert [r["walk"] for r in written["evaluations"]["three"]] == list(WALKS) and "probe" not in written
    assert "| three | test_00 | 40 | 0.17 | 0.45 |" in done.stdout
    other = _evaluation(tmp_path / "other", dataset="seven_scenes/chess")
    refused = subprocess.run([sys.executable, "-m", "experiments.lane_bias", f"--eval=three={good}",
                              f"--eval=chess={other}", f"--out={tmp_path / 'refused.json'}"],
                             cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert refused.returncode != 0 and f"--eval=chess={other}" in refused.stderr and "seven_scenes/chess" in refused.stderr
    assert not (tmp_path / "refused.json").exists()  # refused before anything is written
    no_run = subprocess.run([sys.executable, "-m", "experiments.lane_bias", f"--run={tmp_path / 'nowhere'}",
                             f"--out={tmp_path / 'refused.json'}"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert no_run.returncode != 0 and "not a run directory" in no_run.stderr and not (tmp_path / "refused.json").exists()
