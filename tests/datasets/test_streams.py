"""datasets.streams on the prepared Shop Facade fixture (real labels, generated images)."""

from __future__ import annotations

import json
import math
import pathlib

import numpy as np
from PIL import Image
import pytest

import motor_oracle
from configs import default
from datasets import features, frames, sources, streams, targets, transforms
from datasets.cambridge_landmarks import dummy_data_generation
from experiments.core import config_check

TRAIN_KEYS = {"image", "motor", "target_position", "position", "orientation", "points", "points_valid", "intrinsics"}
K = features.POINTS_PER_FRAME


def labelled_frames(config, split: str) -> int:
    """Frames the fixture's ``dataset_<split>.txt`` lists (the real Shop Facade labels; cleaning keeps all)."""
    lines = (pathlib.Path(config.manual_dir) / "ShopFacade" / f"dataset_{split}.txt").read_text().splitlines()
    return sum(1 for line in lines[3:] if line.strip())


def validation_frames(config) -> int:
    """Frames ``validation_mode = "last_fraction"`` holds out of the labelled training frames."""
    return math.floor(labelled_frames(config, "train") * config.validation_fraction)


def training_frames(config) -> int:
    """Training frames of the fixture: the labelled ones less the validation part (no max_train_frames)."""
    return labelled_frames(config, "train") - validation_frames(config)


def stored_size(config) -> tuple[int, int]:
    """``(W, H)`` of the stored frames: a fixture image resized to the stored short side."""
    first = next((pathlib.Path(config.manual_dir) / "ShopFacade").glob("seq*/*.png"))
    return sources.resized_size(*Image.open(first).size, features.SHORT_SIDE)


def train_iterator(config, process_index=0, process_count=1):
    dataset, _ = streams.make_train_dataset(config, process_index=process_index, process_count=process_count)
    return iter(dataset)


def take(iterator, count: int) -> list[dict]:
    return [next(iterator) for _ in range(count)]


def assert_batches_equal(a: list[dict], b: list[dict]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.keys() == y.keys()
        for key in x:
            np.testing.assert_array_equal(x[key], y[key], err_msg=key)


def test_training_batches_have_the_documented_format(pipeline_config):
    dataset, info = streams.make_train_dataset(pipeline_config, process_index=0, process_count=1)
    batch = next(iter(dataset))
    shapes = {k: (v.shape, v.dtype) for k, v in batch.items()}
    b, s = pipeline_config.batch_size, pipeline_config.image_size
    assert shapes == {
        "image": ((b, s, s, 3), np.float32),
        "motor": ((b, 8), np.float32),
        "target_position": ((b, 3), np.float32),
        "position": ((b, 3), np.float32),
        "orientation": ((b, 4), np.float32),
        "points": ((b, K, 3), np.float32),
        "points_valid": ((b, K), np.float32),
        "intrinsics": ((b, 4), np.float32),
    }
    assert -1.0 <= batch["image"].min() < batch["image"].max() <= 1.0
    n = training_frames(pipeline_config)
    assert (info.num_frames, info.steps_per_epoch, info.local_batch_size) == (n, n // b, b)


@pytest.mark.slow
def test_training_labels_are_the_motors_of_the_normalised_poses(pipeline_config):
    pipeline_config.lam = 3.5
    train = frames.select_frames(pipeline_config, "train")
    mean = train.position.mean(axis=0)
    scale = np.sqrt(np.mean(np.sum((train.position - mean) ** 2, axis=-1)))  # center_scale, by hand
    for batch in take(train_iterator(pipeline_config), 2):
        np.testing.assert_allclose(batch["target_position"], (batch["position"] - mean) / scale, atol=1e-5)
        for k in range(len(batch["motor"])):
            expected = motor_oracle.motor(batch["target_position"][k], batch["orientation"][k], 3.5)
            np.testing.assert_allclose(batch["motor"][k], expected, atol=2e-6)
        np.testing.assert_allclose(np.linalg.norm(batch["orientation"], axis=-1), 1.0, atol=1e-6)


def test_each_training_image_comes_with_its_own_pose(pipeline_config):
    # "paper" preprocessing has no random crop: the batch image must be the stored JPEG of the labelled frame.
    pipeline_config.preprocessing = "paper"
    train = frames.select_frames(pipeline_config, "train")
    source = frames.data_source(pipeline_config, "train")
    transform = transforms.ImageTransform(pipeline_config.image_size, "paper", 0.0, train=False)
    batch = next(train_iterator(pipeline_config))
    for image, position in zip(batch["image"], batch["position"]):
        (row,) = np.flatnonzero(np.all(np.abs(train.position - position) < 1e-5, axis=-1))
        np.testing.assert_array_equal(image, transform(source[int(train.record[row])]["image"], None))


def test_resumed_iterator_yields_exactly_the_remaining_batches(pipeline_config):
    pipeline_config.color_jitter = 0.2
    iterator = train_iterator(pipeline_config)
    take(iterator, 3)
    state = json.loads(json.dumps(iterator.get_state()))  # checkpoints store it as JSON
    expected = take(iterator, 4)
    resumed = train_iterator(pipeline_config)
    resumed.set_state(state)
    assert_batches_equal(take(resumed, 4), expected)


@pytest.mark.slow
def test_resume_is_exact_with_worker_processes(pipeline_config):
    pipeline_config.num_workers = 1
    pipeline_config.max_train_frames = 64
    steps = pipeline_config.max_train_frames // pipeline_config.batch_size
    before, after = steps - 3, 4  # the batches after the checkpoint cross the epoch boundary
    iterator = train_iterator(pipeline_config)
    take(iterator, before)
    state = iterator.get_state()
    expected = take(iterator, after)
    resumed = train_iterator(pipeline_config)
    resumed.set_state(state)
    got = take(resumed, after)
    iterator.close()
    resumed.close()
    pipeline_config.num_workers = 0
    assert_batches_equal(got, expected)
    workerless = take(train_iterator(pipeline_config), before + after)[before:]
    assert_batches_equal(workerless, expected)  # workers change nothing


@pytest.mark.slow
def test_cached_training_stream_is_bitwise_the_uncached_one_and_decodes_each_frame_once(
    pipeline_config, monkeypatch
):
    pipeline_config.preprocessing = "paper"
    pipeline_config.max_train_frames = 64
    frames_per_epoch, epochs = pipeline_config.max_train_frames, pipeline_config.num_epochs
    steps = frames_per_epoch // pipeline_config.batch_size
    calls = []
    original = transforms.ImageTransform.__call__
    original_train_transform = transforms.train_transform
    ours = set()  # ids of the transforms this test's iterators build: earlier tests' iterators may still
    # have read threads decoding ahead in the background, and those calls must not count here

    def tracking_train_transform(config):
        transform = original_train_transform(config)
        ours.add(id(transform))
        return transform

    def counting(self, *args, **kwargs):
        if id(self) in ours:
            calls.append(1)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(transforms, "train_transform", tracking_train_transform)
    monkeypatch.setattr(transforms.ImageTransform, "__call__", counting)
    plain = take(train_iterator(pipeline_config), epochs * steps)
    assert len(calls) == epochs * frames_per_epoch
    calls.clear()
    pipeline_config.cache_train_images = True
    cached_iterator = train_iterator(pipeline_config)
    cached = take(cached_iterator, epochs * steps)
    # The second epoch comes from the cache. grain's 2 read threads work up to 2 batches ahead, so a frame
    # of early epoch 2 may be asked for while its epoch-1 decode is still running, and decoded twice.
    assert frames_per_epoch <= len(calls) <= frames_per_epoch + 2 * pipeline_config.batch_size
    assert_batches_equal(cached, plain)
    state = cached_iterator.get_state()  # resuming a cached stream (cache empty again) is exact too
    pipeline_config.num_epochs = epochs + 1
    resumed = train_iterator(pipeline_config)
    resumed.set_state(state)
    pipeline_config.cache_train_images = False
    assert_batches_equal(take(resumed, steps), take(train_iterator(pipeline_config), (epochs + 1) * steps)[-steps:])


@pytest.mark.parametrize("preprocessing, jitter", [("inception", 0.0), ("paper", 0.2)])
def test_caching_a_random_training_transform_is_refused_by_the_config_check(preprocessing, jitter):
    config = default.get_config()
    config.update(preprocessing=preprocessing, color_jitter=jitter, cache_train_images=True)
    with pytest.raises(ValueError, match=r"config.cache_train_images = True needs a deterministic training transform"):
        config_check.check(config)


def test_every_epoch_is_a_new_permutation_of_full_batches(pipeline_config):
    dataset, info = streams.make_train_dataset(pipeline_config, process_index=0, process_count=1)
    batches = list(dataset)
    b, num_epochs = pipeline_config.batch_size, pipeline_config.num_epochs
    steps = training_frames(pipeline_config) // b
    assert len(batches) == info.num_epochs * info.steps_per_epoch == num_epochs * steps
    assert all(len(x["position"]) == b for x in batches)  # the remainder of each epoch is dropped
    epochs = [np.concatenate([x["position"] for x in batches[e * steps : (e + 1) * steps]]) for e in range(num_epochs)]
    for positions in epochs:
        assert len(np.unique(positions, axis=0)) == steps * b  # no frame twice in an epoch
    assert not np.array_equal(epochs[0], epochs[1])
    pipeline_config.seed = 8
    other = next(iter(streams.make_train_dataset(pipeline_config, process_index=0, process_count=1)[0]))
    assert not np.array_equal(other["position"], batches[0]["position"])


def test_neighbouring_seeds_do_not_share_epoch_orders(pipeline_config):
    # grain seeds epoch e of a shuffle with seed + e; the derived seeds keep seed 7's second epoch from
    # being seed 8's first.
    seven = list(streams.make_train_dataset(pipeline_config, process_index=0, process_count=1)[0])
    pipeline_config.seed = 8
    eight = list(streams.make_train_dataset(pipeline_config, process_index=0, process_count=1)[0])
    second_epoch = training_frames(pipeline_config) // pipeline_config.batch_size  # its first batch
    assert not np.array_equal(seven[second_epoch]["position"], eight[0]["position"])
    seeds, purposes = 50, 2
    assert len({streams.stream_seed(s, p) for s in range(seeds) for p in range(purposes)}) == seeds * purposes


def test_processes_share_each_global_batch(pipeline_config):
    pipeline_config.color_jitter = 0.1
    whole = take(train_iterator(pipeline_config), 3)
    parts = [take(train_iterator(pipeline_config, process_index=p, process_count=2), 3) for p in range(2)]
    for step in range(3):
        assert parts[0][step]["image"].shape[0] == pipeline_config.batch_size // 2
        for key in TRAIN_KEYS:
            joined = np.concatenate([parts[0][step][key], parts[1][step][key]])
            np.testing.assert_array_equal(joined, whole[step][key], err_msg=key)


def test_eval_batches_are_padded_and_drop_no_frame(pipeline_config):
    dataset, table = streams.make_eval_dataset(pipeline_config, "test", process_index=0, process_count=1)
    batches = list(dataset)
    n, b, s = labelled_frames(pipeline_config, "test"), pipeline_config.eval_batch_size, pipeline_config.image_size
    assert len(batches) == math.ceil(n / b) and all(x["image"].shape == (b, s, s, 3) for x in batches)
    mask = np.concatenate([x["mask"] for x in batches])
    paths = np.concatenate([x["image_path"] for x in batches])
    assert mask.dtype == np.float32 and mask.sum() == n and np.all(mask[:n] == 1) and np.all(mask[n:] == 0)
    assert list(paths[:n]) == list(table.image_path) and set(paths[n:]) == {""}
    assert len(set(paths[:n])) == n
    assert set(table.image_path) == set(frames.load_poses(pipeline_config, "test").image_path)
    assert_batches_equal(list(dataset), batches)  # re-iterable and deterministic (centre crop)


@pytest.mark.slow
def test_eval_labels_are_those_of_the_named_image(pipeline_config):
    dataset, table = streams.make_eval_dataset(pipeline_config, "test", process_index=0, process_count=1)
    by_path = {p: i for i, p in enumerate(table.image_path)}
    train = frames.select_frames(pipeline_config, "train")
    normalization = targets.PositionNormalization.from_positions(train.position, pipeline_config.position_normalization)
    batch = next(iter(dataset))
    for k in np.flatnonzero(batch["mask"]):
        i = by_path[batch["image_path"][k]]
        np.testing.assert_array_equal(batch["position"][k], table.position[i].astype(np.float32))
        np.testing.assert_array_equal(batch["orientation"][k], table.orientation[i].astype(np.float32))
        target = normalization.encode(table.position[i])
        expected = motor_oracle.motor(target, table.orientation[i], pipeline_config.lam)
        np.testing.assert_allclose(batch["motor"][k], expected, atol=2e-6)


def test_eval_shards_have_equal_batch_counts_and_cover_every_frame_once(pipeline_config):
    pipeline_config.eval_batch_size = 15
    processes = 3
    local = pipeline_config.eval_batch_size // processes
    counts, paths = [], []
    for p in range(processes):
        dataset, _ = streams.make_eval_dataset(pipeline_config, "test", process_index=p, process_count=processes)
        batches = list(dataset)
        counts.append(len(batches))
        assert all(b["mask"].shape == (local,) for b in batches)
        paths += [path for b in batches for path, m in zip(b["image_path"], b["mask"]) if m]
    largest_shard = math.ceil(labelled_frames(pipeline_config, "test") / processes)
    assert counts == [math.ceil(largest_shard / local)] * processes  # every process, although shards differ
    assert sorted(paths) == sorted(frames.load_poses(pipeline_config, "test").image_path)


def test_validation_frames_can_be_streamed_for_evaluation(pipeline_config):
    dataset, table = streams.make_eval_dataset(pipeline_config, "validation", process_index=0, process_count=1)
    validation = frames.select_frames(pipeline_config, "validation")
    assert sum(b["mask"].sum() for b in dataset) == validation_frames(pipeline_config)
    assert list(table.image_path) == list(validation.image_path)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("batch_size", 7, r"config.batch_size 7 is not divisible by the 2 processes"),
        ("batch_size", 300, r"{train} training frames, fewer than one batch of config.batch_size=300"),
        ("image_size", 300, r"seq\d+/frame\d+\.png: image {width}x{height} is smaller than the 300x300 crop"),
    ],
)
def test_bad_stream_settings_raise_clear_errors(pipeline_config, field, value, message):
    width, height = stored_size(pipeline_config)
    message = message.format(train=training_frames(pipeline_config), width=width, height=height)
    pipeline_config[field] = value
    with pytest.raises(ValueError, match=message):
        next(train_iterator(pipeline_config, process_index=0, process_count=2))


def test_photos_prepared_for_inference_are_exactly_the_evaluation_inputs(pipeline_config, shop_facade_manual_dir):
    # The original PNGs of the test frames, through the photo path (what experiments.localize does),
    # against the stored frames through the evaluation stream.
    dataset, table = streams.make_eval_dataset(pipeline_config, "test", process_index=0, process_count=1)
    batch = next(iter(dataset))
    image_format = frames.stored_image_format(pipeline_config)
    assert image_format == {"short_side": features.SHORT_SIDE, "jpeg_quality": features.JPEG_QUALITY}
    transform = transforms.eval_transform(pipeline_config)
    for k in range(4):
        png = (shop_facade_manual_dir / "ShopFacade" / batch["image_path"][k]).read_bytes()
        prepared = transforms.prepare_photo(png, transform, where=batch["image_path"][k], **image_format)
        np.testing.assert_array_equal(prepared, batch["image"][k])


def test_test_time_views_start_with_the_evaluation_input(pipeline_config):
    reference = next(iter(streams.make_eval_dataset(pipeline_config, "test", process_index=0, process_count=1)[0]))
    views = [next(iter(streams.make_eval_dataset(pipeline_config, "test", view=v, process_index=0,
                                                 process_count=1)[0]))["image"] for v in range(3)]
    np.testing.assert_array_equal(views[0], reference["image"])
    assert not np.array_equal(views[1], views[0]) and not np.array_equal(views[2], views[1])
    for key in ("motor", "position", "image_path", "mask"):
        np.testing.assert_array_equal(
            next(iter(streams.make_eval_dataset(pipeline_config, "test", view=2, process_index=0,
                                                process_count=1)[0]))[key], reference[key])


def _stored_points(config, split: str) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """image path -> (points (K, 3) metres, valid (K,), intrinsics (4,)) as the dataset stores them."""
    source = frames.data_source(config, split)
    out = {}
    for example in source:
        out[frames.text(example["image_path"])] = (example["points"], example["points_valid"], example["intrinsics"])
    return out


def test_batch_points_are_the_stored_points_in_the_target_space(pipeline_config):
    train = frames.select_frames(pipeline_config, "train")
    mean = train.position.mean(axis=0)
    scale = np.sqrt(np.mean(np.sum((train.position - mean) ** 2, axis=-1)))  # center_scale, by hand
    stored = _stored_points(pipeline_config, "train")
    by_position = {tuple(np.round(p, 4)): path for path, p in zip(train.image_path, train.position)}
    batch = next(train_iterator(pipeline_config))
    for k in range(len(batch["position"])):
        points, valid, intrinsics = stored[by_position[tuple(np.round(batch["position"][k].astype(np.float64), 4))]]
        assert valid.sum() == 2 * dummy_data_generation.POINTS_PER_CAMERA  # its own and its neighbour's
        np.testing.assert_allclose(batch["points"][k], (points - mean) / scale, atol=1e-5)
        np.testing.assert_array_equal(batch["points_valid"][k], valid.astype(np.float32))
        np.testing.assert_array_equal(batch["intrinsics"][k], intrinsics)
    dataset, _ = streams.make_eval_dataset(pipeline_config, "test")
    test = _stored_points(pipeline_config, "test")
    batch = next(iter(dataset))
    for k in np.flatnonzero(batch["mask"]):
        points, valid, intrinsics = test[batch["image_path"][k]]
        np.testing.assert_allclose(batch["points"][k], (points - mean) / scale, atol=1e-5)
        np.testing.assert_array_equal(batch["points_valid"][k], valid.astype(np.float32))
        np.testing.assert_array_equal(batch["intrinsics"][k], intrinsics)
