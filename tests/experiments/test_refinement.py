"""Refinement on a map of the training images (issue 37), on a small rendered courtyard
(``synthetic_scene/courtyard_small``): the map's points lie on the renderer's surfaces, perturbed priors
come back, a query that sees nothing keeps its prior exactly, the map refuses folders that are not its
own, and ``localize --refine`` (the command, the Python API) agrees with ``evaluate --refine``; and, on the
same trained run, the lane read-out of ``experiments.lane_bias``."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import refine_config
from conftest import REPO, subprocess_env
from datasets import frames, rotations
from datasets.synthetic_scene import synthetic_scene_dataset_builder as ssb
from experiments.evaluation import pipeline, refined
from experiments.inference import calibration, pose_files
from experiments.inference import run as run_lib
from experiments.refinement import features, mapping
from experiments.refinement import refine as refine_lib
from experiments.studies.uncertainty import lanes
from experiments.training import loop

import pycolmap  # noqa: E402  (installed with the test extra)
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("refine_scene")]


@pytest.fixture(scope="module")
def scene_config(tiny_env, tmp_path_factory):
    config = refine_config.get_config()
    config.data_dir = str(tmp_path_factory.mktemp("refine_tfds"))
    config.compilation_cache_dir = tiny_env["cache_dir"]
    frames.prepare(config)
    return config


@pytest.fixture(scope="module")
def scene_map(scene_config, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("refine_map") / "map")
    report = mapping.build_map(scene_config, out)
    return out, report


@pytest.fixture(scope="module")
def scene_run(scene_config, tmp_path_factory):
    workdir = str(tmp_path_factory.mktemp("refine_run") / "run")
    loop.train_and_evaluate(scene_config, workdir)
    return workdir


def perturbed(position, quaternion, metres: float, degrees: float, seed: int = 0):
    rng = np.random.default_rng(seed)
    shift = rng.normal(size=position.shape)
    shift *= metres / np.linalg.norm(shift, axis=1, keepdims=True)
    axis = rng.normal(size=position.shape)
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    turned = Rotation.from_rotvec(axis * np.radians(degrees)) * rotations.from_wxyz(quaternion)
    return position + shift, rotations.to_wxyz(turned)


def test_the_map_holds_the_training_frames_at_their_known_poses(scene_config, scene_map):
    out, report = scene_map
    train = frames.select_frames(scene_config, "train")
    validation = frames.select_frames(scene_config, "validation")
    model = pycolmap.Reconstruction(os.path.join(out, mapping.MODEL_DIR))
    names = {im.name for im in model.images.values()}
    assert names == set(train.image_path) and not names & set(validation.image_path)
    assert report["frames"] == len(train) and report["points"] == model.num_points3D() > 1000
    assert report["largest_pose_change_m"] < 1e-6 and 0 < report["reprojection_error_px"] < 1.5
    assert report["split"] == "train (validation carved out: sequences)"
    for key in ("frames", "points", "mean_track_length", "reprojection_error_px", "seconds"):
        assert key in report
    for row in range(0, len(train), 37):  # the stored frames, byte for byte: the pixels the network saw
        stored = frames.data_source(scene_config, "train")[int(train.record[row])]["image"]
        assert open(os.path.join(out, mapping.IMAGES_DIR, train.image_path[row]), "rb").read() == stored


def surface_distance(scene, points: np.ndarray) -> np.ndarray:
    """``(P,)`` metres from each point ``(P, 3)`` to the nearest surface of the renderer's scene: its boxes
    (outside: to the box; inside: to its nearest face) and its enclosure's planes (the ground)."""
    lo, hi = np.asarray(scene.boxes)[:, 0], np.asarray(scene.boxes)[:, 1]
    outside = np.linalg.norm(np.maximum(np.maximum(lo[None] - points[:, None], 0), points[:, None] - hi[None]), axis=-1)
    inside = np.all((points[:, None] > lo[None]) & (points[:, None] < hi[None]), axis=-1)
    depth_in = np.minimum((points[:, None] - lo[None]).min(-1), (hi[None] - points[:, None]).min(-1))
    to_boxes = np.where(inside, depth_in, outside).min(1)
    enclosure_lo, enclosure_hi = np.asarray(scene.enclosure)
    to_enclosure = np.abs(np.minimum((points - enclosure_lo).min(1), (enclosure_hi - points).min(1)))
    return np.minimum(to_boxes, to_enclosure)


def test_map_points_lie_on_the_renderers_surfaces(scene_config, scene_map):
    out, _ = scene_map
    model = pycolmap.Reconstruction(os.path.join(out, mapping.MODEL_DIR))
    points = np.array([p.xyz for p in model.points3D.values()])
    ranges = np.array([np.linalg.norm(np.asarray(p.xyz) - model.images[p.track.elements[0].image_id].projection_center())
                       for p in model.points3D.values()])
    focal = float(frames.select_frames(scene_config, "train").intrinsics[0, 0])
    pixels = surface_distance(ssb.scene_arrays("courtyard"), points) / (ranges / focal)  # off the surface, in px
    assert np.median(pixels) < 3.0, np.median(pixels)  # SIFT's localisation at 455 x 256
    assert np.mean(pixels < 10.0) > 0.75, np.mean(pixels < 10.0)  # the rest: repeated windows matched wrongly
    random = np.random.default_rng(0).uniform(points.min(0), points.max(0), points.shape)
    assert np.median(surface_distance(ssb.scene_arrays("courtyard"), random) / (ranges / focal)) > 10 * np.median(pixels)


def test_perturbed_priors_come_back_to_the_true_pose(scene_config, scene_map):
    out, _ = scene_map
    map_ = refine_lib.load(out)
    test = frames.select_frames(scene_config, "test")
    source = frames.data_source(scene_config, "test")
    greys = [features.grey(source[int(r)]["image"]) for r in test.record]
    prior_position, prior_quaternion = perturbed(test.position, test.orientation, 2.0, 10.0)
    settings = refine_lib.Settings.of(scene_config.refinement, frames=8)
    done = refine_lib.refine(map_, greys, test.intrinsics.astype(np.float64), prior_position, prior_quaternion,
                             settings)
    position_error = np.linalg.norm(done["position"] - test.position, axis=1)
    rotation_error = np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(done["quaternion"] * test.orientation, 1)), 0, 1)))
    back = (position_error < 0.05) & (rotation_error < 0.5)
    assert back.mean() >= 0.8, (back.mean(), np.median(position_error), np.median(rotation_error))
    kept = ~done["refined"]
    np.testing.assert_array_equal(done["position"][kept], prior_position[kept])  # kept: exactly the prior
    assert np.all(np.isfinite(done["position_sigma_m"][done["refined"]]))
    assert np.all(np.isnan(done["position_sigma_m"][kept]))


def test_a_query_that_sees_nothing_keeps_its_prior_exactly_and_is_flagged(scene_config, scene_map):
    map_ = refine_lib.load(scene_map[0])
    test = frames.select_frames(scene_config, "test")
    blank = np.full((256, 455), 128, np.uint8)
    prior = (test.position[:1] + 0.3, test.orientation[:1])
    done = refine_lib.refine(map_, [blank], test.intrinsics[:1].astype(np.float64), *prior,
                             refine_lib.Settings.of(scene_config.refinement))
    assert not done["refined"][0] and done["inliers"][0] == 0
    np.testing.assert_array_equal(done["position"], prior[0])
    np.testing.assert_array_equal(done["quaternion"], prior[1])


def test_a_refined_pose_beyond_the_bound_keeps_the_prior(scene_config, scene_map):
    map_ = refine_lib.load(scene_map[0])
    test = frames.select_frames(scene_config, "test").take(np.arange(0, 60, 10))
    source = frames.data_source(scene_config, "test")
    greys = [features.grey(source[int(r)]["image"]) for r in test.record]
    prior = perturbed(test.position, test.orientation, 2.0, 10.0, seed=1)
    tight = refine_lib.Settings.of(scene_config.refinement)
    tight.max_shift_fraction = 0.5 / map_.extent_m  # 0.5 m: every 2 m correction is beyond it
    done = refine_lib.refine(map_, greys, test.intrinsics.astype(np.float64), *prior, tight)
    assert not done["refined"].any() and (done["inliers"] > 0).any()
    np.testing.assert_array_equal(done["position"], prior[0])


def test_the_map_refuses_a_folder_that_is_not_its_own_before_any_work(scene_config, scene_map, tmp_path):
    user = tmp_path / "photos"
    user.mkdir()
    (user / "holiday.jpg").write_bytes(b"not ours")
    with pytest.raises(ValueError, match="holiday.jpg"):
        mapping.build_map(scene_config, str(user))
    assert sorted(os.listdir(user)) == ["holiday.jpg"] and (user / "holiday.jpg").read_bytes() == b"not ours"
    with pytest.raises(ValueError, match="--overwrite"):
        mapping.build_map(scene_config, scene_map[0])
    assert mapping.read_report(scene_map[0])["complete"]
    with pytest.raises(ValueError, match="a file, not a folder"):
        mapping.build_map(scene_config, str(user / "holiday.jpg"))


def test_the_command_refuses_a_foreign_folder_naming_it(scene_config, tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    args = [sys.executable, "-m", "experiments.build_map", "--config=tests/experiments/refine_config.py",
            f"--config.data_dir={scene_config.data_dir}", f"--out={tmp_path}"]
    proc = subprocess.run(args, cwd=REPO, env=subprocess_env(), capture_output=True, text=True, timeout=240)
    assert proc.returncode != 0 and "notes.txt" in proc.stderr
    assert os.listdir(tmp_path) == ["notes.txt"] and (tmp_path / "notes.txt").read_text() == "mine"


def test_frames_without_a_focal_length_are_refused_in_one_line(scene_config):
    train = frames.select_frames(scene_config, "train")
    intrinsics = train.intrinsics.copy()
    intrinsics[3:5, 0] = np.nan
    broken = frames.PoseTable(**{**{f: getattr(train, f) for f in train.__dataclass_fields__}, "intrinsics": intrinsics})
    with pytest.raises(ValueError) as error:
        mapping.check_intrinsics("cambridge_landmarks/kings_college", broken)
    message = str(error.value)
    assert "\n" not in message and "2 of" in message and train.image_path[3] in message


def test_localize_refine_agrees_with_evaluate_refine(scene_config, scene_map, scene_run, tmp_path):
    out = str(tmp_path / "eval")
    results = pipeline.evaluate(scene_run, checkpoint="latest", output_dir=out, refine=scene_map[0], tta=2)
    block = results["refinement"]
    assert set(block) == set(refined.BLOCK_KEYS)
    assert block["share_refined"] > 0.2 and block["map_frames"] == scene_map[1]["frames"]
    assert block["median_position_m"] < block["regressed_median_position_m"]
    entry = results["uncertainty"]["refinement"]
    for key in ("coverage_position_68", "coverage_position_95", "coverage_rotation_68", "coverage_rotation_95",
                "calibrated_on"):
        assert key in entry
    assert "validation" in entry["calibrated_on"]
    assert results["calibration_distance"]["evaluated_split"] == "test"
    with open(os.path.join(out, "predictions.csv")) as f:
        evaluated = {r["image_path"]: r for r in csv.DictReader(f)}
    photos = tmp_path / "photos"
    test = frames.select_frames(scene_config, "test")
    source = frames.data_source(scene_config, "test")
    paths = []
    for k in range(0, len(test), 3):
        path = photos / test.image_path[k]
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(source[int(test.record[k])]["image"])  # the stored frame, as a user's file
        paths.append((str(path), test.image_path[k]))
    run = run_lib.load_run(scene_run, checkpoint="latest")
    csv_path = str(tmp_path / "poses.csv")
    settings = refine_lib.Settings.of(run.config.refinement)
    calibrations = pipeline.localizer_calibrations(run, 2, 0, refine_lib.load(scene_map[0]), settings)
    assert set(calibrations) == {"tta", "refinement"}  # evaluate's, read back: one context key for both
    assert calibrations["tta"]["frames"] == pipeline.validation_fingerprint(scene_config)
    # A calibration fitted on other validation frames (a rebuilt dataset) is noticed and fitted again.
    stored_file = os.path.join(scene_run, calibration.FILENAME)
    with open(stored_file) as f:
        stored = json.load(f)
    tta_key = next(k for k in stored["entries"] if k.startswith("tta["))
    stored["entries"][tta_key]["frames"] = "7 frames, sha1 000000000000"
    stored["entries"][tta_key]["scales"] = {k: 123.0 for k in stored["entries"][tta_key]["scales"]}
    with open(stored_file, "w") as f:
        json.dump(stored, f)
    refitted = pipeline.localizer_calibrations(run, 2, 0, refine_lib.load(scene_map[0]), settings)
    assert refitted["tta"]["scales"] == calibrations["tta"]["scales"]
    assert calibration.load(stored_file, tta_key)["frames"] == calibrations["tta"]["frames"]
    done = pose_files.localize_to_file(run, [p for p, _ in paths], csv_path, refine=scene_map[0], tta=2,
                                       calibrations=calibrations)
    with open(csv_path) as f:
        localized = list(csv.DictReader(f))
    assert done["refined"] == sum(int(float(r["refined"])) for r in localized) > 0
    agree = 0
    for row, (_, name) in zip(localized, paths):
        reference = evaluated[name]
        if float(row["refined"]) and float(reference["refined"]):
            position = np.array([float(row[a]) for a in "xyz"])
            expected = np.array([float(reference[f"refined_{a}"]) for a in "xyz"])
            # One refinement; the priors differ only by localize's JPEG re-encoding of the photo, which can change
            # which map frame a keypoint is matched in first: agreement within the refinement's own error.
            assert np.linalg.norm(position - expected) < 0.05
            agree += 1
    assert agree >= 0.8 * sum(float(evaluated[n]["refined"]) > 0 for _, n in paths)
    for row in localized:  # each pose's bound: the refinement's scale where refined, the views' elsewhere
        scale = calibrations["refinement" if float(row["refined"]) else "tta"]["scales"]["position_95"]
        assert float(row["position_bound_95_m"]) == pytest.approx(scale * float(row["position_sigma_m"]), rel=1e-6)
    # The Python API: the same refinement, its flags and counts in the third item.
    positions, _, info = run.localize([p for p, _ in paths[:4]], tta=2, refine=scene_map[0])
    np.testing.assert_allclose(positions, [[float(r[a]) for a in "xyz"] for r in localized[:4]], atol=1e-6)
    np.testing.assert_array_equal(info["refined"], [bool(float(r["refined"])) for r in localized[:4]])
    # The command line, with the photos' intrinsics given (the stored ones: the map's camera)
    fx, fy, cx, cy = (float(v) for v in test.intrinsics[0])
    proc = subprocess.run([sys.executable, "-m", "experiments.localize", f"--workdir={scene_run}", "--checkpoint=latest",
                           f"--images={paths[0][0]}", f"--images={paths[1][0]}", f"--out={tmp_path / 'cli.csv'}",
                           f"--refine={scene_map[0]}", "--tta=2", f"--intrinsics={fx},{fy},{cx},{cy}"],
                          cwd=REPO, env=subprocess_env(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "poses refined on" in proc.stdout
    with open(tmp_path / "cli.csv") as f:
        cli = list(csv.DictReader(f))
    assert {"refined", "inliers", "position_bound_95_m"} <= set(cli[0])
    for row, reference in zip(cli, localized[:2]):
        assert row["refined"] == reference["refined"] and abs(float(row["x"]) - float(reference["x"])) < 1e-6
    stored = json.load(open(os.path.join(scene_map[0], "calibration.json")))
    assert stored["kind"] == "cga-posenet calibration" and any(k.startswith("refinement[") for k in stored["entries"])


def test_the_lane_read_out_of_a_trained_run_covers_every_walk(scene_config, scene_run):
    """``experiments.studies.uncertainty.lanes.probe_run`` on this module's trained courtyard run (here so
    that no other module trains one): every frame of every split is read out, on its true lane."""
    result = lanes.probe_run(scene_run, ["train"], [], strength=100.0, neighbours=1)
    assert set(result["fits"]) == {"ridge", "nearest_1"}
    for read_out in ("ridge", "nearest_1"):
        _check_lane_rows(scene_config, result["fits"][read_out]["train"])
    for r in result["fits"]["nearest_1"]["train"][f"{scene_config.dataset} train"]:  # each its own nearest
        assert r["predicted_lane"] == pytest.approx(r["true_lane"], abs=1e-9) and r["median_error_m"] == 0.0


def _check_lane_rows(scene_config, targets):
    """Every frame of every split is read out, on its true lane."""
    trajectory = ssb.COURTYARD_SMALL.trajectory
    for subset in ("train", "validation", "test"):
        rows = targets[f"{scene_config.dataset} {subset}"]
        table = frames.select_frames(scene_config, subset)
        assert sorted(r["walk"] for r in rows) == sorted(set(table.sequence))
        assert sum(r["frames"] for r in rows) == len(table)
        lanes_of = {"train": trajectory.train_lanes, "validation": trajectory.train_lanes, "test": trajectory.test_lanes}
        for r in rows:
            assert min(abs(r["true_lane"] - f) for f in lanes_of[subset]) < 0.02
            assert np.isfinite(r["predicted_lane"]) and r["median_error_m"] >= 0
