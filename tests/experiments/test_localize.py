"""Using a trained run: the Python API, ``experiments.localize``, test-time views, the sequence smoother,
and clear errors for bad input (tiny scene)."""

from __future__ import annotations

import csv
import json
import logging
import os
import subprocess
import sys

import numpy as np
import pytest

import tiny_pose_scene
from conftest import REPO, copy_run, subprocess_env
from datasets import labels, sources, streams, targets
from experiments.evaluation import pipeline
from experiments.inference import run as run_lib
from experiments.inference import pose_files
from experiments.core import rundir

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("tiny_scene")]  # uses the trained tiny run


@pytest.fixture(scope="module")
def run(uninterrupted):
    return run_lib.load_run(uninterrupted, checkpoint="best", batch_size=8)


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    """``seq1/frame0000k.png`` (k = 0..4) written as a user would have them: the tiny scene's test frames."""
    root = tmp_path_factory.mktemp("photos")
    (root / "seq1").mkdir()
    for k in range(5):
        image, _, _ = tiny_pose_scene.frame(k, 0.0625)
        (root / "seq1" / f"frame{k:05d}.png").write_bytes(sources.png_bytes(image))
    return root


def test_predictions_on_evaluation_inputs_are_the_evaluation_reports(run, uninterrupted, tmp_path):
    out = str(tmp_path / "eval")
    pipeline.evaluate(uninterrupted, checkpoint="best", output_dir=out)
    with open(os.path.join(out, "predictions.csv")) as f:
        reported = {r["image_path"]: r for r in csv.DictReader(f)}
    batch = next(iter(streams.make_eval_dataset(run.config, "test", run.normalization, num_workers=0)[0]))
    real = batch["mask"] > 0
    predicted = run.predict(batch["image"][real])
    for path, position, quaternion in zip(batch["image_path"][real], predicted["position"], predicted["quaternion"]):
        row = reported[path]
        np.testing.assert_allclose(position, [float(row[f"pred_{a}"]) for a in "xyz"], rtol=2e-5, atol=1e-5)
        np.testing.assert_allclose(quaternion, [float(row[f"pred_q{a}"]) for a in "wxyz"], rtol=2e-5, atol=1e-5)


def test_localize_takes_paths_bytes_and_arrays_of_any_size_and_kind(run, photos):
    path = str(photos / "seq1" / "frame00001.png")
    image, _, _ = tiny_pose_scene.frame(1, 0.0625)
    from_path, from_bytes, from_array = (run.localize([x]) for x in (path, open(path, "rb").read(), image))
    for other in (from_bytes, from_array):
        np.testing.assert_array_equal(other[0], from_path[0])
        np.testing.assert_array_equal(other[1], from_path[1])
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 256, (300, 170), dtype=np.uint8), rng.integers(0, 256, (90, 400, 3), dtype=np.uint8),
              rng.integers(0, 256, (1080, 1920, 4), dtype=np.uint8)]
    positions, quaternions = run.localize(images)
    assert positions.shape == (3, 3) and quaternions.shape == (3, 4) and run.motors(images).shape == (3, 8)
    assert np.all(np.isfinite(positions)) and np.allclose(np.linalg.norm(quaternions, axis=-1), 1.0)
    assert np.all(quaternions[:, 0] >= 0) and run.lam == 10.0 and run.config.dataset == "tiny_pose_scene"
    with pytest.raises(ValueError, match=r"image array: expected uint8 \(H, W\), \(H, W, 3\) or \(H, W, 4\), "
                                         r"got float32 \(8, 8, 3\)"):
        run.localize([np.zeros((8, 8, 3), np.float32)])


def test_load_run_kernels_are_a_choice_of_speed_not_of_values(run, uninterrupted, photos):
    images = [str(photos / "seq1" / f"frame{k:05d}.png") for k in range(3)]
    assert run.convolutions == "auto"
    other = run_lib.load_run(uninterrupted, checkpoint="best", batch_size=8, convolutions="matmul")
    np.testing.assert_allclose(other.motors(images), run.motors(images), rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match=r"convolutions must be one of \('auto', 'eigen'"):
        run_lib.load_run(uninterrupted, checkpoint="best", convolutions="fastest")


def test_the_cli_writes_poses_and_the_cambridge_layout(run, uninterrupted, photos, tmp_path):
    out = tmp_path / "poses.csv"
    proc = subprocess.run(
        [sys.executable, "-m", "experiments.localize", f"--workdir={uninterrupted}", "--images=seq1/*.png",
         f"--out={out}", "--motors", "--batch_size=2", "--checkpoint=best"],
        cwd=photos, env=subprocess_env(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with open(out) as f:
        rows = list(csv.DictReader(f))
    assert [r["image_path"] for r in rows] == [f"seq1/frame{k:05d}.png" for k in range(5)]  # natural order
    assert list(rows[0])[:8] == ["image_path", "x", "y", "z", "qw", "qx", "qy", "qz"] and "motor_e1234" in rows[0]
    os.chdir(photos)
    try:
        names = pose_files.expand_images(["seq1/*.png"])
        positions, quaternions = run.localize(names)
    finally:
        os.chdir(REPO)
    cli = np.array([[float(r[k]) for k in ("x", "y", "z", "qw", "qx", "qy", "qz")] for r in rows])
    np.testing.assert_allclose(cli, np.concatenate([positions, quaternions], axis=1), rtol=5e-6, atol=1e-6)  # the CSV keeps 7 digits
    # The Cambridge layout, read back by the dataset's own parser (which conjugates W P Q R again).
    cambridge = tmp_path / "dataset_test.txt"
    pose_files.write_cambridge(str(cambridge), names, positions, quaternions)
    parsed = labels.parse_cambridge_labels(cambridge.read_text(), file=str(cambridge), drops=labels.DropLog(),
                                           max_abs_position=1e4, unit_tolerance=1e-3)
    assert [r.image_path for r in parsed] == names
    np.testing.assert_allclose([r.position for r in parsed], positions, atol=1e-6)
    np.testing.assert_allclose([r.orientation for r in parsed], quaternions, atol=2e-6)


def test_bad_input_is_named(run, uninterrupted, photos, tmp_path, caplog):
    corrupt = tmp_path / "broken.jpg"
    corrupt.write_bytes(b"\xff\xd8\xff\xe0 truncated")
    good = str(photos / "seq1" / "frame00000.png")
    with pytest.raises(ValueError, match=rf"{corrupt}: not a readable image"):
        run.localize_files([good, str(corrupt)])
    with caplog.at_level(logging.WARNING):
        kept, positions, _, _ = run.localize_files([good, str(corrupt), good], skip_unreadable=True)
    assert kept == [good, good] and positions.shape == (2, 3)
    assert "skipped 1 of 3 images (unreadable)" in caplog.text and "broken.jpg" in caplog.text
    with pytest.raises(ValueError, match=r"--images=.*nothing\*.png: no such file, and no file matches it"):
        pose_files.expand_images([str(tmp_path / "nothing*.png")])
    with pytest.raises(ValueError, match=r"missing_run: no such run directory"):
        run_lib.load_run(str(tmp_path / "missing_run"))
    with pytest.raises(ValueError, match=r"no checkpoint at step 7 in .*latest steps \[2, 4, 6, 8, 10, 12\]"):
        run_lib.load_run(uninterrupted, checkpoint=7)
    wider = copy_run(uninterrupted, tmp_path / "wider")
    path = os.path.join(wider, rundir.CONFIG_FILE)
    with open(path) as f:
        config = json.load(f)
    config["model"]["width"] = 0.2
    with open(path, "w") as f:
        json.dump(config, f)
    with pytest.raises(ValueError, match=r"checkpoints_best/\d+: the checkpoint's arrays do not fit the train state"):
        run_lib.load_run(wider)


def test_test_time_views_are_averaged_on_the_motor_manifold(run, photos):
    import cga

    images = [str(photos / "seq1" / f"frame{k:05d}.png") for k in range(3)]
    views = np.stack([run.predict(run.prepare(images, view))["motor"] for view in range(3)])
    expected = np.asarray(cga.mean(views, axis=0).coeffs)
    np.testing.assert_allclose(run.motors(images, tta=3), expected, atol=1e-6)
    positions, quaternions = run.localize(images, tta=3)
    np.testing.assert_allclose(positions, run.pose(expected)[0], atol=1e-5)
    with pytest.raises(ValueError, match=r"tta: expected 1 to 9 views, got 10"):
        run.motors(images, tta=10)


def test_evaluate_reports_test_time_views_and_smoothing(uninterrupted, tmp_path):
    plain = pipeline.evaluate(uninterrupted, checkpoint="best", output_dir=str(tmp_path / "plain"))
    averaged = pipeline.evaluate(uninterrupted, checkpoint="best", output_dir=str(tmp_path / "tta"), tta=3,
                                   sequence_smoothing=3)
    assert (plain["tta"], plain["sequence_smoothing"]) == (1, 0)
    assert (averaged["tta"], averaged["sequence_smoothing"]) == (3, 3)
    assert averaged["num_test_frames"] == plain["num_test_frames"] == 12
    assert averaged["standard"]["median_position_m"] != plain["standard"]["median_position_m"]
    assert np.isfinite(averaged["standard"]["median_rotation_deg"])


def test_the_normalisation_of_the_run_is_undone_in_world_metres(run):
    assert isinstance(run.normalization, targets.PositionNormalization)
    origin_motor = np.array([[1.0, 0, 0, 0, 0, 0, 0, 0]], np.float32)  # the target-space origin
    position, quaternion = run.pose(origin_motor)
    np.testing.assert_allclose(position[0], run.normalization.mean, atol=1e-6)
    np.testing.assert_allclose(quaternion[0], [1.0, 0.0, 0.0, 0.0], atol=1e-7)
