"""The grain streams of a run: shuffled, augmented training batches and padded evaluation batches.

No TensorFlow runs while training: records are read from the ArrayRecord copy of a prepared TFDS dataset
(``datasets.frames``), images go through ``datasets.transforms`` and labels come from ``datasets.targets``,
in ``config.num_workers`` grain worker processes (0: in the main process, on ``read_threads`` threads).
A training stream is a pure function of the config, so it resumes exactly (:func:`make_train_dataset`).

Batches: dicts of NumPy arrays; ``B`` is the per-process batch, ``S = config.image_size``,
``K = datasets.features.POINTS_PER_FRAME``:

- ``image`` float32 ``(B, S, S, 3)``: preprocessed (``datasets.transforms.ImageTransform``);
- ``motor`` float32 ``(B, 8)``: ``cga.motor_from_pose(target_position, orientation, config.lam).coeffs``;
- ``target_position`` float32 ``(B, 3)``: ``normalization.encode(position)``, what the network regresses;
- ``position`` float32 ``(B, 3)``: raw camera centre, world frame, metres;
- ``orientation`` float32 ``(B, 4)``: raw unit quaternion ``(w, x, y, z)``, camera-to-world, ``w >= 0``;
- ``points`` float32 ``(B, K, 3)``: the frame's observed 3D points, ``normalization.encode(p)``, with
  ``points_valid`` float32 ``(B, K)`` (1 real, 0 padding) and ``intrinsics`` float32 ``(B, 4)`` (pixels);
- evaluation batches also ``image_path`` object ``(B,)`` (``""`` for padding) and ``mask`` float32
  ``(B,)`` (1 = real frame, 0 = padding, so that the last batch keeps its static shape; no frame is dropped).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import grain
import numpy as np

from datasets import frames as frames_lib
from datasets import points as points_lib
from datasets import targets, transforms

_SHUFFLE, _AUGMENT = 0, 1  # purposes of the seeds derived from config.seed


def stream_seed(seed: int, purpose: int) -> int:
    """A 32-bit grain seed for ``purpose`` derived from the run's ``seed`` (decorrelated across seeds)."""
    return int(np.random.SeedSequence([int(seed), int(purpose)]).generate_state(1)[0])


def _process(process_index: int | None, process_count: int | None) -> tuple[int, int]:
    if process_index is None or process_count is None:
        import jax

        process_index = jax.process_index() if process_index is None else process_index
        process_count = jax.process_count() if process_count is None else process_count
    if not 0 <= process_index < process_count:
        raise ValueError(f"process_index must be in [0, {process_count}), got {process_index}")
    return process_index, process_count


def _local_batch(global_batch: int, process_count: int, field: str) -> int:
    if global_batch % process_count:
        raise ValueError(f"config.{field} {global_batch} is not divisible by the {process_count} processes")
    return global_batch // process_count


def _stack(elements: Sequence[dict]) -> dict[str, np.ndarray]:
    """grain ``batch_fn``: stacks dicts of arrays; ``image_path`` becomes an object array of str."""
    out = {}
    for key in elements[0]:
        values = [element[key] for element in elements]
        out[key] = np.array(values, dtype=object) if key == "image_path" else np.stack(values)
    return out


class _FrameReader:
    """Table row -> preprocessed image and labels (picklable: grain workers run it).

    Args:
      source: the TFDS data source of the table's split (undecoded images).
      table: the frames (``datasets.frames.PoseTable``); rows index it.
      labels: ``datasets.targets.motor_labels`` of the table's rows (a ``targets.FrameLabels``: its
        ``normalization`` also maps the frames' 3D points).
      transform: the ``ImageTransform``.

    Besides the image and the labels, each frame gets ``points`` float32 ``(K, 3)`` (the table's points in
    the target space, ``targets.encode_points``), ``points_valid`` float32 ``(K,)`` (1 / 0) and
    ``intrinsics`` float32 ``(4,)`` (``fx, fy, cx, cy``, pixels of the stored image).
    """

    def __init__(self, source, table: frames_lib.PoseTable, labels: dict[str, np.ndarray],
                 transform: transforms.ImageTransform):
        normalization = getattr(labels, "normalization", None)
        if normalization is None:
            raise ValueError("frame reader: expected the labels of datasets.targets.motor_labels (FrameLabels with "
                             f"its normalization), got a {type(labels).__name__}")
        self.source = source
        self.records = table.record
        self.image_paths = table.image_path
        self.labels = {
            **labels,
            "points": targets.encode_points(table.points, normalization),
            "points_valid": table.points_valid.astype(np.float32),
            "intrinsics": np.asarray(table.intrinsics, np.float32),
        }
        self.transform = transform

    def image(self, row: int, rng: np.random.Generator | None) -> np.ndarray:
        example = self.source[int(self.records[row])]
        return self.transform(example["image"], rng, where=frames_lib.text(example["image_path"]))

    def frame(self, row: int, image: np.ndarray) -> dict[str, Any]:
        out = {"image": image}
        out.update({key: value[row] for key, value in self.labels.items()})
        return out


class _TrainFrames(_FrameReader):
    """``random_map`` function: training row + generator -> frame.

    With ``cache_images`` the preprocessed image of each row is kept after its first use (in the process
    that computes it: the main process, or each grain worker), so later epochs skip decoding and resizing;
    meant for a deterministic transform (``ImageTransform.deterministic``, what ``experiments.core.config_check``
    requires of ``config.cache_train_images``), so the stream is the same bit for bit. (Read threads
    working on two batches at once may both miss the cache for one frame and decode it twice, with the
    same result.)
    """

    def __init__(self, source, table, labels, transform, cache_images: bool):
        super().__init__(source, table, labels, transform)
        self.cache_images = bool(cache_images)
        self._cache: dict[int, np.ndarray] = {}

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_cache"] = {}  # workers fill their own cache; never pickle images
        return state

    def __call__(self, row: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        row = int(row)
        image = self._cache.get(row)
        if image is None:
            image = self.image(row, rng)
            if self.cache_images:
                image.setflags(write=False)
                self._cache[row] = image
        return self.frame(row, image)


class _EvalFrames(_FrameReader):
    """``map`` function: slot ``k`` of one process's padded evaluation stream -> frame with ``mask`` 1, or
    a copy of row ``pad_row`` with ``mask`` 0 and ``image_path`` "" past this process's ``rows``; images
    are test-time view ``view`` (``ImageTransform.view``; 0 is the plain evaluation transform)."""

    def __init__(self, source, table, labels, transform, rows: np.ndarray, pad_row: int, view: int):
        super().__init__(source, table, labels, transform)
        self.rows = rows
        self.pad_row = pad_row
        self.view = view

    def __call__(self, k: int) -> dict[str, Any]:
        real = k < len(self.rows)
        row = int(self.rows[k]) if real else self.pad_row
        example = self.source[int(self.records[row])]
        image = self.transform.view(example["image"], self.view, where=frames_lib.text(example["image_path"]))
        out = self.frame(row, image)
        out["image_path"] = str(self.image_paths[row]) if real else ""
        out["mask"] = np.float32(1.0 if real else 0.0)
        return out


def _to_iter(dataset: grain.MapDataset, num_workers: int, read_threads: int, prefetch: int) -> grain.IterDataset:
    dataset = dataset.to_iter_dataset(grain.ReadOptions(num_threads=read_threads, prefetch_buffer_size=prefetch))
    if num_workers > 0:
        dataset = dataset.mp_prefetch(grain.MultiprocessingOptions(num_workers=num_workers))
    return dataset


def training_normalization(config: Any, train: Any = None) -> targets.PositionNormalization:
    """A run's position normalisation: the ``config.position_normalization`` statistics of its training
    frames (``train``, the ``PoseTable`` of ``frames.select_frames(config, "train")``, when already read).

    The statistics are those of every training sequence, also when a run trains on a share of them
    (``config.train_sequence_share``; ``train`` is then not used), so the members of an ensemble bagged by
    walk regress in one target space."""
    if train is None or float(config.train_sequence_share) < 1.0:
        train = frames_lib.select_frames(config, "train", all_sequences=True)
    return targets.PositionNormalization.from_positions(train.position, config.position_normalization)


def training_epoch(config: Any) -> tuple[Any, int]:
    """``(train, steps_per_epoch)``: the training ``PoseTable`` and the global batches an epoch.

    Raises:
      ValueError: fewer training frames than one batch of ``config.batch_size``, or ``config.loss =
        'reprojection'`` on a dataset without 3D points (``datasets.points.require_points``).
    """
    if config.loss == "reprojection":
        points_lib.require_points(frames_lib.prepare(config).info, "config.loss = 'reprojection'")
    train = frames_lib.select_frames(config, "train")
    if len(train) < int(config.batch_size):
        raise ValueError(f"{config.dataset}: {len(train)} training frames, fewer than one batch of "
                         f"config.batch_size={config.batch_size}")
    return train, steps_in_epoch(len(train), int(config.batch_size), config.keep_partial_batch)


def steps_in_epoch(num_frames: int, global_batch: int, keep_partial_batch: bool) -> int:
    """Global batches per epoch: ``ceil(N / B)`` with the partial batch kept, else ``N // B``."""
    return -(-num_frames // global_batch) if keep_partial_batch else num_frames // global_batch


@dataclasses.dataclass(frozen=True)
class _EpochBatches:
    """grain map ``g -> this process's part of global batch g`` for epochs of ``num_frames`` elements of
    ``stream`` (epoch ``e`` is ``stream[e * N : (e + 1) * N]``) cut into batches of ``global_batch``, the
    last one of each epoch partial. Process ``p`` of ``P`` takes the ``p``-th ``1/P`` of each batch."""

    stream: Any
    num_frames: int
    global_batch: int
    process_index: int
    process_count: int

    def __call__(self, g: int) -> dict[str, np.ndarray]:
        per_epoch = steps_in_epoch(self.num_frames, self.global_batch, True)
        epoch, k = divmod(int(g), per_epoch)
        start = k * self.global_batch
        size = min(self.global_batch, self.num_frames - start)
        local = size // self.process_count
        first = epoch * self.num_frames + start + self.process_index * local
        return _stack([self.stream[i] for i in range(first, first + local)])


@dataclasses.dataclass(frozen=True)
class TrainInfo:
    """What a training stream holds: ``num_frames`` training frames, ``steps_per_epoch`` global batches
    per epoch, ``num_epochs``, ``local_batch_size`` (per process, of a full batch) and the
    ``normalization`` used."""

    num_frames: int
    steps_per_epoch: int
    num_epochs: int
    local_batch_size: int
    normalization: targets.PositionNormalization


def make_train_dataset(
    config,
    normalization: targets.PositionNormalization | None = None,
    *,
    num_epochs: int | None = None,
    process_index: int | None = None,
    process_count: int | None = None,
    read_threads: int = 2,
    prefetch_batches: int = 2,
) -> tuple[grain.IterDataset, TrainInfo]:
    """This process's training stream as a grain ``IterDataset`` (``iter()`` it for a checkpointable
    ``grain.DatasetIterator``: ``get_state()`` / ``set_state(state)``, a JSON-serialisable dict), and its
    :class:`TrainInfo`.

    Args:
      config: the run's config (data, seed, labels, preprocessing, batch_size (global), num_epochs,
        num_workers, cache_train_images).
      normalization: position normalisation; by default the statistics of the training frames.
      num_epochs: overrides ``config.num_epochs``.
      process_index, process_count: this process among all (default: ``jax.process_index/count()``).
      read_threads: batches computed concurrently per worker (or in the main process).
      prefetch_batches: batches buffered ahead per worker (each is ``B * S * S * 3 * 4`` bytes).

    Training order, built from grain's own operations: the training rows are shuffled by grain's
    ``MapDataset.shuffle`` (a new permutation every epoch), and crops and colour jitter come from
    ``MapDataset.random_map``, whose generator depends only on the seed and the frame's position in the
    global stream. Both seeds are derived from ``config.seed`` by ``numpy.random.SeedSequence``
    (:func:`stream_seed`: grain's shuffle seeds epoch ``e`` with ``seed + e``, so raw neighbouring seeds
    would share permutations). Process ``p`` of ``P`` receives rows ``[p*B, (p+1)*B)`` of every global
    batch of ``P*B`` frames, so the global batches do not depend on the number of processes; each grain
    element is a whole batch (batched before ``to_iter_dataset``), so workers split the stream batch by
    batch and the batches do not depend on ``num_workers`` either. ``config.keep_partial_batch`` False:
    ``N // B`` full batches an epoch, the permutation's last ``N % B`` frames left out of that epoch; True
    (Keras' ``fit``): ``ceil(N / B)`` batches, the last of each epoch holding the ``N % B`` left (each
    process its ``1/P`` share, so ``N % B`` must divide by the process count).
    """
    process_index, process_count = _process(process_index, process_count)
    train, steps_per_epoch = training_epoch(config)
    if normalization is None:
        normalization = training_normalization(config, train)
    global_batch = int(config.batch_size)
    local_batch = _local_batch(global_batch, process_count, "batch_size")
    remainder = len(train) % global_batch
    if config.keep_partial_batch and remainder % process_count:
        raise ValueError(f"{config.dataset}: the last partial batch of {remainder} frames (config.keep_partial_batch) "
                         f"cannot be split over {process_count} processes; change config.batch_size")
    epochs = int(config.num_epochs if num_epochs is None else num_epochs)
    reader = _TrainFrames(
        frames_lib.data_source(config, "train"),
        train,
        targets.motor_labels(train.position, train.orientation, config.lam, normalization),
        transforms.train_transform(config),
        cache_images=config.cache_train_images,
    )
    local = _local_batches(config, reader, len(train), steps_per_epoch, epochs, process_index, process_count)
    dataset = _to_iter(local, int(config.num_workers), read_threads, prefetch_batches)
    return dataset, TrainInfo(len(train), steps_per_epoch, epochs, local_batch, normalization)


def _local_batches(config, reader: _TrainFrames, num_frames: int, steps_per_epoch: int, epochs: int,
                   process_index: int, process_count: int) -> grain.MapDataset:
    """This process's share of ``epochs * steps_per_epoch`` global batches of ``config.batch_size`` over
    ``num_frames`` rows, each epoch a new permutation, frames read by ``reader`` (see
    :func:`make_train_dataset`)."""
    global_batch = int(config.batch_size)
    rows = grain.MapDataset.range(num_frames).shuffle(seed=stream_seed(config.seed, _SHUFFLE))
    if config.keep_partial_batch:
        stream = rows.repeat(epochs).random_map(reader, seed=stream_seed(config.seed, _AUGMENT))
        batches = _EpochBatches(stream, num_frames, global_batch, process_index, process_count)
        return grain.MapDataset.range(epochs * steps_per_epoch).map(batches)
    stream = rows[: steps_per_epoch * global_batch].repeat(epochs)
    stream = stream.random_map(reader, seed=stream_seed(config.seed, _AUGMENT))
    local_batch = global_batch // process_count
    return stream.batch(local_batch, drop_remainder=True, batch_fn=_stack)[process_index::process_count]


def make_eval_dataset(
    config,
    subset: str = "test",
    normalization: targets.PositionNormalization | None = None,
    *,
    view: int = 0,
    all_sequences: bool = False,
    num_workers: int | None = None,
    process_index: int | None = None,
    process_count: int | None = None,
    read_threads: int = 2,
    prefetch_batches: int = 2,
) -> tuple[grain.IterDataset, frames_lib.PoseTable]:
    """Padded evaluation batches of ``subset`` (``"test"``, ``"validation"`` or ``"train"``: the training
    frames as ``datasets.frames.select_frames`` gives them, evaluated like the test set) for this process.

    Process ``p`` of ``P`` gets the ``p``-th contiguous chunk of the frames (canonical order); every process
    yields the same number of batches of ``config.eval_batch_size // P`` (static shapes), the missing
    slots being copies of a real frame with ``mask = 0`` and ``image_path = ""``. Centre crop, no jitter;
    ``view > 0`` gives test-time view ``view`` instead (``datasets.transforms.ImageTransform.view``).
    ``all_sequences``: for ``"train"``, every training sequence, also those a run with
    ``config.train_sequence_share < 1`` leaves out (``select_frames``).
    ``num_workers`` overrides ``config.num_workers`` (0: read in this process, as for validation sets that
    are read once per epoch, where starting worker processes costs more than decoding).

    Returns:
      ``(dataset, frames)``: a re-iterable grain ``IterDataset`` and the ``PoseTable`` of this process's
      real frames, in the order they appear in the batches.
    """
    process_index, process_count = _process(process_index, process_count)
    table = frames_lib.select_frames(config, subset, all_sequences=all_sequences)
    if len(table) == 0:
        raise ValueError(f"{config.dataset}: the {subset!r} subset is empty (see config.validation_*)")
    if normalization is None:
        normalization = training_normalization(config)
    local_batch = _local_batch(int(config.eval_batch_size), process_count, "eval_batch_size")
    chunks = np.array_split(np.arange(len(table)), process_count)
    rows = chunks[process_index]
    num_batches = max(1, math.ceil(max(len(c) for c in chunks) / local_batch))
    reader = _EvalFrames(
        frames_lib.data_source(config, table.split),
        table,
        targets.motor_labels(table.position, table.orientation, config.lam, normalization),
        transforms.eval_transform(config),
        rows,
        int(rows[0]) if len(rows) else 0,
        view,
    )
    slots = grain.MapDataset.range(num_batches * local_batch).map(reader)
    workers = int(config.num_workers if num_workers is None else num_workers)
    dataset = _to_iter(slots.batch(local_batch, drop_remainder=False, batch_fn=_stack), workers, read_threads,
                       prefetch_batches)
    return dataset, table.take(rows)
