"""The ``colmap_scene`` builder on COLMAP models made by pycolmap's synthetic dataset (no SfM run): poses,
names, splits, points and intrinsics against pycolmap's own projection, and the refusals."""

from __future__ import annotations

import io
import os

import numpy as np
import pytest
import tensorflow_datasets as tfds
from PIL import Image

pycolmap = pytest.importorskip("pycolmap", reason="pycolmap is in the test extra: pip install -e '.[test]'")

import datasets  # noqa: E402,F401  (registers the builders)
from datasets import features as features_lib  # noqa: E402
from datasets.colmap_scene import colmap_model  # noqa: E402
from datasets.colmap_scene import colmap_scene_dataset_builder as csb  # noqa: E402

W, H = 640, 480


def make_scene(root, frames=16, seed=1, model="PINHOLE", folders=("walk1", "walk2")):
    """A scene directory: pycolmap's synthetic model (renamed into ``folders``) and a JPEG per image."""
    pycolmap.set_random_seed(seed)
    options = pycolmap.SyntheticDatasetOptions()
    options.camera_model_id = getattr(pycolmap.CameraModelId, model)
    options.camera_params = [500.0, 510.0, 320.0, 240.0] if model == "PINHOLE" else [500.0, 320.0, 240.0, 0.05]
    options.camera_width, options.camera_height = W, H
    options.num_rigs, options.num_frames_per_rig, options.num_points3D = 1, frames, 400
    rec = pycolmap.synthesize_dataset(options)
    for i, image in enumerate(sorted(rec.images.values(), key=lambda im: im.image_id)):
        image.name = f"{folders[i % len(folders)]}/img{i // len(folders):03d}.jpg"
        path = os.path.join(root, "images", image.name)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        Image.fromarray(np.full((H, W, 3), 40 + 10 * i, np.uint8)).save(path, quality=95)
    os.makedirs(os.path.join(root, "sparse", "0"))
    rec.write(os.path.join(root, "sparse", "0"))
    return rec


def prepare(scene, data_dir, config="default"):
    builder = tfds.builder(f"colmap_scene/{config}", data_dir=str(data_dir))
    builder.download_and_prepare(download_config=tfds.download.DownloadConfig(manual_dir=str(scene)))
    return builder


def examples(builder):
    return {split: list(builder.as_data_source(split=split, decoders={"image": tfds.decode.SkipDecoding()}))
            for split in ("train", "test")}


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    root = tmp_path_factory.mktemp("scene")
    rec = make_scene(root)
    builder = tfds.builder("colmap_scene", data_dir=str(tmp_path_factory.mktemp("tfds")))
    builder.download_and_prepare(download_config=tfds.download.DownloadConfig(manual_dir=str(root)))
    return root, rec, builder, examples(builder)


def test_the_default_config_splits_every_registered_image_once_by_every_eighth_frame(prepared):
    _, rec, builder, ex = prepared
    names = [e["image_path"].decode() for split in ex.values() for e in split]
    assert sorted(names) == sorted(im.name for im in rec.images.values())
    test = {e["image_path"].decode() for e in ex["test"]}
    assert test == {f"walk{w}/img004.jpg" for w in (1, 2)}  # frames k // 2 = 4 of each sequence (8 each)
    assert builder.info.metadata["split"]["rule"] == "every_k" and builder.info.metadata["split"]["k"] == 8
    assert {e["sequence"].decode() for e in ex["train"]} == {"walk1", "walk2"}
    assert builder.info.metadata["units"].startswith("model units")  # no report with a scale: not metres


def test_poses_are_camera_to_world_and_points_project_where_colmap_observed_them(prepared):
    _, rec, _, ex = prepared
    by_name = {im.name: im for im in rec.images.values()}
    camera = next(iter(rec.cameras.values()))
    for e in ex["train"] + ex["test"]:
        image = by_name[e["image_path"].decode()]
        np.testing.assert_allclose(e["position"], image.projection_center(), atol=1e-9)
        stored = Image.open(io.BytesIO(e["image"])).size
        assert min(stored) == features_lib.SHORT_SIDE
        valid = e["points_valid"]
        assert valid.sum() == features_lib.POINTS_PER_FRAME  # 400 points, all seen: 128 sampled
        points = e["points"][valid].astype(np.float64)
        # camera coordinates from the stored label (camera-to-world) against pycolmap's world-to-camera
        from scipy.spatial.transform import Rotation

        w, x, y, z = e["orientation"]
        r = Rotation.from_quat([x, y, z, w]).as_matrix()
        ours = (points - e["position"]) @ r
        theirs = np.array([image.cam_from_world() * p for p in points])
        np.testing.assert_allclose(ours, theirs, atol=1e-4)
        fx, fy, cx, cy = e["intrinsics"]
        uv = np.stack([fx * ours[:, 0] / ours[:, 2] + cx, fy * ours[:, 1] / ours[:, 2] + cy], -1)
        colmap_uv = np.array([camera.img_from_cam(c) for c in theirs])  # COLMAP: pixel centres at +0.5
        sx, sy = stored[0] / W, stored[1] / H
        np.testing.assert_allclose(uv, colmap_uv * [sx, sy] - 0.5, atol=1e-2)
        observed = np.array([p.xy for p in image.points2D if p.has_point3D()]) * [sx, sy]
        assert np.all(np.ptp(uv, axis=0) > 0.8 * np.ptp(observed, axis=0))  # spread over what the image sees


def test_a_test_list_and_whole_sequences_are_split_rules_recorded_in_the_metadata(tmp_path):
    make_scene(tmp_path / "scene")
    (tmp_path / "scene" / csb.TEST_LIST).write_text("walk1/img000.jpg\nwalk2/img007.jpg\n")
    listed = prepare(tmp_path / "scene", tmp_path / "a")  # default config: the list is used when present
    assert {e["image_path"].decode() for e in examples(listed)["test"]} == {"walk1/img000.jpg", "walk2/img007.jpg"}
    assert listed.info.metadata["split"]["rule"] == "test_list"
    (tmp_path / "scene" / csb.TEST_SEQUENCES).write_text("walk2\n")
    by_sequence = prepare(tmp_path / "scene", tmp_path / "b", "sequences")
    assert {e["sequence"].decode() for e in examples(by_sequence)["test"]} == {"walk2"}
    assert {e["sequence"].decode() for e in examples(by_sequence)["train"]} == {"walk1"}


def test_a_test_list_naming_an_unknown_image_is_refused_by_file(tmp_path):
    make_scene(tmp_path / "scene")
    (tmp_path / "scene" / csb.TEST_LIST).write_text("walk1/nope.jpg\n")
    with pytest.raises(ValueError, match=r"test_list.txt: 1 names are not registered images"):
        prepare(tmp_path / "scene", tmp_path / "tfds")


def test_a_second_scene_in_the_same_data_dir_is_refused_naming_the_first(tmp_path):
    make_scene(tmp_path / "one", seed=1)
    make_scene(tmp_path / "two", seed=2)
    prepare(tmp_path / "one", tmp_path / "tfds")
    with pytest.raises(ValueError, match=r"prepared from model \w+ of .*one, but .*two now holds model \w+ .*data_dir"):
        prepare(tmp_path / "two", tmp_path / "tfds")
    from datasets import frames
    from configs import default

    config = default.get_config()
    config.update(dataset="colmap_scene", data_dir=str(tmp_path / "tfds"), manual_dir=str(tmp_path / "two"))
    with pytest.raises(ValueError, match="give another --config.data_dir") as refused:
        frames.prepare(config)
    assert "\n" not in str(refused.value)  # one line, with the fix
    prepare(tmp_path / "one", tmp_path / "tfds")  # the same scene again is fine


def test_a_camera_with_distortion_is_refused_with_the_fix(tmp_path):
    make_scene(tmp_path / "scene", model="SIMPLE_RADIAL")
    with pytest.raises(ValueError, match=r"SIMPLE_RADIAL, expected one of \('PINHOLE', 'SIMPLE_PINHOLE'\): undistort"):
        prepare(tmp_path / "scene", tmp_path / "tfds")


def test_a_scene_directory_without_a_model_says_how_to_make_one(tmp_path):
    (tmp_path / "scene" / "images").mkdir(parents=True)
    with pytest.raises(FileNotFoundError, match=r"no COLMAP model .* python -m experiments.reconstruct"):
        prepare(tmp_path / "scene", tmp_path / "tfds")


def test_frame_numbers_count_in_natural_order_within_each_sequence():
    numbers = csb.frame_numbers(["a/f10.jpg", "a/f2.jpg", "b/f1.jpg", "top.jpg"])
    assert numbers == {"a/f2.jpg": 0, "a/f10.jpg": 1, "b/f1.jpg": 0, "top.jpg": 0}
    assert csb.sequence_of("top.jpg") == colmap_model.IMAGES_DIR
