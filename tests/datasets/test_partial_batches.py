"""``config.keep_partial_batch``: Keras' last partial batch of every epoch, exactly resumable and split
over processes like full batches (``datasets.streams.make_train_dataset``, Shop Facade fixture)."""

from __future__ import annotations

import numpy as np
import pytest

from datasets import streams


def _stream(config, process_index=0, process_count=1):
    dataset, info = streams.make_train_dataset(config, process_index=process_index, process_count=process_count)
    return iter(dataset), info


def _take(iterator, count):
    return [next(iterator) for _ in range(count)]


def _rows(batches) -> list[tuple]:
    return [tuple(np.round(p, 5)) for b in batches for p in b["position"]]


@pytest.fixture
def partial_config(pipeline_config):
    pipeline_config.max_train_frames = 34  # an even number of training frames after the validation split
    pipeline_config.keep_partial_batch = True
    return pipeline_config


def test_steps_in_epoch_rounds_up_only_when_the_partial_batch_is_kept():
    assert streams.steps_in_epoch(27, 8, True) == 4 and streams.steps_in_epoch(27, 8, False) == 3
    assert streams.steps_in_epoch(24, 8, True) == streams.steps_in_epoch(24, 8, False) == 3


def test_every_epoch_ends_with_the_partial_batch_and_holds_every_frame_once(partial_config):
    iterator, info = _stream(partial_config)
    n, b = info.num_frames, partial_config.batch_size
    assert n % b and info.steps_per_epoch == -(-n // b)
    epochs = [_take(iterator, info.steps_per_epoch) for _ in range(partial_config.num_epochs)]
    for batches in epochs:
        assert [len(x["image"]) for x in batches] == [b] * (n // b) + [n % b]
        assert len(set(_rows(batches))) == n  # each training frame once
    assert set(_rows(epochs[0])) == set(_rows(epochs[1])) and _rows(epochs[0]) != _rows(epochs[1])  # reshuffled
    with pytest.raises(StopIteration):
        next(iterator)


def test_dropping_the_partial_batch_leaves_the_old_stream_unchanged(partial_config):
    kept, info = _stream(partial_config)
    partial_config.keep_partial_batch = False
    dropped, dropped_info = _stream(partial_config)
    assert dropped_info.steps_per_epoch == info.num_frames // partial_config.batch_size
    assert all(len(x["image"]) == partial_config.batch_size for x in _take(dropped, dropped_info.steps_per_epoch))


def test_resuming_inside_the_partial_batch_stream_is_exact(partial_config):
    iterator, info = _stream(partial_config)
    _take(iterator, info.steps_per_epoch - 1)
    state = iterator.get_state()
    expected = _take(iterator, 3)  # the partial batch, then the next epoch
    resumed, _ = _stream(partial_config)
    resumed.set_state(state)
    for got, want in zip(_take(resumed, 3), expected):
        for key in want:
            np.testing.assert_array_equal(got[key], want[key], err_msg=key)


def _batch_size_with_remainder(config, parity: int) -> int:
    """An even batch size (two processes share it) whose partial batch has ``parity`` (0 even, 1 odd)."""
    _, info = _stream(config)
    n = info.num_frames
    return next(b for b in range(4, n, 2) if n % b and n % b % 2 == parity)


def test_two_processes_split_every_batch_the_partial_one_included(partial_config):
    partial_config.batch_size = _batch_size_with_remainder(partial_config, 0)
    whole, info = _stream(partial_config)
    halves = [_stream(partial_config, p, 2)[0] for p in range(2)]
    for _ in range(info.steps_per_epoch):
        batch, parts = next(whole), [next(h) for h in halves]
        np.testing.assert_array_equal(np.concatenate([p["position"] for p in parts]), batch["position"])
    assert len(batch["position"]) == info.num_frames % partial_config.batch_size  # the last one was partial


def test_a_partial_batch_that_the_processes_cannot_share_is_refused(partial_config):
    partial_config.max_train_frames = 33  # an odd number of training frames: an odd remainder
    partial_config.batch_size = _batch_size_with_remainder(partial_config, 1)
    with pytest.raises(ValueError, match="last partial batch of [0-9]+ frames .* cannot be split over 2 processes"):
        streams.make_train_dataset(partial_config, process_index=0, process_count=2)
