"""An evaluation's uncertainty entries against scipy and direct computations on hand-made frames, and the
columns ``localize`` writes."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import scipy.stats

from experiments.inference import pose_files
from experiments.evaluation import uncertainty_metrics


def _frames(n=200, seed=0):
    rng = np.random.default_rng(seed)
    sigma = rng.uniform(0.1, 2.0, n)
    errors = {"position_error_m": np.abs(rng.normal(0.0, sigma)) + 0.01,
              "rotation_error_deg": np.abs(rng.normal(0.0, 3 * sigma))}
    return {"position_sigma_m": sigma, "rotation_sigma_deg": 3 * sigma[::-1]}, errors


def test_entry_matches_scipy_and_direct_medians():
    sigmas, errors = _frames()
    entry = uncertainty_metrics.entry("ensemble", sigmas, errors)
    assert entry["spearman_position"] == pytest.approx(
        scipy.stats.spearmanr(sigmas["position_sigma_m"], errors["position_error_m"]).statistic, abs=1e-12)
    order = np.argsort(sigmas["position_sigma_m"])
    assert entry["rejection_position_m"]["50"] == pytest.approx(np.median(errors["position_error_m"][order[:100]]))
    assert entry["rejection_position_m_oracle"]["10"] == pytest.approx(
        np.median(np.sort(errors["position_error_m"])[:20]))
    assert entry["rejection_position_m"]["100"] == pytest.approx(np.median(errors["position_error_m"]))
    area = entry["rejection_area_position_m"]
    assert area["oracle"] <= area["uncertainty"] < area["random"]  # an informative sigma beats chance
    assert "calibration" not in entry and entry["num_nonfinite"] == 0


def test_the_learned_entry_adds_calibration_and_reliability():
    sigmas, errors = _frames()
    entry = uncertainty_metrics.entry("learned", sigmas, errors)
    assert set(entry["calibration"]) >= {"position_within_68", "position_within_95", "expected_within_68"}
    assert len(entry["reliability_position_m"]["predicted_rms"]) == 10


def test_non_finite_frames_are_counted_not_silently_dropped():
    sigmas, errors = _frames(n=50)
    errors["position_error_m"][3] = np.nan
    entry = uncertainty_metrics.entry("tta", sigmas, errors)
    assert (entry["num_frames"], entry["num_nonfinite"]) == (49, 1)
    with pytest.raises(ValueError, match="unknown uncertainty estimators"):
        uncertainty_metrics.report({"dropout": sigmas}, errors)


def test_columns_are_named_after_the_estimator():
    sigmas, _ = _frames(n=4)
    assert list(uncertainty_metrics.columns({"tta": sigmas})) == ["tta_position_sigma_m", "tta_rotation_sigma_deg"]


def test_poses_csv_has_the_sigma_and_untrusted_columns(tmp_path):
    sigmas = {"position_sigma_m": np.array([0.5, 3.0]), "rotation_sigma_deg": np.array([1.0, 1.0])}
    marks = pose_files.untrusted(sigmas, max_position=1.0, max_rotation=None)
    np.testing.assert_array_equal(marks, [False, True])
    np.testing.assert_array_equal(pose_files.untrusted(sigmas, None, 0.5), [True, True])
    path = str(tmp_path / "p.csv")
    pose_files.write_poses(path, ["a.jpg", "b.jpg"], np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)),
                           sigmas=sigmas, untrusted=marks)
    with open(path) as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["image_path", "x", "y", "z", "qw", "qx", "qy", "qz", "position_sigma_m",
                             "rotation_sigma_deg", "untrusted"]
    assert [r["untrusted"] for r in rows] == ["0", "1"] and rows[1]["position_sigma_m"] == "3"
