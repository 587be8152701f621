"""datasets.pipeline on the prepared Shop Facade fixture (real labels, generated images)."""

from __future__ import annotations

import io
import json
import pathlib

import numpy as np
import pytest
from PIL import Image

import cga
from datasets import pipeline
from datasets.seven_scenes import dummy_data_generation as seven_scenes_dummy

TRAIN_KEYS = {"image", "motor", "target_position", "position", "orientation"}


def take(iterator, count: int) -> list[dict]:
    return [next(iterator) for _ in range(count)]


def assert_batches_equal(a: list[dict], b: list[dict]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.keys() == y.keys()
        for key in x:
            np.testing.assert_array_equal(x[key], y[key], err_msg=key)


def test_training_batches_have_the_documented_format(pipeline_config):
    dataset, info = pipeline.make_train_dataset(pipeline_config, process_index=0, process_count=1)
    batch = next(iter(dataset))
    assert set(batch) == TRAIN_KEYS
    shapes = {k: (v.shape, v.dtype) for k, v in batch.items()}
    assert shapes == {
        "image": ((8, 64, 64, 3), np.float32),
        "motor": ((8, 8), np.float32),
        "target_position": ((8, 3), np.float32),
        "position": ((8, 3), np.float32),
        "orientation": ((8, 4), np.float32),
    }
    assert -1.0 <= batch["image"].min() < batch["image"].max() <= 1.0
    assert info.num_frames == 231 - 46 and info.steps_per_epoch == 185 // 8 and info.local_batch_size == 8


def test_motor_labels_match_cga_motor_from_pose(pipeline_config):
    pipeline_config.lam = 3.5
    iterator = pipeline.make_train_iterator(pipeline_config, process_index=0, process_count=1)
    normalization = pipeline.position_normalization(pipeline_config)
    for batch in take(iterator, 3):
        expected = cga.motor_from_pose(batch["target_position"], batch["orientation"], 3.5).coeffs
        np.testing.assert_array_equal(batch["motor"], np.asarray(expected))
        np.testing.assert_allclose(batch["target_position"], normalization.encode(batch["position"]), atol=1e-6)
        np.testing.assert_allclose(np.linalg.norm(batch["orientation"], axis=-1), 1.0, atol=1e-6)


def test_each_training_image_comes_with_its_own_pose(pipeline_config):
    # "paper" preprocessing has no random crop: the batch image must be the stored JPEG of the labelled frame.
    pipeline_config.preprocessing = "paper"
    train = pipeline.select_frames(pipeline_config, "train")
    source = pipeline.data_source(pipeline_config, "train")
    transform = pipeline.ImageTransform(64, "paper", 0.0, train=False)
    batch = next(pipeline.make_train_iterator(pipeline_config, process_index=0, process_count=1))
    for image, position in zip(batch["image"], batch["position"]):
        (row,) = np.flatnonzero(np.all(np.abs(train.position - position) < 1e-5, axis=-1))
        np.testing.assert_array_equal(image, transform(source[int(train.record[row])]["image"], None))


def test_resumed_iterator_yields_exactly_the_remaining_batches(pipeline_config):
    pipeline_config.color_jitter = 0.2
    iterator = pipeline.make_train_iterator(pipeline_config, process_index=0, process_count=1)
    take(iterator, 3)
    state = json.loads(json.dumps(iterator.get_state()))  # checkpoints store it as JSON
    expected = take(iterator, 4)
    resumed = pipeline.make_train_iterator(pipeline_config, process_index=0, process_count=1)
    resumed.set_state(state)
    assert_batches_equal(take(resumed, 4), expected)


def test_resume_is_exact_with_worker_processes(pipeline_config):
    pipeline_config.num_workers = 1
    pipeline_config.max_train_frames = 64  # 8 batches per epoch
    iterator = pipeline.make_train_iterator(pipeline_config, process_index=0, process_count=1)
    take(iterator, 5)
    state = iterator.get_state()
    expected = take(iterator, 4)  # crosses the epoch boundary
    resumed = pipeline.make_train_iterator(pipeline_config, process_index=0, process_count=1)
    resumed.set_state(state)
    got = take(resumed, 4)
    iterator.close()
    resumed.close()
    pipeline_config.num_workers = 0
    in_process = pipeline.make_train_iterator(pipeline_config, process_index=0, process_count=1)
    assert_batches_equal(got, expected)
    assert_batches_equal(take(in_process, 9)[5:], expected)  # workers change nothing


def test_cached_training_stream_is_bitwise_the_uncached_one_and_decodes_each_frame_once(
    pipeline_config, monkeypatch
):
    pipeline_config.preprocessing = "paper"
    pipeline_config.max_train_frames = 64  # 8 batches per epoch, 2 epochs
    calls = []
    original = pipeline.ImageTransform.__call__
    original_post_init = pipeline.ImageTransform.__post_init__
    ours = set()  # ids of the transforms this test's iterators build: earlier tests' iterators may still
    # have read threads decoding ahead in the background, and those calls must not count here

    def tracking_post_init(self):
        original_post_init(self)
        ours.add(id(self))

    def counting(self, *args, **kwargs):
        if id(self) in ours:
            calls.append(1)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(pipeline.ImageTransform, "__post_init__", tracking_post_init)
    monkeypatch.setattr(pipeline.ImageTransform, "__call__", counting)
    plain = take(pipeline.make_train_iterator(pipeline_config, process_index=0, process_count=1), 16)
    assert len(calls) == 128
    calls.clear()
    pipeline_config.cache_train_images = True
    cached_iterator = pipeline.make_train_iterator(pipeline_config, process_index=0, process_count=1)
    cached = take(cached_iterator, 16)
    # The second epoch comes from the cache. grain's 2 read threads work up to 2 batches ahead, so a frame
    # of early epoch 2 may be asked for while its epoch-1 decode is still running, and decoded twice.
    assert 64 <= len(calls) <= 64 + 2 * 8
    assert_batches_equal(cached, plain)
    state = cached_iterator.get_state()  # resuming a cached stream (cache empty again) is exact too
    pipeline_config.num_epochs = 3
    resumed = pipeline.make_train_iterator(pipeline_config, process_index=0, process_count=1)
    resumed.set_state(state)
    pipeline_config.cache_train_images = False
    reference = pipeline.make_train_iterator(pipeline_config, process_index=0, process_count=1)
    assert_batches_equal(take(resumed, 8), take(reference, 24)[16:])


@pytest.mark.parametrize("preprocessing, jitter", [("inception", 0.0), ("paper", 0.2)])
def test_caching_a_random_training_transform_is_an_error(pipeline_config, preprocessing, jitter):
    pipeline_config.update(preprocessing=preprocessing, color_jitter=jitter, cache_train_images=True)
    with pytest.raises(ValueError, match=r"config.cache_train_images needs a deterministic training transform"):
        pipeline.make_train_dataset(pipeline_config, process_index=0, process_count=1)


def test_every_epoch_is_a_new_permutation_of_full_batches(pipeline_config):
    dataset, info = pipeline.make_train_dataset(pipeline_config, process_index=0, process_count=1)
    batches = list(dataset)
    assert len(batches) == info.num_epochs * info.steps_per_epoch == 2 * 23
    assert all(len(b["position"]) == 8 for b in batches)  # drop_remainder
    epochs = [np.concatenate([b["position"] for b in batches[e * 23 : (e + 1) * 23]]) for e in range(2)]
    for positions in epochs:
        assert len(np.unique(positions, axis=0)) == 23 * 8  # no frame twice in an epoch
    assert not np.array_equal(epochs[0], epochs[1])
    pipeline_config.seed = 8
    other = next(iter(pipeline.make_train_dataset(pipeline_config, process_index=0, process_count=1)[0]))
    assert not np.array_equal(other["position"], batches[0]["position"])


def test_processes_share_each_global_batch(pipeline_config):
    pipeline_config.color_jitter = 0.1
    whole = take(pipeline.make_train_iterator(pipeline_config, process_index=0, process_count=1), 3)
    parts = [
        take(pipeline.make_train_iterator(pipeline_config, process_index=p, process_count=2), 3) for p in range(2)
    ]
    for step in range(3):
        assert parts[0][step]["image"].shape[0] == 4
        for key in TRAIN_KEYS:
            joined = np.concatenate([parts[0][step][key], parts[1][step][key]])
            np.testing.assert_array_equal(joined, whole[step][key], err_msg=key)


def test_eval_batches_are_padded_and_drop_no_frame(pipeline_config):
    dataset, frames = pipeline.make_eval_dataset(pipeline_config, "test", process_index=0, process_count=1)
    batches = list(dataset)
    assert len(batches) == 7 and all(b["image"].shape == (16, 64, 64, 3) for b in batches)
    mask = np.concatenate([b["mask"] for b in batches])
    paths = np.concatenate([b["image_path"] for b in batches])
    assert mask.dtype == np.float32 and mask.sum() == 103 and np.all(mask[:103] == 1) and np.all(mask[103:] == 0)
    assert list(paths[:103]) == list(frames.image_path) and set(paths[103:]) == {""}
    assert len(set(paths[:103])) == 103
    assert set(frames.image_path) == set(pipeline.load_poses(pipeline_config, "test").image_path)
    again = list(dataset)  # re-iterable and deterministic (centre crop)
    assert_batches_equal(again, batches)


def test_eval_labels_are_those_of_the_named_image(pipeline_config):
    dataset, frames = pipeline.make_eval_dataset(pipeline_config, "test", process_index=0, process_count=1)
    by_path = {p: i for i, p in enumerate(frames.image_path)}
    normalization = pipeline.position_normalization(pipeline_config)
    for batch in dataset:
        for k in np.flatnonzero(batch["mask"]):
            i = by_path[batch["image_path"][k]]
            np.testing.assert_array_equal(batch["position"][k], frames.position[i].astype(np.float32))
            np.testing.assert_array_equal(batch["orientation"][k], frames.orientation[i].astype(np.float32))
        motor = cga.motor_from_pose(normalization.encode(batch["position"].astype(np.float64)).astype(np.float32),
                                    batch["orientation"], pipeline_config.lam).coeffs
        np.testing.assert_allclose(batch["motor"], np.asarray(motor), atol=1e-6)


def test_eval_shards_have_equal_batch_counts_and_cover_every_frame_once(pipeline_config):
    pipeline_config.eval_batch_size = 15
    results = [
        pipeline.make_eval_dataset(pipeline_config, "test", process_index=p, process_count=3) for p in range(3)
    ]
    counts, paths = [], []
    for dataset, _ in results:
        batches = list(dataset)
        counts.append(len(batches))
        assert all(b["mask"].shape == (5,) for b in batches)
        paths += [p for b in batches for p, m in zip(b["image_path"], b["mask"]) if m]
    assert counts == [7, 7, 7]  # ceil(35 / 5) for every process, although shards hold 35, 34, 34
    assert sorted(paths) == sorted(pipeline.load_poses(pipeline_config, "test").image_path)


def test_validation_is_the_last_fraction_of_the_ordered_training_split(pipeline_config):
    everything = pipeline.load_poses(pipeline_config, "train")
    train = pipeline.select_frames(pipeline_config, "train")
    validation = pipeline.select_frames(pipeline_config, "validation")
    assert (len(train), len(validation)) == (185, 46)  # floor(0.2 * 231) held out
    assert list(validation.image_path) == list(everything.image_path[-46:])
    assert list(everything.frame) == sorted(everything.frame)  # one sequence, ordered by frame
    assert not set(train.image_path) & set(validation.image_path)
    dataset, frames = pipeline.make_eval_dataset(pipeline_config, "validation", process_index=0, process_count=1)
    assert sum(b["mask"].sum() for b in dataset) == 46 and list(frames.image_path) == list(validation.image_path)


def test_raw_training_poses_are_the_file_values(pipeline_config):
    pipeline_config.validation_fraction = 0.0
    train = pipeline.select_frames(pipeline_config, "train")
    assert len(train) == 231 and train.image_path[0] == "seq2/frame00001.png"
    np.testing.assert_array_equal(train.position[0], [-11.664603, -8.199192, 1.947634])
    q = np.array([0.639489, -0.635026, 0.309130, -0.303701])
    np.testing.assert_allclose(train.orientation[0], q / np.linalg.norm(q), atol=1e-15)
    assert train.position.dtype == np.float64 and train.sequence[0] == "seq2" and train.frame[0] == 1


def test_max_train_frames_subsamples_evenly(pipeline_config):
    everything = pipeline.select_frames(pipeline_config, "train")
    pipeline_config.max_train_frames = 50
    train = pipeline.select_frames(pipeline_config, "train")
    rows = pipeline.subsample_rows(185, 50)
    assert len(train) == 50 and set(np.diff(rows)) == {3, 4}  # 185 frames -> every 3.7th
    assert list(train.image_path) == list(everything.image_path[rows])
    np.testing.assert_array_equal(pipeline.subsample_rows(10, 4), [0, 2, 5, 7])
    np.testing.assert_array_equal(pipeline.subsample_rows(10, 0), np.arange(10))


def test_validation_by_sequence_on_seven_scenes(tmp_path, pipeline_config):
    pipeline_config.dataset = "seven_scenes/chess"
    pipeline_config.data_dir = str(tmp_path)
    pipeline_config.manual_dir = str(seven_scenes_dummy.DUMMY_DIR)
    pipeline_config.validation_mode = "sequences"
    pipeline_config.validation_sequences = ("seq-02", 6)
    validation = pipeline.select_frames(pipeline_config, "validation")
    train = pipeline.select_frames(pipeline_config, "train")
    assert set(validation.sequence) == {"seq-02", "seq-06"} and set(train.sequence) == {"seq-01", "seq-04"}
    assert len(validation) == len(train) == 4
    pipeline_config.validation_sequences = ("seq-03",)
    with pytest.raises(ValueError, match=r"'seq-03' is not a sequence of the seven_scenes/chess training split "
                                         r"\(its sequences: \['seq-01', 'seq-02', 'seq-04', 'seq-06'\]\)"):
        pipeline.select_frames(pipeline_config, "train")


def test_validation_sequences_taking_every_frame_is_an_error(pipeline_config):
    pipeline_config.validation_mode = "sequences"
    pipeline_config.validation_sequences = ("seq2",)
    with pytest.raises(ValueError, match=r"take every training frame"):
        pipeline.select_frames(pipeline_config, "train")


def test_position_normalization_statistics_and_round_trip(pipeline_config):
    normalization = pipeline.position_normalization(pipeline_config)
    train = pipeline.select_frames(pipeline_config, "train")
    encoded = normalization.encode(train.position)
    np.testing.assert_allclose(encoded.mean(axis=0), 0.0, atol=1e-12)
    assert np.sqrt(np.mean(np.sum(encoded**2, axis=-1))) == pytest.approx(1.0)
    np.testing.assert_allclose(normalization.decode(encoded), train.position, atol=1e-12)
    restored = pipeline.PositionNormalization.from_dict(json.loads(json.dumps(normalization.to_dict())))
    np.testing.assert_array_equal(restored.mean, normalization.mean)
    assert restored.scale == normalization.scale
    center = pipeline.PositionNormalization.from_positions(train.position, "center")
    assert center.scale == 1.0 and np.allclose(center.mean, normalization.mean)
    identity = pipeline.PositionNormalization.from_positions(train.position, "none")
    np.testing.assert_array_equal(identity.encode(train.position), train.position)
    with pytest.raises(ValueError, match=r"config.position_normalization: expected one of .*got 'median'"):
        pipeline.PositionNormalization.from_positions(train.position, "median")


def _stored_jpeg(size=(455, 256)) -> bytes:
    rng = np.random.default_rng(0)
    pixels = (rng.uniform(0.2, 0.7, (size[1], size[0], 3)) * 255).astype(np.uint8)
    out = io.BytesIO()
    Image.fromarray(pixels).save(out, format="JPEG", quality=95)
    return out.getvalue()


def test_inception_preprocessing_crops_224_and_maps_to_minus_one_one():
    jpeg = _stored_jpeg()
    decoded = np.asarray(Image.open(io.BytesIO(jpeg)).convert("RGB"), np.float32)
    centre = pipeline.ImageTransform(224, "inception", 0.0, train=False)(jpeg, None)
    assert centre.shape == (224, 224, 3) and centre.dtype == np.float32
    np.testing.assert_allclose(centre, decoded[16:240, 115:339] / 127.5 - 1.0, atol=1e-6)
    crops = [pipeline.ImageTransform(224, "inception", 0.0, train=True)(jpeg, np.random.default_rng(s)) for s in range(3)]
    assert not np.array_equal(crops[0], crops[1])
    scaled = decoded / 127.5 - 1.0
    for crop in crops:  # every random crop is a 224 window of the decoded image
        corner = np.all(np.abs(scaled[:33, :232] - crop[0, 0]) < 1e-6, axis=-1)
        assert any(np.allclose(crop, scaled[t : t + 224, l : l + 224], atol=1e-6) for t, l in np.argwhere(corner))


def test_paper_preprocessing_squashes_and_min_max_normalises():
    jpeg = _stored_jpeg()
    image = pipeline.ImageTransform(224, "paper", 0.0, train=False)(jpeg, None)
    assert image.shape == (224, 224, 3)
    assert image.min() == 0.0 and image.max() == pytest.approx(1.0)
    squashed = np.asarray(Image.open(io.BytesIO(jpeg)).convert("RGB").resize((224, 224), Image.Resampling.BILINEAR))
    squashed = squashed.astype(np.float32)
    np.testing.assert_allclose(image, (squashed - squashed.min()) / (squashed.max() - squashed.min()), atol=1e-6)


def test_color_jitter_is_random_but_seeded_and_training_only():
    jpeg = _stored_jpeg()
    jitter = pipeline.ImageTransform(64, "inception", 0.4, train=True)
    plain = pipeline.ImageTransform(64, "inception", 0.0, train=True)
    a, b = jitter(jpeg, np.random.default_rng(1)), jitter(jpeg, np.random.default_rng(1))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, plain(jpeg, np.random.default_rng(1)))
    assert -1.0 <= a.min() and a.max() <= 1.0
    evaluation = pipeline.ImageTransform(64, "inception", 0.4, train=False)
    np.testing.assert_array_equal(evaluation(jpeg, None), plain.__class__(64, "inception", 0.0, False)(jpeg, None))


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("preprocessing", "imagenet", r"config.preprocessing: expected one of \('inception', 'paper'\), got 'imagenet'"),
        ("batch_size", 7, r"config.batch_size 7 is not divisible by the 2 processes"),
        ("batch_size", 300, r"185 training frames, fewer than one batch of config.batch_size=300"),
        ("validation_mode", "random", r"config.validation_mode: expected one of .*got 'random'"),
        ("validation_fraction", 1.0, r"config.validation_fraction: expected 0 <= fraction < 1, got 1.0"),
        ("image_size", 300, r"seq2/frame\d+\.png: image 455x256 is smaller than the 300x300 crop"),
    ],
)
def test_bad_pipeline_settings_raise_clear_errors(pipeline_config, field, value, message):
    pipeline_config[field] = value
    with pytest.raises(ValueError, match=message):
        next(pipeline.make_train_iterator(pipeline_config, process_index=0, process_count=2))


def test_dataset_is_prepared_from_the_manual_dir_on_first_use(tmp_path, pipeline_config, shop_facade_manual_dir):
    pipeline_config.data_dir = str(tmp_path)
    builder = pipeline.prepare(pipeline_config)
    assert builder.info.splits["test"].num_examples == 103
    assert pathlib.Path(builder.data_dir, "cambridge_landmarks-test.array_record-00000-of-00001").exists()
    assert len(pipeline.data_source(pipeline_config, "test")) == 103
