"""datasets.frames on the prepared Shop Facade fixture (real labels) and the 7-Scenes dummy data."""

from __future__ import annotations

import pathlib
import shutil

import numpy as np
import pytest

from configs import default
from datasets import frames, sources, streams
from datasets.cambridge_landmarks import dummy_data_generation
from datasets.seven_scenes import dummy_data_generation as seven_scenes_dummy
from experiments.core import config_check

FIXTURES = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "cambridge_landmarks" / "ShopFacade"


def _file_rows(name: str) -> dict[str, list[float]]:
    """``image path -> [X Y Z W P Q R]`` read straight from the fixture label file."""
    rows = {}
    for line in (FIXTURES / name).read_text().splitlines()[3:]:
        if line.strip():
            path, *values = line.split()
            rows[path] = [float(v) for v in values]
    return rows


def test_frames_are_in_sequence_then_frame_order(pipeline_config):
    table = frames.load_poses(pipeline_config, "train")
    keys = [(int(s[3:]), f) for s, f in zip(table.sequence, table.frame)]
    assert keys == sorted(keys) and len(table) == 231


def test_raw_training_poses_are_the_file_values(pipeline_config):
    pipeline_config.validation_fraction = 0.0
    train = frames.select_frames(pipeline_config, "train")
    rows = _file_rows("dataset_train.txt")
    assert len(train) == len(rows) == 231 and train.image_path[0] == "seq2/frame00001.png"
    for path, position, orientation in zip(train.image_path, train.position, train.orientation):
        x, y, z, w, p, q, r = rows[path]
        np.testing.assert_allclose(position, [x, y, z], atol=1e-12)
        conjugate = np.array([w, -p, -q, -r]) / np.linalg.norm([w, p, q, r])  # world-to-camera -> camera-to-world
        np.testing.assert_allclose(orientation, conjugate * np.sign(conjugate[0]), atol=1e-12)
    assert train.position.dtype == np.float64 and train.sequence[0] == "seq2" and train.frame[0] == 1


def test_validation_is_the_last_fraction_of_the_ordered_training_split(pipeline_config):
    everything = frames.load_poses(pipeline_config, "train")
    train = frames.select_frames(pipeline_config, "train")
    validation = frames.select_frames(pipeline_config, "validation")
    assert (len(train), len(validation)) == (185, 46)  # floor(0.2 * 231) held out
    assert list(validation.image_path) == list(everything.image_path[-46:])
    assert list(train.image_path) == list(everything.image_path[:185])


def test_test_subset_is_the_whole_test_split(pipeline_config):
    test = frames.select_frames(pipeline_config, "test")
    assert sorted(test.image_path) == sorted(_file_rows("dataset_test.txt")) and test.split == "test"


def test_max_train_frames_keeps_evenly_spaced_frames(pipeline_config):
    everything = frames.select_frames(pipeline_config, "train")
    pipeline_config.max_train_frames = 50
    train = frames.select_frames(pipeline_config, "train")
    rows = frames.subsample_rows(185, 50)
    assert len(train) == 50 and set(np.diff(rows)) == {3, 4}  # 185 frames -> every 3.7th
    assert list(train.image_path) == list(everything.image_path[rows])
    np.testing.assert_array_equal(frames.subsample_rows(10, 4), [0, 2, 5, 7])
    np.testing.assert_array_equal(frames.subsample_rows(10, 0), np.arange(10))
    np.testing.assert_array_equal(frames.subsample_rows(10, 10), np.arange(10))


def test_validation_by_sequence_on_seven_scenes(tmp_path, pipeline_config):
    pipeline_config.dataset = "seven_scenes/chess"
    pipeline_config.data_dir = str(tmp_path)
    pipeline_config.manual_dir = str(seven_scenes_dummy.DUMMY_DIR)
    pipeline_config.validation_mode = "sequences"
    pipeline_config.validation_sequences = ("seq-02", 6)
    validation = frames.select_frames(pipeline_config, "validation")
    train = frames.select_frames(pipeline_config, "train")
    assert set(validation.sequence) == {"seq-02", "seq-06"} and set(train.sequence) == {"seq-01", "seq-04"}
    assert len(validation) == len(train) == 4
    pipeline_config.validation_sequences = ("seq-03",)
    with pytest.raises(ValueError, match=r"'seq-03' is not a sequence of the seven_scenes/chess training split "
                                         r"\(its sequences: \['seq-01', 'seq-02', 'seq-04', 'seq-06'\]\)"):
        frames.select_frames(pipeline_config, "train")


def test_train_sequence_share_keeps_whole_sequences_drawn_by_seed(tmp_path, pipeline_config, caplog):
    pipeline_config.dataset = "seven_scenes/chess"
    pipeline_config.data_dir = str(tmp_path)
    pipeline_config.manual_dir = str(seven_scenes_dummy.DUMMY_DIR)
    pipeline_config.validation_mode = "sequences"
    pipeline_config.validation_sequences = ("seq-06",)
    everything = frames.select_frames(pipeline_config, "train")  # seq-01, seq-02, seq-04: 2 frames each
    pipeline_config.train_sequence_share = 0.5
    draws = {}
    for seed in range(8):
        pipeline_config.seed = seed
        with caplog.at_level("INFO", logger="datasets.frames"):
            train = frames.select_frames(pipeline_config, "train")
        kept = sorted(set(train.sequence))
        assert len(kept) == 2 and set(kept) <= {"seq-01", "seq-02", "seq-04"}  # round(0.5 * 3) whole sequences
        assert list(train.image_path) == [p for p, s in zip(everything.image_path, everything.sequence) if s in kept]
        assert list(frames.select_frames(pipeline_config, "train").image_path) == list(train.image_path)  # by seed
        draws[seed] = tuple(kept)
    assert len(set(draws.values())) > 1  # the seeds of an ensemble train on different walks
    pipeline_config.position_normalization = "center"  # yet they regress in one target space:
    np.testing.assert_allclose(streams.training_normalization(pipeline_config, train).mean,
                               everything.position.mean(axis=0), atol=1e-12)
    assert len(frames.select_frames(pipeline_config, "train", all_sequences=True)) == len(everything)
    assert "trains on 2 of 3 training sequences" in caplog.text and "left out 1" in caplog.text
    assert set(frames.select_frames(pipeline_config, "validation").sequence) == {"seq-06"}  # validation untouched
    pipeline_config.train_sequence_share = 0.01
    assert len(set(frames.select_frames(pipeline_config, "train").sequence)) == 1  # at least one sequence
    pipeline_config.train_sequence_share = 1.0
    assert list(frames.select_frames(pipeline_config, "train").image_path) == list(everything.image_path)


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"validation_mode": "random"}, r"config.validation_mode = 'random': expected one of \('last_fraction', "),
        ({"validation_fraction": 1.0}, r"config.validation_fraction = 1.0: expected a finite number >= 0 and < 1"),
        ({"validation_mode": "sequences"}, r"validation_mode 'sequences' needs at least one sequence"),
    ],
)
def test_bad_split_settings_are_refused_by_the_config_check(overrides, message):
    config = default.get_config()
    config.update(overrides)
    with pytest.raises(ValueError, match=message):
        config_check.check(config)


def test_validation_sequences_taking_every_frame_is_an_error(pipeline_config):
    pipeline_config.validation_mode = "sequences"
    pipeline_config.validation_sequences = ("seq2",)
    with pytest.raises(ValueError, match=r"take every training frame"):
        frames.select_frames(pipeline_config, "train")


def test_validation_split_mode_needs_a_dataset_with_a_validation_split(pipeline_config):
    pipeline_config.validation_mode = "split"
    with pytest.raises(ValueError, match=r"config.validation_mode = 'split': cambridge_landmarks/shop_facade has no "
                                         r"'validation' split \(its splits: test, train\); use 'sequences' or"):
        frames.select_frames(pipeline_config, "validation")


@pytest.mark.slow
def test_validation_split_mode_reads_the_datasets_own_validation_split(tmp_path):
    """``synthetic_scene/courtyard_small`` (1.5.0): validation is the dataset's validation split, every frame
    of it, and the whole training split is trained on."""
    config = default.get_config()
    config.update(dataset="synthetic_scene/courtyard_small", data_dir=str(tmp_path), validation_mode="split")
    validation, train = frames.select_frames(config, "validation"), frames.select_frames(config, "train")
    everything = frames.load_poses(config, "train")
    assert validation.split == "validation" and len(validation) == len(frames.load_poses(config, "validation")) > 100
    assert set(validation.sequence) == {f"validation_{i:02d}" for i in range(6)}
    assert len(train) == len(everything) and list(train.image_path) == list(everything.image_path)
    assert not set(train.image_path) & set(validation.image_path)
    source = frames.data_source(config, validation.split)  # the records the pipeline reads for validation
    assert frames.text(source[int(validation.record[0])]["image_path"]) == validation.image_path[0]
    config.validation_mode = "sequences"  # the other modes still carve validation from the training split
    config.validation_sequences = ("train_01",)
    assert set(frames.select_frames(config, "validation").sequence) == {"train_01"}


def test_unknown_subset_is_an_error(pipeline_config):
    with pytest.raises(ValueError, match=r"subset: expected one of \('train', 'validation', 'test'\), got 'val'"):
        frames.select_frames(pipeline_config, "val")


@pytest.mark.slow
def test_dataset_is_prepared_from_the_manual_dir_on_first_use(tmp_path, pipeline_config, shop_facade_manual_dir):
    pipeline_config.data_dir = str(tmp_path)
    builder = frames.prepare(pipeline_config)
    assert builder.info.splits["test"].num_examples == 103
    assert pathlib.Path(builder.data_dir, "cambridge_landmarks-test.array_record-00000-of-00001").exists()
    assert len(frames.data_source(pipeline_config, "test")) == 103


def test_max_test_frames_keeps_evenly_spaced_frames_of_what_cleaning_kept(tmp_path, pipeline_config):
    """Great Court's dummy scene with 8 test lines, one of them nan: 7 kept, 3 taken evenly spaced."""
    scene = tmp_path / "manual" / "GreatCourt"
    shutil.copytree(dummy_data_generation.DUMMY_DIR / "GreatCourt", scene)
    lines = [f"seq3/frame{i:05d}.png {i}.0 30.0 1.7 0.5 0.5 -0.5 0.5" for i in range(1, 9)]
    lines[3] = "seq3/frame00004.png nan 30.0 1.7 0.5 0.5 -0.5 0.5"
    (scene / "dataset_test.txt").write_text(dummy_data_generation.HEADER + "".join(l + "\n" for l in lines))
    for i in range(1, 9):
        (scene / f"seq3/frame{i:05d}.png").write_bytes(sources.png_bytes(np.full((9, 16, 3), i, np.uint8)))
    pipeline_config.update(dataset="cambridge_landmarks/great_court", data_dir=str(tmp_path / "tfds"),
                           manual_dir=str(tmp_path / "manual"), max_test_frames=3)
    test = frames.select_frames(pipeline_config, "test")
    kept = [f"seq3/frame{i:05d}.png" for i in (1, 2, 3, 5, 6, 7, 8)]  # the nan pose is dropped by the builder
    assert list(test.image_path) == [kept[0], kept[2], kept[4]]  # subsample_rows(7, 3) = [0, 2, 4]
    pipeline_config.max_test_frames = 0
    assert list(frames.select_frames(pipeline_config, "test").image_path) == kept
