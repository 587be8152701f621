"""Your own scene through COLMAP, on photos rendered from the synthetic courtyard: the common layout with
the photos untouched, EXIF-rotated and mixed-camera photos, a known calibration, resume after a kill,
re-run then rebuild, bad input in one line with status 2, a quiet terminal, new photos undistorted as the
dataset's were, and (slowest) the whole path to a trained localizer. One 20-photo capture is rendered and
reconstructed once for the module; the other runs copy its photos. Every run uses one COLMAP thread, so
that its model is the same on every run (COLMAP's seed is fixed)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

pytest.importorskip("pycolmap", reason="pycolmap is in the test extra: pip install -e '.[test]'")

from datasets.colmap_scene import colmap_model  # noqa: E402
from datasets.synthetic_scene import synthetic_scene_dataset_builder as ssb  # noqa: E402
from experiments.own_scene import check, colmap_run, reconstruction, report, scene_dir  # noqa: E402
from test_own_scene_inputs import hashes  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PHOTOS = 20
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("own_scene")]  # one worker builds the module's scene


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """``{"photos": folder of 20 rendered photos (a walk, 0.25 m apart), "truth": poses}``."""
    root = tmp_path_factory.mktemp("capture")
    truth = check.render_capture(str(root / "photos"), check.Capture(frames=PHOTOS))
    return {"photos": str(root / "photos"), "truth": truth}


@pytest.fixture(scope="module")
def upright(capture, tmp_path_factory):
    """The capture in the common layout (``scene/images``, ``--out=scene``), reconstructed (PINHOLE)."""
    scene = tmp_path_factory.mktemp("upright") / "scene"
    shutil.copytree(capture["photos"], scene / "images")
    before = hashes(scene / "images")
    result = reconstruction.reconstruct(str(scene / "images"), str(scene), camera_model="PINHOLE", num_threads=1)
    return {"scene": str(scene), "report": result, "before": before}


def _copy_photos(capture, target) -> str:
    shutil.copytree(capture["photos"], target)
    return str(target)


def _centres(scene: str) -> dict[str, np.ndarray]:
    frames, _, _ = colmap_model.read_frames(scene)
    return {f.name: f for f in frames}


def _agreement(a: dict, b: dict) -> tuple[float, float]:
    """Median camera-centre distance (share of the extent) and rotation difference (deg) of two
    reconstructions of the same photos: centres after the similarity that best maps ``a``'s onto ``b``'s,
    rotations after the rotation that best maps ``a``'s orientations onto ``b``'s (centres along a walk are
    nearly collinear and leave the similarity free to turn about the walk)."""
    names = sorted(set(a) & set(b))
    pa, pb = np.array([a[n].position for n in names]), np.array([b[n].position for n in names])
    s, r, t = reconstruction.similarity(pa, pb)
    distance = np.linalg.norm(s * pa @ r.T + t - pb, axis=1)
    extent = float(np.linalg.norm(np.ptp(pb, axis=0)))

    def rotation(q):
        return Rotation.from_quat(np.r_[q[1:], q[:1]])

    ra, rb = [rotation(a[n].orientation) for n in names], [rotation(b[n].orientation) for n in names]
    u, _, vt = np.linalg.svd(sum(y.as_matrix() @ x.as_matrix().T for x, y in zip(ra, rb)))
    turn = Rotation.from_matrix(u @ np.diag([1, 1, np.linalg.det(u @ vt)]) @ vt)
    angles = [np.degrees(((turn * x).inv() * y).magnitude()) for x, y in zip(ra, rb)]
    return float(np.median(distance) / extent), float(np.median(angles))


def test_the_common_layout_reconstructs_the_walk_and_leaves_the_photos_untouched(upright, capture):
    scene, result = upright["scene"], upright["report"]
    assert hashes(os.path.join(scene, "images")) == upright["before"]
    assert sorted(set(os.listdir(scene)) - {"tfds"}) == ["colmap", "colmap.log", "images", "reconstruct_state.json",
                                                         "reconstruction_report.json", "sparse"]
    assert result["registered"] >= PHOTOS - 1 and result["images_dir"] == "images" and result["model_dir"] == "sparse"
    for key in ("images", "registered", "unregistered", "models", "model_sizes", "mean_reprojection_error_px", "points",
                "matcher", "camera_model", "min_tri_angle_deg", "undistorted", "units", "scale", "scale_from",
                "point_depths", "lambda_analysis", "image_names", "seconds"):  # the report's keys of 2026-12-22
        assert key in result
    assert len(result["cameras"]) == 1 and result["cameras"][0]["images"] == result["registered"]
    errors = check.aligned_errors(scene, capture["truth"])
    assert errors["median_position_error_fraction"] < 0.02 and errors["median_rotation_error_deg"] < 1.0


def test_exif_rotated_photos_are_written_upright_and_give_the_upright_runs_poses(upright, capture, tmp_path):
    photos = _copy_photos(capture, tmp_path / "scene" / "images")
    names = sorted(upright["report"]["image_names"])
    turned = {name: tag for name, tag in zip(names[1::3], [3, 6, 8] * PHOTOS)}
    for name, tag in turned.items():
        check.store_rotated(os.path.join(photos, name), tag)
    before = hashes(photos)
    result = reconstruction.reconstruct(photos, str(tmp_path / "scene"), camera_model="PINHOLE", num_threads=1)
    assert hashes(photos) == before
    assert result["exif"]["rotated"] == len(turned) and result["images_dir"] == "upright"
    assert {c["width"] for c in result["cameras"]} == {455}  # every photo upright: one landscape camera
    distance, angle = _agreement(_centres(str(tmp_path / "scene")), _centres(upright["scene"]))
    assert distance < 0.01 and angle < 0.5, (distance, angle)  # repeatable: one thread, COLMAP's seed fixed
    with Image.open(os.path.join(tmp_path / "scene" / "upright", names[2])) as staged:
        assert staged.size == (455, 256)


def test_photos_of_three_devices_and_sizes_get_three_cameras_and_register(capture, tmp_path):
    photos = _copy_photos(capture, tmp_path / "photos")
    names = sorted(os.path.relpath(os.path.join(r, f), photos) for r, _, fs in os.walk(photos) for f in fs)
    sizes = {"Phone A": 1.0, "Phone B": 1.5, "Compact C": 0.75}
    for i, name in enumerate(names):
        device = list(sizes)[i % 3]
        with Image.open(os.path.join(photos, name)) as image:
            image = image.resize((round(455 * sizes[device]), round(256 * sizes[device])), Image.Resampling.BICUBIC)
        exif = Image.Exif()
        exif[0x010F], exif[0x0110] = device.split()
        image.save(os.path.join(photos, name), quality=95, exif=exif.tobytes())
    data = open(os.path.join(photos, names[0]), "rb").read()
    with open(os.path.join(photos, "broken.jpg"), "wb") as f:
        f.write(data[: len(data) // 3])  # truncated
    with open(os.path.join(photos, "notes.txt"), "w") as f:
        f.write("taken on a sunny day")
    result = reconstruction.reconstruct(photos, str(tmp_path / "scene"), camera_model="PINHOLE", skip_unreadable=True,
                                        num_threads=1)
    assert len(result["camera_groups"]) == 3 and len(result["cameras"]) == 3
    assert sorted(c["width"] for c in result["cameras"]) == [341, 455, 682]
    assert result["registered"] >= PHOTOS - 2 and result["models"] >= 1
    assert [u["image"] for u in result["unreadable"]] == ["broken.jpg"] and result["other_files"] == ["notes.txt"]
    import tensorflow_datasets as tfds

    from configs import own_scene
    from datasets import features, frames, sources

    config = own_scene.get_config(str(tmp_path / "scene"))
    frames.prepare(config)  # each frame keeps its own camera, scaled to its stored size
    by_width = {c["width"]: c for c in result["cameras"]}
    for example in tfds.builder("colmap_scene", data_dir=config.data_dir).as_data_source("train"):
        name = example["image_path"].decode() if isinstance(example["image_path"], bytes) else example["image_path"]
        with Image.open(os.path.join(photos, name)) as image:
            camera = by_width[image.width]
        stored_width, _ = sources.resized_size(camera["width"], camera["height"], features.SHORT_SIDE)
        assert example["intrinsics"][0] == pytest.approx(camera["params"][0] * stored_width / camera["width"],
                                                         rel=1e-3), name


def test_a_known_calibration_is_held_fixed(capture, tmp_path):
    k = ssb.COURTYARD.intrinsics
    result = reconstruction.reconstruct(_copy_photos(capture, tmp_path / "photos"), str(tmp_path / "scene"),
                                        intrinsics=f"{k.fx} {k.fy} {k.cx} {k.cy}", num_threads=1)
    assert result["camera_model"] == "PINHOLE" and not result["undistorted"] and len(result["cameras"]) == 1
    np.testing.assert_allclose(result["cameras"][0]["params"], [k.fx, k.fy, k.cx + 0.5, k.cy + 0.5], rtol=1e-9)
    assert result["registered"] >= PHOTOS - 1


def test_a_killed_run_resumes_from_its_features_and_matches(capture, tmp_path, monkeypatch, capfd):
    photos, scene = _copy_photos(capture, tmp_path / "photos"), str(tmp_path / "scene")
    real_map = colmap_run.map_images

    def killed(*args, **kwargs):
        raise KeyboardInterrupt  # killed while mapping

    monkeypatch.setattr(colmap_run, "map_images", killed)
    with pytest.raises(KeyboardInterrupt):
        reconstruction.reconstruct(photos, scene, camera_model="PINHOLE", num_threads=1)
    assert scene_dir.read_state(scene)["finished"] is False
    monkeypatch.setattr(colmap_run, "map_images", real_map)
    import pycolmap

    calls = []
    real_extract = pycolmap.extract_features
    monkeypatch.setattr(pycolmap, "extract_features", lambda *a, **k: calls.append(k) or real_extract(*a, **k))
    capfd.readouterr()
    result = reconstruction.reconstruct(photos, scene, camera_model="PINHOLE", num_threads=1, verbose=True)
    assert calls == [] and result["reused"] == {"features": PHOTOS, "pairs": PHOTOS * (PHOTOS - 1) // 2}
    assert "Registering image" in capfd.readouterr().err  # --verbose: COLMAP's log on the terminal
    assert "resumed: features of 20 images" in report.describe(result, scene)


def test_a_rerun_replaces_only_its_own_outputs_and_the_dataset_is_rebuilt(upright, tmp_path):
    import tensorflow_datasets as tfds

    from configs import own_scene
    from datasets import frames

    scene = tmp_path / "scene"
    shutil.copytree(upright["scene"], scene, ignore=shutil.ignore_patterns("tfds"))
    (scene / "test_list.txt").write_text("\n".join(upright["report"]["image_names"][::5]) + "\n")
    first = own_scene.get_config(str(scene))
    frames.prepare(first)
    photos = hashes(scene / "images")
    result = reconstruction.reconstruct(str(scene / "images"), str(scene), camera_model="PINHOLE", scale=2.0,
                                        num_threads=1)
    assert result["replaced"] == ["reconstruction_report.json", "sparse"] and hashes(scene / "images") == photos
    assert (scene / "test_list.txt").exists()  # the user's split list is kept
    second = own_scene.get_config(str(scene))
    assert second.data_dir != first.data_dir and os.path.isdir(first.data_dir)  # one dataset per model
    builder = frames.prepare(second)
    assert builder.info.metadata["fingerprint"] == result["fingerprint"]
    first_builder = tfds.builder("colmap_scene", data_dir=first.data_dir)
    with pytest.raises(ValueError, match=r"now holds model .*give another --config.data_dir"):
        first_builder.check_manual_dir(str(scene))


def test_pieces_are_joined_by_matching_the_left_out_images_against_all(capture, tmp_path, monkeypatch):
    photos = _copy_photos(capture, tmp_path / "photos")
    from experiments.own_scene import pairs

    real = pairs.sequential_pairs

    def two_halves(names, overlap, quadratic=True):  # no pair joins the walk's two halves
        half = len(names) // 2
        return real(names[:half], overlap, quadratic) + real(names[half:], overlap, quadratic)

    monkeypatch.setattr(pairs, "sequential_pairs", two_halves)
    result = reconstruction.reconstruct(photos, str(tmp_path / "scene"), camera_model="PINHOLE", matcher="sequential",
                                        num_threads=1)
    joining = result["joining"]
    assert joining["before"]["registered"] <= PHOTOS // 2 + 1 and len(joining["tried"]) == 1
    assert joining["after"]["registered"] >= PHOTOS - 1 and result["registered"] == joining["after"]["registered"]
    assert "joining pieces: matched the" in report.describe(result, str(tmp_path / "scene"))


def test_a_model_of_too_few_images_is_refused_with_the_counts(capture, tmp_path):
    photos = tmp_path / "photos"
    shutil.copytree(capture["photos"], photos)
    names = sorted(os.path.relpath(os.path.join(r, f), photos) for r, _, fs in os.walk(photos) for f in fs)
    rng = np.random.default_rng(0)
    for name in names[6:]:  # 6 photos of the walk and 14 that show nothing of it
        Image.fromarray(rng.integers(0, 255, (256, 455, 3), dtype=np.uint8)).save(photos / name)
    with pytest.raises(ValueError, match=r"the largest model holds \d of 20 images .* at least 10"):
        reconstruction.reconstruct(str(photos), str(tmp_path / "scene"), camera_model="PINHOLE", num_threads=1)


def _cli(*args, cwd=REPO):
    return subprocess.run([sys.executable, "-m", "experiments.reconstruct", *args], cwd=cwd, capture_output=True,
                          text=True, env=dict(os.environ, PYTHONPATH=REPO))


def test_bad_input_is_one_line_and_status_2_before_any_work(capture, tmp_path):
    photos = _copy_photos(capture, tmp_path / "scene" / "images")
    (tmp_path / "user").mkdir()
    (tmp_path / "user" / "database.db").write_text("the user's own")
    before = hashes(tmp_path)
    cases = {
        "inside": ([f"--images={photos}", f"--out={photos}/scene"], "is inside --images"),
        "foreign": ([f"--images={photos}", f"--out={tmp_path / 'user'}"], "did not write (database.db)"),
        "scale": ([f"--images={photos}", f"--out={tmp_path / 'a'}", "--scale=-2"], "--scale=-2"),
        "scale_from": ([f"--images={photos}", f"--out={tmp_path / 'b'}", "--scale_from=nope.jpg other.jpg 2"],
                       "'nope.jpg' is not a readable photo"),
        "video": ([f"--video={tmp_path / 'none.mp4'}", f"--out={tmp_path / 'c'}"], "no such file"),
    }
    for name, (args, message) in cases.items():
        done = _cli(*args)
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 2 and len(lines) == 1 and message in lines[0], (name, done.stderr)
    assert hashes(tmp_path) == before  # nothing changed, nothing written
    assert not any((tmp_path / d).exists() for d in ("a", "b", "c"))


def test_the_terminal_shows_stages_and_the_report_and_colmaps_log_goes_to_its_file(capture, tmp_path):
    photos = _copy_photos(capture, tmp_path / "scene" / "images")
    done = _cli(f"--images={photos}", f"--out={tmp_path / 'scene'}", "--camera_model=PINHOLE", "--num_threads=1")
    assert done.returncode == 0, done.stderr
    shown = (done.stdout + done.stderr).replace("\r", "\n").splitlines()
    stages = {"checking photos", "extracting features", "matching (exhaustive)", "registering images"}
    assert all(any(line.startswith(s) for line in shown) for s in stages)
    assert "reconstruction of 20 images" in done.stdout and "Feature extraction" not in done.stdout + done.stderr
    assert len(done.stderr.splitlines()) <= 3
    with open(tmp_path / "scene" / "colmap.log") as f:
        assert len(f.readlines()) > 100  # what used to drown the terminal


def test_new_photos_are_undistorted_with_the_scenes_camera_as_its_frames_were(capture, tmp_path):
    photos = _copy_photos(capture, tmp_path / "scene" / "images")
    result = reconstruction.reconstruct(photos, str(tmp_path / "scene"), camera_model="SIMPLE_RADIAL", num_threads=1)
    assert result["undistorted"] and result["images_dir"] == os.path.join("undistorted", "images")
    undistort = colmap_model.photo_undistorter(str(tmp_path / "scene"))
    name = result["image_names"][3]
    with Image.open(os.path.join(photos, name)) as raw:
        mine = undistort(np.asarray(raw.convert("RGB")))
    with Image.open(os.path.join(tmp_path / "scene", result["images_dir"], name)) as stored:
        theirs = np.asarray(stored.convert("RGB"), np.float64)
    assert mine.shape == theirs.shape and np.abs(mine - theirs).mean() < 2.0  # the same, up to JPEG
    assert colmap_model.photo_undistorter(str(tmp_path / "none")) is None


def test_rendered_photos_reconstruct_build_train_and_localize(upright, tmp_path):
    """The whole path on the module's scene: ``train`` with ``configs/own_scene.py:SCENE_DIR`` (the command
    a user types) builds ``colmap_scene`` and trains a few steps; the run localizes the scene's test frames
    and evaluates them (model units: no scale was given)."""
    import tensorflow_datasets as tfds

    import experiments
    from experiments.evaluation import pipeline

    scene = upright["scene"]
    overrides = ["--config.image_size=75", "--config.model.width=0.1", "--config.batch_size=4",
                 "--config.num_train_steps=4", "--config.num_workers=0", "--config.eval_every_epochs=0",
                 "--config.progress_bar=False", "--config.cache_train_images=False"]
    workdir = str(tmp_path / "run")
    subprocess.run([sys.executable, "-m", "experiments.train", f"--config=configs/own_scene.py:{scene}",
                    f"--workdir={workdir}", *overrides], cwd=REPO, check=True, env=dict(os.environ, PYTHONPATH=REPO),
                   capture_output=True)
    with open(os.path.join(workdir, "config.json")) as f:
        config = json.load(f)
    assert config["dataset"] == "colmap_scene" and config["lam"] == upright["report"]["lambda_analysis"]["lam"]
    test = tfds.builder("colmap_scene", data_dir=config["data_dir"]).as_data_source("test")
    held_out = [os.path.join(scene, "images", t.decode() if isinstance(t, bytes) else t)
                for t in (e["image_path"] for e in test)]
    assert 2 <= len(held_out) <= 3  # frames 4, 12 (and 20) of the walk, those registered
    positions, quaternions = experiments.load_run(workdir).localize(held_out)
    assert positions.shape == (len(held_out), 3) and np.all(np.isfinite(quaternions))
    results = pipeline.evaluate(workdir)
    assert results["units"].startswith("model units")
    assert "Position errors (labelled m) are in model units" in results["table_markdown"]
