"""Every prediction with an uncertainty (issue 26), end to end on the tiny scene: the learned variance,
test-time views and ensembles through ``load_run``, ``localize`` (API and CLI), ``evaluate`` and the export."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

import cga
import tiny_pose_scene
from conftest import REPO, copy_run, subprocess_env
from datasets import sources
from experiments.evaluation import pipeline
from experiments.inference import exporter
from experiments.inference import estimate
from experiments.inference import run as run_lib
from experiments.evaluation import uncertainty_metrics
from posenet import uncertainty

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("tiny_scene")]


@pytest.fixture(scope="module")
def learned(stored_runs):
    """A 12-step tiny run whose head also predicts a motor variance (stored: tests/fixtures/predictions)."""
    return str(stored_runs / "learned")


@pytest.fixture(scope="module")
def pair(stored_runs):
    """Two 12-step tiny runs of one config, seeds 0 and 1: an ensemble (stored)."""
    return str(stored_runs / "a"), str(stored_runs / "b")


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    root = tmp_path_factory.mktemp("photos")
    for k in range(5):
        image, _, _ = tiny_pose_scene.frame(k, 0.0625)
        (root / f"frame{k:05d}.png").write_bytes(sources.png_bytes(image))
    return [str(root / f"frame{k:05d}.png") for k in range(5)]


def test_the_default_call_is_unchanged_and_asking_without_an_estimator_is_refused(uninterrupted, photos):
    run = run_lib.load_run(uninterrupted, batch_size=8)
    assert run.estimator(1) is None and len(run.localize(photos)) == 2
    with pytest.raises(ValueError, match="no uncertainty estimator is on"):
        run.localize(photos, uncertainty=True)
    with pytest.raises(ValueError, match="sequence_smoothing"):
        run.localize(photos, tta=3, sequence_smoothing=3, uncertainty=True)


def test_test_time_views_give_their_spread_about_the_mean(uninterrupted, photos):
    run = run_lib.load_run(uninterrupted, batch_size=8)
    views = np.stack([run.predict(run.prepare(photos, v))["motor"] for v in range(3)])
    mean, position_sigma, rotation_sigma = uncertainty.ensemble_pose(views, run.lam)
    positions, quaternions, sigmas = run.localize(photos, tta=3, uncertainty=True)
    assert set(sigmas) == set(estimate.SIGMAS) and sigmas["position_sigma_m"].shape == (5,)
    np.testing.assert_allclose(sigmas["position_sigma_m"], np.asarray(position_sigma) * run.normalization.scale,
                               rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(sigmas["rotation_sigma_deg"], rotation_sigma, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(positions, run.pose(np.asarray(mean))[0], atol=1e-5)
    np.testing.assert_array_equal(run.localize(photos, tta=3)[0], positions)  # the poses do not change


def test_the_learned_variance_is_propagated_to_metres_and_degrees(learned, photos):
    run = run_lib.load_run(learned, batch_size=8)
    assert run.estimator(1) == "learned" and run.estimator(3) == "tta"
    out = run.predict(run.prepare(photos))
    assert out["log_variance"].shape == (5, 8)
    positions, _, sigmas = run.localize(photos, uncertainty=True)
    np.testing.assert_array_equal(positions, out["position"])
    expected = uncertainty.predicted_error_quantiles(out["motor"], out["log_variance"], run.lam, levels=())
    metres = np.asarray(expected["position_sigma"]) * run.normalization.scale  # target-space units -> metres
    np.testing.assert_allclose(sigmas["position_sigma_m"], metres, rtol=1e-5)
    assert np.all(np.isfinite(sigmas["rotation_sigma_deg"])) and np.all(sigmas["rotation_sigma_deg"] > 0)


def test_an_ensemble_is_the_mean_of_its_members_and_their_spread(pair, photos, tmp_path):
    first, second = (run_lib.load_run(w, batch_size=8) for w in pair)
    ensemble = run_lib.load_run(list(pair), batch_size=8)
    assert ensemble.estimator() == "ensemble" and ensemble.workdir == [first.workdir, second.workdir]
    motors = np.stack([first.motors(photos), second.motors(photos)])
    mean = np.asarray(cga.mean(motors, axis=0).coeffs)
    positions, quaternions, sigmas = ensemble.localize(photos, uncertainty=True)
    np.testing.assert_allclose(positions, first.pose(mean)[0], atol=1e-5)
    t = np.stack([first.pose(m)[0] for m in motors])
    rms = np.sqrt(np.mean(np.sum((t - positions) ** 2, axis=-1), axis=0))  # members about the mean, metres
    np.testing.assert_allclose(sigmas["position_sigma_m"], rms, rtol=1e-3, atol=1e-6)
    twins = run_lib.load_run([pair[0], copy_run(pair[0], tmp_path / "twin")], batch_size=8)
    # identical members: no spread but float32 rounding of the mean motor (1.5e-6 m here, on 2026-12-23's main too)
    np.testing.assert_allclose(twins.localize(photos, uncertainty=True)[2]["position_sigma_m"], 0.0, atol=1e-5)


def test_ensemble_members_of_other_configs_are_refused_by_name(uninterrupted, tiny_env, tmp_path):
    other = copy_run(uninterrupted, tmp_path / "other_lam")
    with open(os.path.join(other, "config.json")) as f:
        config = json.load(f)
    config["lam"] = 3.0
    with open(os.path.join(other, "config.json"), "w") as f:
        json.dump(config, f)
    with pytest.raises(ValueError, match=r"ensemble member .*other_lam: config.lam = 3.0"):
        run_lib.load_run([uninterrupted, other])


def _localize(args, tmp_path):
    out = str(tmp_path / "poses.csv")
    proc = subprocess.run([sys.executable, "-m", "experiments.localize", *args, f"--out={out}"], cwd=REPO,
                          env=subprocess_env(), capture_output=True, text=True, timeout=300)
    return proc, out


def test_localize_writes_the_sigma_columns_and_marks_untrusted_poses(uninterrupted, pair, photos, tmp_path):
    images = f"--images={os.path.dirname(photos[0])}"
    proc, out = _localize([f"--workdir={pair[0]}", f"--workdir={pair[1]}", images,
                           "--max_position_sigma=0"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with open(out) as f:
        rows = list(csv.DictReader(f))
    bounds = ["position_bound_68_m", "position_bound_95_m", "rotation_bound_68_deg", "rotation_bound_95_deg"]
    assert list(rows[0])[-7:] == ["position_sigma_m", "rotation_sigma_deg", *bounds, "untrusted"] and len(rows) == 5
    assert all(r["untrusted"] == ("1" if float(r["position_sigma_m"]) > 0 else "0") for r in rows)
    # The bounds: the ensemble's calibration, fitted on the validation split and stored with the first run.
    stored = json.load(open(os.path.join(pair[0], "calibration.json")))
    (key, fitted), = [(k, v) for k, v in stored["entries"].items() if k.startswith("ensemble[")]
    for r in rows:
        assert float(r["position_bound_68_m"]) == pytest.approx(fitted["scales"]["position_68"] * float(r["position_sigma_m"]),
                                                                rel=1e-6, abs=1e-9)
    assert "uncertainty: ensemble" in proc.stdout and "marked untrusted" in proc.stdout
    proc, out = _localize([f"--workdir={uninterrupted}", images], tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with open(out) as f:
        assert next(csv.reader(f)) == ["image_path", "x", "y", "z", "qw", "qx", "qy", "qz"]
    proc, _ = _localize([f"--workdir={uninterrupted}", images, "--max_rotation_sigma=5"], tmp_path)
    assert proc.returncode != 0 and "need an uncertainty estimator" in proc.stderr


def test_evaluate_reports_every_estimator_it_has(learned, pair, tmp_path):
    results = pipeline.evaluate(learned, output_dir=str(tmp_path / "learned"), tta=3)
    assert set(results["uncertainty"]) == {"learned", "tta"}
    entry = results["uncertainty"]["learned"]
    for key in ("spearman_position", "spearman_rotation", "rejection_position_m", "rejection_rotation_deg",
                "rejection_area_position_m", "calibration", "reliability_position_m"):
        assert key in entry, key
    assert set(entry["rejection_position_m"]) == {"100", "75", "50", "25", "10"}
    assert "calibration" not in results["uncertainty"]["tta"]
    with open(tmp_path / "learned" / "predictions.csv") as f:
        header = next(csv.reader(f))
    assert {"learned_position_sigma_m", "tta_rotation_sigma_deg"} <= set(header)
    figures = tmp_path / "learned" / pipeline.FIGURES_DIR
    assert (figures / uncertainty_metrics.REJECTION_FIGURE).is_file()
    assert (figures / uncertainty_metrics.RELIABILITY_FIGURE).is_file()
    with pytest.raises(ValueError, match="needs output_dir"):
        pipeline.evaluate(list(pair))
    both = pipeline.evaluate(list(pair), output_dir=str(tmp_path / "ensemble"))
    assert set(both["uncertainty"]) == {"ensemble"} and len(both["ensemble"]) == 2
    assert both["num_test_frames"] == results["num_test_frames"]


def test_the_export_carries_the_learned_variance(learned, tmp_path):
    run = run_lib.load_run(learned, batch_size=8)
    path = str(tmp_path / "model.jaxexport")
    exporter.write_export(run, path)
    with open(exporter.metadata_path(path)) as f:
        described = json.load(f)
    assert set(exporter.SIGMA_OUTPUTS) <= set(described["outputs"])
    exported = jax.export.deserialize(bytearray(open(path, "rb").read()))
    images = run.prepare([np.zeros((40, 60, 3), np.uint8) + 90, np.zeros((40, 60, 3), np.uint8) + 30])
    out = exported.call(images)
    _, _, sigmas = run.localize([np.zeros((40, 60, 3), np.uint8) + 90, np.zeros((40, 60, 3), np.uint8) + 30],
                                uncertainty=True)
    np.testing.assert_allclose(np.asarray(out["position_sigma_m"]), sigmas["position_sigma_m"], rtol=1e-4)
    np.testing.assert_allclose(np.asarray(out["rotation_sigma_deg"]), sigmas["rotation_sigma_deg"], rtol=1e-4)

