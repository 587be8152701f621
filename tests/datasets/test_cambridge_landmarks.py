"""Cambridge Landmarks builder: every config on dummy data, the real Shop Facade labels, bad inputs."""

from __future__ import annotations

import logging
import pathlib
import shutil
import sys
import zipfile

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
import tensorflow_datasets as tfds

from configs import default
from datasets import frames, streams
from datasets import points as points_lib
from datasets.cambridge_landmarks import cambridge_landmarks_dataset_builder as cambridge
from datasets.cambridge_landmarks import dummy_data_generation

sys.path.insert(0, str(pathlib.Path(__file__).parent))  # test folders are not packages
import builder_harness  # noqa: E402

DATASET = "cambridge_landmarks"
DUMMY = pathlib.Path(dummy_data_generation.DUMMY_DIR)
FIXTURES = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "cambridge_landmarks" / "ShopFacade"

globals().update(
    builder_harness.dummy_data_test_cases(
        cambridge.Builder, dummy_data_generation.EXPECTED_SPLITS, "TestCambridgeLandmarksDummyData"
    )
)


prepare = builder_harness.preparer(DATASET)
examples = builder_harness.examples


def test_dummy_data_is_what_the_generator_writes(tmp_path, monkeypatch):
    builder_harness.assert_generator_writes_the_committed_dummy_data(dummy_data_generation, tmp_path, monkeypatch)


def test_real_shop_facade_labels_give_the_official_split_sizes(shop_facade_data_dir):
    builder = tfds.builder("cambridge_landmarks/shop_facade", data_dir=shop_facade_data_dir)
    assert {k: v.num_examples for k, v in builder.info.splits.items()} == {"train": 231, "test": 103}
    assert builder.info.metadata["cleaning"]["train"]["num_dropped"] == 0
    assert builder.info.metadata["cleaning"]["test"]["num_dropped"] == 0
    first = examples(builder, "train")["seq2/frame00001.png"]
    assert first["image"].shape == (256, 455, 3)  # 16:9 upsampled so the shorter side is 256
    assert first["sequence"] == b"seq2" and first["frame"] == 1


def test_metadata_names_scene_source_conventions_and_cleaning(shop_facade_data_dir, shop_facade_manual_dir):
    meta = tfds.builder("cambridge_landmarks/shop_facade", data_dir=shop_facade_data_dir).info.metadata
    assert set(meta) == {"scene", "source", "orientation", "cleaning", "short_side", "max_abs_position", "points"}
    assert meta["scene"] == "ShopFacade" and meta["source"] == str(shop_facade_manual_dir / "ShopFacade")
    assert "camera-to-world" in meta["orientation"] and "WPQR" in meta["orientation"]
    assert set(meta["cleaning"]) == {"train", "test"}
    assert meta["short_side"] == 256 and meta["max_abs_position"] == 1e4


def test_real_shop_facade_pose_is_the_conjugate_of_the_file_quaternion(shop_facade_data_dir):
    # dataset_train.txt: seq2/frame00001.png -11.664603 -8.199192 1.947634 0.639489 0.635026 -0.309130 0.303701
    builder = tfds.builder("cambridge_landmarks/shop_facade", data_dir=shop_facade_data_dir)
    example = examples(builder, "train")["seq2/frame00001.png"]
    norm = np.sqrt(0.639489**2 + 0.635026**2 + 0.309130**2 + 0.303701**2)  # = 1.0000008...
    expected = np.array([0.639489, -0.635026, 0.309130, -0.303701]) / norm
    np.testing.assert_allclose(example["orientation"], expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(example["position"], [-11.664603, -8.199192, 1.947634], rtol=0, atol=1e-12)
    # Independent check: the stored rotation is the inverse of the file's world-to-camera rotation.
    world_to_camera = Rotation.from_quat([0.635026, -0.309130, 0.303701, 0.639489])
    w, x, y, z = example["orientation"]
    np.testing.assert_allclose(
        Rotation.from_quat([x, y, z, w]).as_matrix(), world_to_camera.inv().as_matrix(), atol=1e-9
    )


def test_every_real_shop_facade_test_pose_matches_its_label_line(shop_facade_data_dir):
    builder = tfds.builder("cambridge_landmarks/shop_facade", data_dir=shop_facade_data_dir)
    stored = examples(builder, "test")
    lines = (FIXTURES / "dataset_test.txt").read_text().splitlines()[3:]
    assert len(stored) == len(lines) == 103
    for line in lines:
        path, *numbers = line.split()
        values = np.array(numbers, float)
        q = values[3:] * [1, -1, -1, -1] / np.linalg.norm(values[3:])
        q = q if q[0] >= 0 else -q
        np.testing.assert_allclose(stored[path]["position"], values[:3], atol=1e-12)
        np.testing.assert_allclose(stored[path]["orientation"], q, atol=1e-12)


def test_great_court_far_and_nan_poses_are_dropped_and_counted(tmp_path):
    builder = prepare("great_court", tmp_path, DUMMY)
    cleaning = tfds.builder("cambridge_landmarks/great_court", data_dir=tmp_path).info.metadata["cleaning"]
    assert cleaning["train"]["num_dropped"] == 2
    dropped = {(d["line"], d["image_path"]) for d in cleaning["train"]["dropped"]}
    assert dropped == {(5, "seq1/frame00002.png"), (7, "seq2/frame00001.png")}
    reasons = " ".join(d["reason"] for d in cleaning["train"]["dropped"])
    assert "> 10000 m" in reasons and "non-finite" in reasons
    assert set(examples(builder, "train")) == {"seq1/frame00001.png", "seq1/frame00003.png", "seq2/frame00002.png"}


def test_st_marys_non_unit_quaternions_are_normalised_and_counted(tmp_path):
    builder = prepare("st_marys_church", tmp_path, DUMMY)
    cleaning = builder.info.metadata["cleaning"]
    assert cleaning["train"]["num_renormalised_quaternions"] == 2  # norms 1.04496 and 1.045
    assert cleaning["test"]["num_renormalised_quaternions"] == 1
    assert cleaning["train"]["max_quaternion_norm_error"] == pytest.approx(0.045, abs=1e-9)
    for split in ("train", "test"):
        for example in examples(builder, split).values():
            assert np.linalg.norm(example["orientation"]) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(examples(builder, "train")["seq1/frame00002.png"]["orientation"], [1, 0, 0, 0])


def test_street_folders_and_negative_w_quaternion(tmp_path):
    builder = prepare("street", tmp_path, DUMMY)
    train = examples(builder, "train")
    assert {e["sequence"].decode() for e in train.values()} == {"img_east", "img_north", "img_south", "img_west"}
    test = examples(builder, "test")
    assert {e["sequence"].decode() for e in test.values()} == {"img"}
    # file: W P Q R = -1.005 1.005 -1.005 1.005 (norm 2.01, w < 0) -> conjugate / norm, then w >= 0
    np.testing.assert_allclose(test["img/frame00001.png"]["orientation"], [0.5, 0.5, -0.5, 0.5], atol=1e-12)
    assert builder.info.metadata["source"].endswith("Street.zip:Street/")


def test_official_url_is_downloaded_when_the_manual_dir_is_empty(tmp_path):
    shutil.copytree(DUMMY / "ShopFacade", tmp_path / "extracted" / "ShopFacade")
    builder, urls = builder_harness.prepare_with_download(DATASET, "shop_facade", tmp_path, tmp_path / "extracted")
    assert urls == ["https://www.repository.cam.ac.uk/bitstream/handle/1810/251336/ShopFacade.zip"]
    assert builder.info.splits["train"].num_examples == 3


def test_failed_download_points_to_the_manual_instructions(tmp_path):
    with pytest.raises(RuntimeError, match=r"Could not download .*KingsCollege\.zip.*host unreachable.*manual"):
        builder_harness.prepare_with_download(DATASET, "kings_college", tmp_path, ConnectionError("host unreachable"))


def _zip_folder(folder: pathlib.Path, target: pathlib.Path, prefix: str) -> None:
    with zipfile.ZipFile(target, "w") as archive:
        for path in sorted(folder.rglob("*")):
            if path.is_file():
                archive.write(path, f"{prefix}/{path.relative_to(folder)}")


def test_zip_of_another_scene_is_an_error_naming_the_zip(tmp_path):
    manual = tmp_path / "manual"
    manual.mkdir()
    _zip_folder(DUMMY / "ShopFacade", manual / "OldHospital.zip", "ShopFacade")
    with pytest.raises(ValueError, match=r"OldHospital\.zip: expected the Cambridge Landmarks scene 'OldHospital'.*"
                                         r"'ShopFacade'.*another scene"):
        prepare("old_hospital", tmp_path / "data", manual)


def test_manual_folder_without_label_files_is_an_error(tmp_path):
    (tmp_path / "manual" / "ShopFacade" / "seq1").mkdir(parents=True)
    with pytest.raises(ValueError, match=r"ShopFacade: expected an extracted Cambridge Landmarks 'ShopFacade' folder"
                                         r" holding \['dataset_test.txt', 'dataset_train.txt'\]"):
        prepare("shop_facade", tmp_path / "data", tmp_path / "manual")


def test_missing_image_is_an_error_naming_label_file_and_line(tmp_path):
    shutil.copytree(DUMMY / "ShopFacade", tmp_path / "manual" / "ShopFacade")
    (tmp_path / "manual" / "ShopFacade" / "seq2" / "frame00002.png").unlink()
    with pytest.raises(ValueError, match=r"dataset_train\.txt line 5: image 'seq2/frame00002\.png' not found "
                                         r"\(expected .*ShopFacade/seq2/frame00002\.png\)"):
        prepare("shop_facade", tmp_path / "data", tmp_path / "manual")


def test_unparseable_label_line_is_an_error_naming_file_and_line(tmp_path):
    scene = tmp_path / "manual" / "ShopFacade"
    shutil.copytree(DUMMY / "ShopFacade", scene)
    text = (scene / "dataset_test.txt").read_text().replace("0.712261", "0.71x261")
    (scene / "dataset_test.txt").write_text(text)
    with pytest.raises(ValueError, match=r"dataset_test\.txt line 4: cannot parse numbers .*0\.71x261"):
        prepare("shop_facade", tmp_path / "data", tmp_path / "manual")


def test_corrupt_image_is_an_error_naming_the_image(tmp_path):
    scene = tmp_path / "manual" / "ShopFacade"
    shutil.copytree(DUMMY / "ShopFacade", scene)
    (scene / "seq1" / "frame00001.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match=r"seq1/frame00001\.png \(.*dataset_test\.txt line 4\): not a readable image"):
        prepare("shop_facade", tmp_path / "data", tmp_path / "manual")


@pytest.mark.slow
def test_scene_without_reconstruction_nvm_is_built_without_points_and_refused_where_points_are_needed(
        tmp_path, caplog):
    scene = tmp_path / "manual" / "ShopFacade"
    shutil.copytree(DUMMY / "ShopFacade", scene)
    (scene / cambridge.RECONSTRUCTION).unlink()
    with caplog.at_level(logging.WARNING):
        prepare("shop_facade", tmp_path / "data", tmp_path / "manual")
    warnings = [r.getMessage() for r in caplog.records
                if r.levelno == logging.WARNING and cambridge.RECONSTRUCTION in r.getMessage()]
    assert len(warnings) == 1
    assert "without 3D points" in warnings[0] and "point-cloud check" in warnings[0] and "reprojection loss" in warnings[0]

    config = default.get_config()
    config.update(dataset="cambridge_landmarks/shop_facade", data_dir=str(tmp_path / "data"),
                  manual_dir=str(tmp_path / "manual"), image_size=64, batch_size=1, num_workers=0)
    builder = frames.prepare(config)  # read back from disk
    assert builder.info.metadata["points"] == points_lib.NO_POINTS == "none"
    assert {k: v.num_examples for k, v in builder.info.splits.items()} == dummy_data_generation.EXPECTED_SPLITS[
        "shop_facade"]
    for split in ("train", "test"):
        for example in examples(builder, split).values():
            assert not example["points_valid"].any() and not example["points"].any()
            assert np.isnan(example["intrinsics"][:2]).all()  # no focal length is known
    assert not (pathlib.Path(builder.data_dir) / "scene_points.npz").exists()

    refusal = (r"cambridge_landmarks/shop_facade: {purpose} needs the scene's 3D points, but its metadata says "
               r"points 'none': .*ShopFacade/reconstruction\.nvm is missing: add .*then rebuild the dataset "
               r"\(delete .*data.* and prepare it again\)")
    with pytest.raises(ValueError, match=refusal.format(purpose="the scene's point cloud")):
        points_lib.load_scene_points(builder)
    config.loss = "reprojection"
    with pytest.raises(ValueError, match=refusal.format(purpose="config.loss = 'reprojection'")):
        streams.make_train_dataset(config, process_index=0, process_count=1)
    config.loss = "motor_mse"  # a run that needs no points trains on it
    batch = next(iter(streams.make_train_dataset(config, process_index=0, process_count=1)[0]))
    assert not batch["points_valid"].any()
