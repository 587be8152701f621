"""The experiments' view of ``datasets.pipeline``: training stream, padded eval splits, normalisation.

Per-process: every process builds the same :class:`Data` and reads its own rows of each global batch
(the pipeline's sharding by ``jax.process_index()``); process 0 prepares the TFDS dataset first.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Iterator

import jax
import ml_collections

from datasets import pipeline


@dataclasses.dataclass
class Data:
    """Data of one run.

    Attributes:
      config: the run's config.
      normalization: ``pipeline.PositionNormalization`` of the training frames (target space <-> metres).
      num_train_frames: training frames after the validation split and subsampling.
      steps_per_epoch: global batches per epoch (remainder dropped).
      num_epochs: epochs the training stream holds (enough for ``config.num_train_steps``).
    """

    config: Any
    normalization: pipeline.PositionNormalization
    num_train_frames: int
    steps_per_epoch: int
    num_epochs: int

    def train_iterator(self) -> Iterator[dict]:
        """This process's training batches (a grain ``DatasetIterator``: ``get_state``/``set_state``)."""
        dataset, _ = pipeline.make_train_dataset(self.config, self.normalization, num_epochs=self.num_epochs)
        return iter(dataset)

    def eval_batches(self, subset: str) -> Iterator[dict]:
        """Padded, masked batches of ``"test"``, ``"validation"`` or ``"train"`` for this process."""
        dataset, _ = self.eval_dataset(subset)
        return iter(dataset)

    def eval_dataset(self, subset: str):
        """``(re-iterable dataset, PoseTable of this process's real frames)`` of ``subset``.

        Read in the main process (threads, no grain worker processes): evaluation sets are iterated
        once per validation, and starting worker processes each time costs more than decoding them.
        """
        if subset not in self._eval:
            config = ml_collections.ConfigDict(self.config.to_dict())
            config.num_workers = 0
            self._eval[subset] = pipeline.make_eval_dataset(config, subset, self.normalization)
        return self._eval[subset]

    def __post_init__(self):
        self._eval: dict[str, Any] = {}


def _prepare_in_order(config) -> None:
    """Prepares the dataset on process 0, then on the others (no two processes write it at once)."""
    if jax.process_count() == 1:
        pipeline.prepare(config)
        return
    from jax.experimental import multihost_utils

    if jax.process_index() == 0:
        pipeline.prepare(config)
    multihost_utils.sync_global_devices("experiments.data.prepare")
    if jax.process_index() != 0:
        pipeline.prepare(config)


def build(config, num_train_steps: int = -1) -> Data:
    """Prepares ``config.dataset`` if needed and returns its :class:`Data`.

    Args:
      config: the run's config.
      num_train_steps: steps the run will take (-1: ``config.num_train_steps`` or ``num_epochs`` epochs);
        the training stream is made long enough for them.
    """
    _prepare_in_order(config)
    train = pipeline.select_frames(config, "train")
    normalization = pipeline.position_normalization(config, train)
    steps_per_epoch = len(train) // int(config.batch_size)
    if steps_per_epoch == 0:
        raise ValueError(
            f"{config.dataset}: {len(train)} training frames, fewer than one batch of config.batch_size={config.batch_size}"
        )
    steps = num_train_steps if num_train_steps > 0 else int(config.get("num_train_steps", -1))
    epochs = int(config.num_epochs) if steps <= 0 else max(int(config.num_epochs), math.ceil(steps / steps_per_epoch))
    return Data(config, normalization, len(train), steps_per_epoch, epochs)


def get_iterator_state(iterator) -> Any:
    """JSON-serialisable position of a training iterator (grain ``DatasetIterator.get_state()``)."""
    return iterator.get_state()


def set_iterator_state(iterator, state: Any) -> None:
    """Moves a fresh training iterator to a position saved by :func:`get_iterator_state`."""
    iterator.set_state(state)


def train_poses(config):
    """Raw poses (``PoseTable``) of the training frames (after the validation split and subsampling)."""
    return pipeline.select_frames(config, "train")
