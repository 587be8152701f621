"""Report files (CSV, JSON, Markdown row), figures and the mean-pose baseline's constant prediction."""

from __future__ import annotations

import pytest

import csv
import json

import numpy as np
from scipy.spatial.transform import Rotation

from experiments.evaluation import plots
from experiments.evaluation import baselines
from experiments.evaluation import reporting


def test_mean_pose_recovers_the_mean_rotation_whatever_the_quaternion_signs():
    rng = np.random.default_rng(0)
    centre = Rotation.from_euler("xyz", [10, -20, 35], degrees=True)
    noise = Rotation.from_rotvec(rng.normal(scale=0.05, size=(200, 3)))
    xyzw = (centre * noise).as_quat()
    wxyz = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    wxyz[::2] *= -1  # q and -q are the same rotation
    t = rng.normal(loc=[1.0, 2.0, 3.0], size=(200, 3))
    mean_t, mean_q = baselines.mean_pose(t, wxyz)
    np.testing.assert_allclose(mean_t, t.mean(0))
    est = Rotation.from_quat(np.r_[mean_q[1:], mean_q[0]])
    assert np.degrees((est.inv() * centre).magnitude()) < 1.0
    assert mean_q[0] >= 0


def test_predictions_csv_has_one_row_per_frame_with_both_error_kinds(tmp_path):
    n = 5
    rng = np.random.default_rng(1)
    errors = {"position_error_m": rng.random(n), "rotation_error_deg": rng.random(n),
              "paper_position_error_m": rng.random(n), "paper_rotation_error_deg": rng.random(n)}
    path = reporting.write_predictions(
        str(tmp_path), [f"seq1/frame{i:05d}.png" for i in range(n)], rng.random((n, 3)), rng.random((n, 4)),
        rng.random((n, 3)), rng.random((n, 4)), rng.random((n, 8)), errors)
    with open(path) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == n
    assert rows[2]["image_path"] == "seq1/frame00002.png"
    assert {"gt_x", "pred_qz", "motor_e1234", "paper_rotation_error_deg"} <= set(rows[0])
    np.testing.assert_allclose(float(rows[3]["position_error_m"]), errors["position_error_m"][3], rtol=1e-5)


def test_table_row_names_both_metrics_and_the_papers_number(tmp_path):
    summary = {"median_position_m": 1.234, "median_rotation_deg": 2.5}
    results = {"standard": summary, "paper": summary, "mean_pose_baseline": summary}
    text = reporting.table1_row("King's College", "cambridge_landmarks/kings_college", results)
    header, _, row = text.strip().splitlines()
    assert "standard" in header and "paper-compatible" in header
    assert row.startswith("| King's College | 1.23 m, 2.50°") and "1.36 m, 1.85°" in row
    assert row.endswith("| n/a |"), "no point-cloud error without points"
    path = reporting.write_results(str(tmp_path), {"x": np.float32(1.5), "n": np.int64(3)})
    assert json.load(open(path)) == {"x": 1.5, "n": 3}


def test_table_row_gives_the_point_cloud_median_in_square_metres_and_its_rms():
    summary = {"median_position_m": 1.0, "median_rotation_deg": 2.0}
    results = {"standard": summary, "paper": summary, "mean_pose_baseline": summary,
               "point_cloud": {"median_m2": 0.1234, "median_rms_m": 0.3512}}
    header, _, row = reporting.table1_row("Shop", "cambridge_landmarks/shop_facade", results).strip().splitlines()
    assert "Point-cloud error, median (m², RMS m)" in header and header.count("|") == row.count("|")
    assert row.endswith("| 0.123 m², 0.351 m |")


@pytest.mark.slow
def test_figures_are_written(tmp_path):
    rng = np.random.default_rng(2)
    gt = rng.normal(size=(30, 3)) * [10, 5, 0.5]
    rotor = rng.normal(size=(30, 8))
    paths = plots.write_all(str(tmp_path), "t", gt, gt + 0.1, rotor, rotor + 0.01, rng.random(30), rng.random(30))
    assert len(paths) == 5
    for p in paths:
        with open(p, "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n"
