"""Tests' access to the training stream: wrap every batch the trainer draws (to kill or poison a run)."""

from __future__ import annotations


class _Iterator:
    """A checkpointable training iterator passing batch ``n`` (1-based) through ``fn(n, batch)``."""

    def __init__(self, iterator, fn):
        self.iterator, self.fn, self.n = iterator, fn, 0

    def __iter__(self):
        return self

    def __next__(self):
        self.n += 1
        return self.fn(self.n, next(self.iterator))

    def get_state(self):
        return self.iterator.get_state()

    def set_state(self, state):
        self.iterator.set_state(state)


class _Dataset:
    def __init__(self, dataset, fn):
        self.dataset, self.fn = dataset, fn

    def __iter__(self):
        return _Iterator(iter(self.dataset), self.fn)


def wrap_training_stream(loop, fn, monkeypatch=None) -> None:
    """Makes ``loop.prepare_inputs`` (``experiments.training.loop``) hand the trainer a stream whose batches go through ``fn``."""
    original = loop.prepare_inputs

    def prepare_inputs(config):
        inputs = original(config)
        inputs.train = _Dataset(inputs.train, fn)
        return inputs

    if monkeypatch is None:
        loop.prepare_inputs = prepare_inputs
    else:
        monkeypatch.setattr(loop, "prepare_inputs", prepare_inputs)
