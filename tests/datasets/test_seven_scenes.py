"""7-Scenes builder: every config on dummy data in the official nested-zip layouts, poses, bad inputs."""

from __future__ import annotations

import pathlib
import shutil
import sys
import zipfile

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
import tensorflow_datasets as tfds

from datasets.seven_scenes import dummy_data_generation
from datasets.seven_scenes import seven_scenes_dataset_builder as seven_scenes

sys.path.insert(0, str(pathlib.Path(__file__).parent))  # test folders are not packages
import builder_harness  # noqa: E402

DATASET = "seven_scenes"
DUMMY = pathlib.Path(dummy_data_generation.DUMMY_DIR)

globals().update(
    builder_harness.dummy_data_test_cases(
        seven_scenes.Builder, dummy_data_generation.EXPECTED_SPLITS, "TestSevenScenesDummyData"
    )
)


prepare = builder_harness.preparer(DATASET)
examples = builder_harness.examples


def test_dummy_data_is_what_the_generator_writes(tmp_path, monkeypatch):
    builder_harness.assert_generator_writes_the_committed_dummy_data(dummy_data_generation, tmp_path, monkeypatch)


def test_pose_files_use_the_official_exponent_notation():
    assert dummy_data_generation.official_number(0.99935108) == "9.9935108e-001"
    assert dummy_data_generation.official_number(0.0) == "0.0000000e+000"
    with zipfile.ZipFile(DUMMY / "chess.zip") as outer:
        with zipfile.ZipFile(outer.open("chess/seq-01.zip")) as inner:
            assert "seq-01/Thumbs.db" in inner.namelist()
            first_row = inner.read("seq-01/frame-000000.pose.txt").decode().splitlines()[0]
    assert first_row.endswith("\t") and "e-001" in first_row


@pytest.fixture(scope="module")
def redkitchen(tmp_path_factory) -> tfds.core.DatasetBuilder:
    """redkitchen prepared from dummy_data/, reloaded from disk (so its metadata is what was written)."""
    data_dir = tmp_path_factory.mktemp("redkitchen")
    prepare("redkitchen", data_dir, DUMMY)
    return tfds.builder("seven_scenes/redkitchen", data_dir=data_dir)


def test_redkitchen_reads_two_digit_sequence_numbers(redkitchen):
    assert redkitchen.info.metadata["sequences"] == {
        "train": ["seq-01", "seq-02", "seq-05", "seq-07", "seq-08", "seq-11", "seq-13"],
        "test": ["seq-03", "seq-04", "seq-06", "seq-12", "seq-14"],
    }
    test = examples(redkitchen, "test")
    assert {e["sequence"].decode() for e in test.values()} == {"seq-03", "seq-04", "seq-06", "seq-12", "seq-14"}
    assert "seq-12/frame-000001.color.png" in test


def test_metadata_names_scene_source_sequences_conventions_and_cleaning(redkitchen):
    meta = redkitchen.info.metadata
    assert set(meta) == {"scene", "source", "sequences", "orientation", "cleaning", "short_side", "max_abs_position",
                         "points"}
    assert meta["scene"] == "redkitchen" and meta["source"].endswith("redkitchen.zip:redkitchen/")
    assert "camera-to-world" in meta["orientation"]
    assert meta["cleaning"]["train"]["num_dropped"] == meta["cleaning"]["test"]["num_dropped"] == 0
    assert meta["short_side"] == 256 and meta["max_abs_position"] == 1e4


@pytest.mark.parametrize("scene", ["chess", "heads", "fire"])  # zip of zips, folder of zips, extracted folders
def test_poses_match_the_camera_to_world_matrices(tmp_path, scene):
    builder = prepare(scene, tmp_path, DUMMY)
    for split in ("train", "test"):
        for path, example in examples(builder, split).items():
            sequence, frame = int(path[4:6]), int(path[13:19])
            matrix = dummy_data_generation.pose_matrix(sequence, frame)
            w, x, y, z = example["orientation"]
            assert w >= 0
            np.testing.assert_allclose(Rotation.from_quat([x, y, z, w]).as_matrix(), matrix[:3, :3], atol=1e-7)
            np.testing.assert_allclose(example["position"], matrix[:3, 3], atol=1e-7)
            assert example["image"].shape == (256, 341, 3)
            assert example["sequence"].decode() == path[:6] and example["frame"] == frame


def test_official_url_is_downloaded_when_the_manual_dir_is_empty(tmp_path):
    shutil.copytree(DUMMY / "heads", tmp_path / "extracted" / "heads")
    builder, urls = builder_harness.prepare_with_download(DATASET, "heads", tmp_path, tmp_path / "extracted")
    assert urls == ["http://download.microsoft.com/download/2/8/5/28564B23-0828-408F-8631-23B1EFF1DAC8/heads.zip"]
    assert builder.info.splits["train"].num_examples == 2


def test_failed_download_points_to_the_manual_instructions(tmp_path):
    with pytest.raises(RuntimeError, match=r"Could not download .*/chess\.zip.*host unreachable.*7-Scenes' page"):
        builder_harness.prepare_with_download(DATASET, "chess", tmp_path, ConnectionError("host unreachable"))


def _copy_heads(tmp_path: pathlib.Path) -> pathlib.Path:
    scene = tmp_path / "manual" / "heads"
    shutil.copytree(DUMMY / "heads", scene)
    return scene


def _rewrite_sequence(zip_path: pathlib.Path, edit) -> None:
    """Rewrites ``zip_path`` with ``edit({name: bytes})`` applied to its members."""
    with zipfile.ZipFile(zip_path) as archive:
        files = {info.filename: archive.read(info) for info in archive.infolist()}
    files = edit(files)
    with zipfile.ZipFile(zip_path, "w") as archive:
        for name, data in files.items():
            archive.writestr(name, data)


def test_split_file_naming_a_missing_sequence_is_an_error(tmp_path):
    scene = _copy_heads(tmp_path)
    (scene / "TestSplit.txt").write_text("sequence1\nsequence9\n")
    with pytest.raises(ValueError, match=r"TestSplit\.txt line 2: names sequence 9, but neither .*seq-09\.zip nor "
                                         r"the folder .*seq-09/ exists"):
        prepare("heads", tmp_path / "data", tmp_path / "manual")


def test_malformed_split_line_is_an_error_naming_file_and_line(tmp_path):
    scene = _copy_heads(tmp_path)
    (scene / "TrainSplit.txt").write_text("sequence2\nseq3\n")
    with pytest.raises(ValueError, match=r"TrainSplit\.txt line 2: expected 'sequence<N>' .*got 'seq3'"):
        prepare("heads", tmp_path / "data", tmp_path / "manual")


def test_manual_folder_without_split_files_is_an_error(tmp_path):
    (tmp_path / "manual" / "heads" / "seq-01").mkdir(parents=True)
    with pytest.raises(ValueError, match=r"heads: expected an extracted 7-Scenes 'heads' folder holding "
                                         r"\['TestSplit.txt', 'TrainSplit.txt'\] and seq-XX.zip"):
        prepare("heads", tmp_path / "data", tmp_path / "manual")


def test_zip_of_another_scene_is_an_error_naming_the_zip(tmp_path):
    manual = tmp_path / "manual"
    manual.mkdir()
    shutil.copy(DUMMY / "stairs.zip", manual / "chess.zip")
    with pytest.raises(ValueError, match=r"chess\.zip: expected the 7-Scenes scene 'chess'.*\['stairs'\].*another"):
        prepare("chess", tmp_path / "data", manual)


def test_sequence_zip_holding_another_sequence_is_an_error(tmp_path):
    scene = _copy_heads(tmp_path)
    shutil.copy(scene / "seq-01.zip", scene / "seq-02.zip")
    with pytest.raises(ValueError, match=r"seq-02\.zip: expected a folder 'seq-02/' .*found \['seq-01'\]"):
        prepare("heads", tmp_path / "data", tmp_path / "manual")


def test_missing_pose_file_is_an_error_naming_the_frame(tmp_path):
    scene = _copy_heads(tmp_path)
    _rewrite_sequence(
        scene / "seq-02.zip", lambda files: {k: v for k, v in files.items() if k != "seq-02/frame-000001.pose.txt"}
    )
    with pytest.raises(ValueError, match=r"seq-02\.zip:seq-02/frame-000001\.color\.png: expected its pose file "
                                         r".*frame-000001\.pose\.txt, missing"):
        prepare("heads", tmp_path / "data", tmp_path / "manual")


def test_malformed_pose_file_is_an_error_naming_the_file(tmp_path):
    scene = _copy_heads(tmp_path)

    def truncate(files):
        files["seq-01/frame-000000.pose.txt"] = b"1 0 0 0\n0 1 0 0\n0 0 1 0\n"
        return files

    _rewrite_sequence(scene / "seq-01.zip", truncate)
    with pytest.raises(ValueError, match=r"seq-01/frame-000000\.pose\.txt: expected a 4x4 camera-to-world matrix "
                                         r"\(4 lines of 4 numbers\), got rows of \[4, 4, 4\] numbers"):
        prepare("heads", tmp_path / "data", tmp_path / "manual")


def test_non_finite_pose_is_dropped_logged_and_counted(tmp_path, caplog):
    scene = _copy_heads(tmp_path)

    def poison(files):
        files["seq-02/frame-000000.pose.txt"] = b"1 0 0 -inf\n0 1 0 0\n0 0 1 0\n0 0 0 1\n"
        return files

    _rewrite_sequence(scene / "seq-02.zip", poison)
    with caplog.at_level("WARNING"):
        builder = prepare("heads", tmp_path / "data", tmp_path / "manual")
    assert builder.info.splits["train"].num_examples == 1
    cleaning = tfds.builder("seven_scenes/heads", data_dir=tmp_path / "data").info.metadata["cleaning"]
    assert cleaning["train"]["num_dropped"] == 1 and cleaning["test"]["num_dropped"] == 0
    assert cleaning["train"]["dropped"][0]["image_path"] == "seq-02/frame-000000.color.png"
    assert "non-finite" in cleaning["train"]["dropped"][0]["reason"]
    assert any("seq-02/frame-000000.pose.txt" in r.getMessage() for r in caplog.records)


def test_stored_intrinsics_are_the_colour_cameras_525_px_not_the_depth_cameras_585(redkitchen):
    """Version 1.3.0: ``intrinsics`` belong to the stored colour image (focal 525 px, principal point (320,
    240) at 640x480), scaled to 341x256 with pixel centres kept (u -> (u + 0.5) s - 0.5), by hand."""
    sx, sy = 341 / 640, 256 / 480
    colour = [525 * sx, 525 * sy, 320.5 * sx - 0.5, 240.5 * sy - 0.5]
    depth = [585 * sx, 585 * sy, 320.5 * sx - 0.5, 240.5 * sy - 0.5]
    assert str(redkitchen.version) == "1.3.0" and "intrinsics" in seven_scenes.Builder.RELEASE_NOTES["1.3.0"]
    for split in ("train", "test"):
        for path, example in examples(redkitchen, split).items():
            assert example["image"].shape == (256, 341, 3)
            np.testing.assert_allclose(example["intrinsics"], colour, rtol=1e-6, err_msg=path)
            assert abs(example["intrinsics"][0] - depth[0]) > 30 and abs(example["intrinsics"][1] - depth[1]) > 30
    assert "525" in redkitchen.info.metadata["points"]["intrinsics"]
    assert "585" in redkitchen.info.metadata["points"]["source"]  # the depth camera still back-projects the points
