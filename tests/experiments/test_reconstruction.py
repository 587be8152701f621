"""Your own scene: the reconstruction helpers (alignment, matcher choice, scale, bad input, video frames),
and, slow, the whole path on rendered courtyard frames: reconstruct, align to the truth, build
``colmap_scene``, train briefly, localize held-out frames."""

from __future__ import annotations

import builtins
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

from experiments import reconstruction

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_umeyama_recovers_a_known_similarity():
    rng = np.random.default_rng(0)
    source = rng.normal(size=(50, 3))
    rotation = Rotation.from_rotvec([0.3, -1.2, 0.5]).as_matrix()
    target = 2.5 * source @ rotation.T + [1.0, -2.0, 3.0]
    s, r, t = reconstruction.umeyama(source, target)
    assert s == pytest.approx(2.5) and np.allclose(r, rotation) and np.allclose(t, [1.0, -2.0, 3.0])
    mirrored = source * [1, 1, -1]  # a reflection is never returned: det(R) = +1
    assert np.linalg.det(reconstruction.umeyama(mirrored, source)[1]) == pytest.approx(1.0)


def test_the_matcher_is_exhaustive_for_few_images_and_sequential_for_many():
    assert reconstruction.choose_matcher(reconstruction.EXHAUSTIVE_MAX) == "exhaustive"
    assert reconstruction.choose_matcher(reconstruction.EXHAUSTIVE_MAX + 1) == "sequential"
    assert reconstruction.choose_matcher(20, "sequential") == "sequential"
    with pytest.raises(ValueError, match="--matcher=vocab"):
        reconstruction.choose_matcher(20, "vocab")


def test_mapping_triangulates_with_small_angles_as_measured():
    options = reconstruction.mapping_options(2)
    assert options.num_threads == 2
    assert options.triangulation.min_angle == pytest.approx(reconstruction.MIN_TRI_ANGLE_DEG)
    assert options.mapper.filter_min_tri_angle == pytest.approx(reconstruction.MIN_TRI_ANGLE_DEG)
    assert options.mapper.init_min_tri_angle == pytest.approx(reconstruction.INIT_MIN_TRI_ANGLE_DEG)
    assert reconstruction.mapping_options(1, min_tri_angle=1.5).triangulation.min_angle == pytest.approx(1.5)


def _report(registered, models):
    return {"images": 10, "registered": registered, "unregistered": [f"img{i}.jpg" for i in range(registered, 10)],
            "models": models, "model_sizes": [registered] + [3] * (models - 1), "matcher": "sequential",
            "camera_model": "PINHOLE", "undistorted": False, "points": 100, "mean_reprojection_error_px": 0.5,
            "seconds": {"total": 1.0}, "scale": None, "lambda_analysis": {"lam": 10.0},
            "point_depths": {"p90": 5.0}}


def test_pieces_are_a_warning_only_when_images_are_left_out():
    complete = reconstruction.describe(_report(10, 2), "scene")
    assert "nothing is left out" in complete and "separate pieces" not in complete
    split = reconstruction.describe(_report(7, 3), "scene")
    assert "WARNING: the images fell into 3 separate pieces" in split and "img9.jpg" in split
    assert "model units" in split and "ARBITRARY" in split


def _photos(folder, count, size=(64, 48)):
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(count):
        Image.fromarray(np.full((size[1], size[0], 3), 10 * i, np.uint8)).save(folder / f"img{i}.jpg")
    return folder


def test_too_few_images_and_unreadable_ones_are_refused_by_name(tmp_path):
    with pytest.raises(ValueError, match=r"3 images .* at least 10"):
        reconstruction.list_images(str(_photos(tmp_path / "few", 3)))
    with pytest.raises(ValueError, match="not a folder"):
        reconstruction.list_images(str(tmp_path / "missing"))
    folder = _photos(tmp_path / "some", 12)
    (folder / "img5.jpg").write_bytes(b"not a jpeg")
    names = reconstruction.list_images(str(folder))
    assert names[:3] == ["img0.jpg", "img1.jpg", "img2.jpg"] and names[-1] == "img11.jpg"  # natural order
    with pytest.raises(ValueError, match=r"1 files are not readable images: img5.jpg"):
        reconstruction.check_readable(str(folder), names)


def test_scale_from_is_parsed_and_checked():
    assert reconstruction.parse_scale_from("a.jpg b.jpg 2.5") == ("a.jpg", "b.jpg", 2.5)
    for bad in ("a.jpg b.jpg", "a.jpg b.jpg -1", "a b c d"):
        with pytest.raises(ValueError, match="IMG_A IMG_B METRES"):
            reconstruction.parse_scale_from(bad)
    with pytest.raises(ValueError, match="not both"):
        reconstruction.scale_factor(None, [], ("a", "b", 1.0), 2.0)
    assert reconstruction.scale_factor(None, [], None, 3.0) == 3.0 and reconstruction.scale_factor(None, [], None, None) is None
    with pytest.raises(ValueError, match="'c.jpg' is not an image of --images"):
        reconstruction.scale_factor(None, ["a.jpg", "b.jpg"], ("a.jpg", "c.jpg", 1.0), None)


def test_a_missing_pycolmap_says_which_extra_to_install(monkeypatch):
    from datasets.colmap_scene import colmap_model

    real_import = builtins.__import__

    def refuse(name, *args, **kwargs):
        if name == "pycolmap":
            raise ImportError("No module named 'pycolmap'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", refuse)
    with pytest.raises(ImportError, match=r"pip install -e '.\[colmap\]'"):
        colmap_model.import_pycolmap()


def test_video_frames_are_taken_at_the_asked_rate(tmp_path):
    av = pytest.importorskip("av")
    path = str(tmp_path / "walk.mp4")
    with av.open(path, "w") as container:
        stream = container.add_stream("mpeg4", rate=10)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        for i in range(30):  # 3 s at 10 frames a second
            frame = av.VideoFrame.from_ndarray(np.full((48, 64, 3), 8 * i, np.uint8), format="rgb24")
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    names = reconstruction.extract_video_frames(path, 2.0, str(tmp_path / "frames"))
    assert names == [f"frame_{i:05d}.jpg" for i in range(6)]  # 2 a second for 3 s
    assert Image.open(tmp_path / "frames" / names[0]).size == (64, 48)
    (tmp_path / "notes.txt").write_text("not a video")
    with pytest.raises(ValueError, match="not a readable video"):
        reconstruction.extract_video_frames(str(tmp_path / "notes.txt"), 2.0, str(tmp_path / "again"))


@pytest.mark.slow
def test_the_cli_reports_bad_input_in_one_line_with_status_2(tmp_path):
    folder = _photos(tmp_path / "few", 4)
    done = subprocess.run([sys.executable, "-m", "experiments.reconstruct", f"--images={folder}",
                           f"--out={tmp_path / 'scene'}"], cwd=REPO, capture_output=True, text=True)
    assert done.returncode == 2 and "4 images" in done.stderr and "Traceback" not in done.stderr


@pytest.mark.slow
def test_rendered_photos_reconstruct_align_build_train_and_localize(tmp_path):
    """30 courtyard frames along a walk (rendered at twice the dataset's size, 0.25 m apart): at least 27
    registered in the piece used, the aligned camera centres lie within 2 % of the walk's extent of the truth
    (median), rotations within 1 degree; the scene builds, trains a few steps and localizes its test frames."""
    pytest.importorskip("pycolmap")
    from experiments import own_scene_check

    result = own_scene_check.check(str(tmp_path / "check"), frames=30, walks=1, density=3.0, upscale=2)
    report = result["report"]
    # COLMAP's threads make the pieces vary from run to run: the piece used holds at least 27 of the 30
    # (all of them in the runs here), and every frame left out is named
    assert report["images"] == 30 and report["registered"] >= 27
    assert report["registered"] + len(report["unregistered"]) == 30
    assert result["median_position_error_fraction"] < 0.02 and result["median_rotation_error_deg"] < 1.0
    assert report["units"].startswith("model units") and report["lambda_analysis"]["lam"] is not None
    scene = str(tmp_path / "check" / "scene")
    overrides = ["--config.image_size=75", "--config.model.width=0.1", "--config.batch_size=4",
                 "--config.num_train_steps=4", "--config.num_workers=0", "--config.eval_every_epochs=0",
                 "--config.progress_bar=False", "--config.cache_train_images=False"]
    workdir = str(tmp_path / "run")
    env = dict(os.environ, PYTHONPATH=REPO)
    subprocess.run([sys.executable, "-m", "experiments.train", f"--config=configs/own_scene.py:{scene}",
                    f"--workdir={workdir}", *overrides], cwd=REPO, check=True, env=env, capture_output=True)
    with open(os.path.join(workdir, "config.json")) as f:
        config = json.load(f)
    assert config["dataset"] == "colmap_scene" and config["lam"] == report["lambda_analysis"]["lam"]
    import tensorflow_datasets as tfds

    import datasets  # noqa: F401

    test = tfds.builder("colmap_scene", data_dir=os.path.join(scene, "tfds")).as_data_source("test")
    held_out = [os.path.join(scene, "images", t.decode() if isinstance(t, bytes) else t)
                for t in (e["image_path"] for e in test)]
    assert 3 <= len(held_out) <= 4  # frames 4, 12, 20, 28 of the walk, those registered
    out = str(tmp_path / "poses.csv")
    subprocess.run([sys.executable, "-m", "experiments.localize", f"--workdir={workdir}",
                    *[f"--images={p}" for p in held_out], f"--out={out}"], cwd=REPO, check=True, env=env,
                   capture_output=True)
    with open(out) as f:
        rows = f.read().strip().splitlines()
    assert len(rows) == 1 + len(held_out)
    done = subprocess.run([sys.executable, "-m", "experiments.evaluate", f"--workdir={workdir}"], cwd=REPO,
                          env=env, capture_output=True, text=True, check=True)
    assert "Position errors (labelled m) are in model units" in done.stdout  # no scale was given
    with open(os.path.join(workdir, "results.json")) as f:
        assert json.load(f)["units"].startswith("model units")
