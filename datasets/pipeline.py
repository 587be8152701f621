"""The input pipeline: grain over ``tfds.data_source``, images preprocessed, labels as CGA motors.

No TensorFlow runs while training: records are read from the ArrayRecord copy of a prepared TFDS dataset,
JPEGs are decoded, cropped and colour-jittered with Pillow and scaled in NumPy, in ``config.num_workers``
grain worker processes (0: in the main process, on ``read_threads`` threads).

Batches (dicts of NumPy arrays; ``B`` is the per-process batch, ``S = config.image_size``):

- ``image`` float32 ``(B, S, S, 3)``: preprocessed (see :class:`ImageTransform`).
- ``motor`` float32 ``(B, 8)``: ``cga.motor_from_pose(target_position, orientation, config.lam).coeffs``.
- ``target_position`` float32 ``(B, 3)``: ``normalization.encode(position)``, what the network regresses.
- ``position`` float32 ``(B, 3)``: raw camera centre, world frame, metres.
- ``orientation`` float32 ``(B, 4)``: raw unit quaternion ``wxyz``, camera-to-world, ``w >= 0``.
- evaluation batches also: ``image_path`` object ``(B,)`` (``""`` for padding) and ``mask`` float32 ``(B,)``
  (1 = real frame, 0 = padding, so that the last batch keeps its static shape; no frame is dropped).

Frames: the TFDS ``train`` split is put in a canonical order (sequences in natural order, then frame
number; TFDS stores records shuffled), a validation part is carved from it (``config.validation_mode``:
``"last_fraction"`` = the last ``config.validation_fraction`` of that order, like Keras'
``validation_split``; ``"sequences"`` = the sequences in ``config.validation_sequences``), and what remains
is optionally subsampled to ``config.max_train_frames`` evenly spaced frames. :func:`select_frames` gives
any of ``"train"``, ``"validation"``, ``"test"`` as a :class:`PoseTable` of raw poses (for the mean-pose
baseline, the lam analysis and the position normalisation).

Training order: every epoch is a fresh permutation of the training frames drawn from
``(config.seed, epoch)``; each epoch yields ``len(train) // config.batch_size`` global batches (the
remainder of each epoch is dropped); process ``p`` of ``P`` receives rows ``[p*B, (p+1)*B)`` of each
global batch of ``P*B`` frames, so the global batches do not depend on the number of processes. The crop
and colour jitter of a frame are drawn from ``(config.seed, epoch, position in the epoch)``, so a stream
is a pure function of the config: :meth:`grain.DatasetIterator.get_state` / ``set_state`` resume it exactly,
with any number of workers.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import json
import math
import re
from typing import Any, Mapping, Sequence

import grain
import numpy as np
from PIL import Image
from PIL import ImageEnhance
import tensorflow_datasets as tfds

from datasets import features as features_lib
from datasets import labels as labels_lib

PREPROCESSING_MODES = ("inception", "paper")
NORMALIZATION_MODES = ("none", "center", "center_scale")
VALIDATION_MODES = ("last_fraction", "sequences")
SUBSETS = ("train", "validation", "test")


# --------------------------------------------------------------------------------------------------------
# Position normalisation


@dataclasses.dataclass(frozen=True)
class PositionNormalization:
    """Affine map of camera centres into the space the network regresses: ``(t - mean) / scale``.

    Attributes:
      mean: float64 ``(3,)``, metres, world frame.
      scale: positive float, metres per unit of the normalised space.
    """

    mean: np.ndarray
    scale: float

    def __post_init__(self):
        mean = np.asarray(self.mean, np.float64).reshape(3)
        if not (np.all(np.isfinite(mean)) and np.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"PositionNormalization: expected finite mean (3,) and scale > 0, got {mean}, {self.scale}")
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "scale", float(self.scale))

    @classmethod
    def identity(cls) -> "PositionNormalization":
        """``mean = 0``, ``scale = 1``."""
        return cls(np.zeros(3), 1.0)

    @classmethod
    def from_positions(cls, positions: np.ndarray, mode: str) -> "PositionNormalization":
        """Statistics of ``positions`` ``(N, 3)`` (metres) for ``mode``.

        ``"none"``: identity. ``"center"``: ``mean`` = centroid, ``scale = 1``. ``"center_scale"``: centroid
        and ``scale`` = RMS distance to it, so normalised positions have unit RMS norm.
        """
        if mode not in NORMALIZATION_MODES:
            raise ValueError(f"config.position_normalization: expected one of {NORMALIZATION_MODES}, got {mode!r}")
        positions = np.asarray(positions, np.float64).reshape(-1, 3)
        if mode == "none":
            return cls.identity()
        if len(positions) == 0:
            raise ValueError(f"position normalisation {mode!r} needs at least one training position, got none")
        mean = positions.mean(axis=0)
        if mode == "center":
            return cls(mean, 1.0)
        rms = float(np.sqrt(np.mean(np.sum((positions - mean) ** 2, axis=-1))))
        return cls(mean, rms if rms > 0 else 1.0)

    def encode(self, position):
        """World position(s) ``(..., 3)`` in metres -> normalised; works on NumPy and JAX arrays."""
        return (position - self.mean.astype(getattr(position, "dtype", np.float64))) / self.scale

    def decode(self, position):
        """Normalised position(s) ``(..., 3)`` -> world frame, metres; works on NumPy and JAX arrays."""
        return position * self.scale + self.mean.astype(getattr(position, "dtype", np.float64))

    def to_dict(self) -> dict:
        """JSON-serialisable ``{"mean": [x, y, z], "scale": s}``."""
        return {"mean": [float(v) for v in self.mean], "scale": float(self.scale)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "PositionNormalization":
        """Inverse of :meth:`to_dict` (also accepts the JSON string)."""
        if isinstance(data, str):
            data = json.loads(data)
        return cls(np.asarray(data["mean"], np.float64), float(data["scale"]))


# --------------------------------------------------------------------------------------------------------
# Raw poses


@dataclasses.dataclass(frozen=True)
class PoseTable:
    """Raw poses of frames of one TFDS split, host NumPy, in canonical (sequence, frame) order.

    Attributes:
      split: the TFDS split the rows come from (``"train"`` or ``"test"``).
      record: int64 ``(N,)``: index of each row's record in the TFDS split's data source.
      position: float64 ``(N, 3)``: camera centre, world frame, metres.
      orientation: float64 ``(N, 4)``: unit quaternion ``wxyz``, camera-to-world.
      image_path: object ``(N,)`` of str; sequence: object ``(N,)`` of str; frame: int64 ``(N,)``.
    """

    split: str
    record: np.ndarray
    position: np.ndarray
    orientation: np.ndarray
    image_path: np.ndarray
    sequence: np.ndarray
    frame: np.ndarray

    def __len__(self) -> int:
        return len(self.record)

    def take(self, rows: np.ndarray) -> "PoseTable":
        """The table restricted to ``rows`` (int indices or bool mask), in that order."""
        rows = np.asarray(rows)
        return PoseTable(
            self.split,
            self.record[rows],
            self.position[rows],
            self.orientation[rows],
            self.image_path[rows],
            self.sequence[rows],
            self.frame[rows],
        )


def _text(value) -> str:
    return value.decode("utf-8") if isinstance(value, bytes) else str(value)


def _builder(config) -> tfds.core.DatasetBuilder:
    import datasets  # noqa: F401  (registers the builders)

    return tfds.builder(config.dataset, data_dir=config.get("data_dir") or None)


def prepare(config) -> tfds.core.DatasetBuilder:
    """Prepares ``config.dataset`` in ``config.data_dir`` if needed (manual dir ``config.manual_dir``).

    Returns the prepared builder, with the ArrayRecord copy the pipeline reads.
    """
    builder = _builder(config)
    if not builder.is_prepared():
        manual_dir = config.get("manual_dir") or None
        builder.download_and_prepare(download_config=tfds.download.DownloadConfig(manual_dir=manual_dir))
        builder = _builder(config)
    if not features_lib.has_array_record(builder.info):
        features_lib.add_array_record_copy(builder)
    return builder


def data_source(config, split: str):
    """``tfds`` random-access source of ``split`` with undecoded images (``example["image"]`` is JPEG bytes)."""
    builder = prepare(config)
    if builder.info.file_format != features_lib.ARRAY_RECORD:
        builder.info.set_file_format(features_lib.ARRAY_RECORD, override=True, override_if_initialized=True)
    return builder.as_data_source(split=split, decoders={"image": tfds.decode.SkipDecoding()})


@functools.lru_cache(maxsize=16)
def _load_poses_cached(dataset: str, data_dir: str | None, manual_dir: str | None, split: str) -> PoseTable:
    config = _Config(dataset=dataset, data_dir=data_dir, manual_dir=manual_dir)
    source = data_source(config, split)
    n = len(source)
    rows = []
    chunk = 256
    for start in range(0, n, chunk):
        indices = list(range(start, min(n, start + chunk)))
        for index, example in zip(indices, source.__getitems__(indices)):
            rows.append(
                (
                    index,
                    np.asarray(example["position"], np.float64),
                    np.asarray(example["orientation"], np.float64),
                    _text(example["image_path"]),
                    _text(example["sequence"]),
                    int(example["frame"]),
                )
            )
    rows.sort(key=lambda r: (labels_lib.natural_key(r[4]), r[5], r[3]))
    return PoseTable(
        split=split,
        record=np.array([r[0] for r in rows], np.int64),
        position=np.array([r[1] for r in rows], np.float64).reshape(-1, 3),
        orientation=np.array([r[2] for r in rows], np.float64).reshape(-1, 4),
        image_path=np.array([r[3] for r in rows], object),
        sequence=np.array([r[4] for r in rows], object),
        frame=np.array([r[5] for r in rows], np.int64),
    )


@dataclasses.dataclass(frozen=True)
class _Config:
    """The part of a config that identifies a dataset (hashable, for caching)."""

    dataset: str
    data_dir: str | None
    manual_dir: str | None

    def get(self, key, default=None):
        return getattr(self, key, default)


def load_poses(config, split: str) -> PoseTable:
    """All frames of TFDS split ``split`` (``"train"`` / ``"test"``) of ``config.dataset``, canonical order."""
    return _load_poses_cached(
        config.dataset, config.get("data_dir") or None, config.get("manual_dir") or None, split
    )


def _sequence_matches(name: str, wanted) -> bool:
    if isinstance(wanted, (int, np.integer)) or (isinstance(wanted, str) and wanted.isdigit()):
        digits = re.findall(r"\d+", name)
        return bool(digits) and int(digits[-1]) == int(wanted)
    return name == wanted


def validation_rows(config, train: PoseTable) -> np.ndarray:
    """Bool ``(N,)``: which rows of the (canonically ordered) training split form the validation set."""
    mode = config.get("validation_mode", "last_fraction")
    if mode == "last_fraction":
        fraction = float(config.get("validation_fraction", 0.0))
        if not 0.0 <= fraction < 1.0:
            raise ValueError(f"config.validation_fraction: expected 0 <= fraction < 1, got {fraction}")
        count = int(math.floor(len(train) * fraction))
        mask = np.zeros(len(train), bool)
        if count:
            mask[len(train) - count :] = True
        return mask
    if mode == "sequences":
        wanted = tuple(config.get("validation_sequences", ()))
        if not wanted:
            raise ValueError("config.validation_sequences: expected at least one sequence for validation_mode 'sequences'")
        names = sorted(set(train.sequence), key=labels_lib.natural_key)
        mask = np.zeros(len(train), bool)
        for item in wanted:
            hits = np.array([_sequence_matches(s, item) for s in train.sequence], bool)
            if not hits.any():
                raise ValueError(
                    f"config.validation_sequences: {item!r} is not a sequence of the {config.dataset} training split "
                    f"(its sequences: {names})"
                )
            mask |= hits
        if mask.all():
            raise ValueError(f"config.validation_sequences {wanted!r} take every training frame; none would be left")
        return mask
    raise ValueError(f"config.validation_mode: expected one of {VALIDATION_MODES}, got {mode!r}")


def subsample_rows(count: int, maximum: int) -> np.ndarray:
    """``maximum`` evenly spaced row indices out of ``count`` (all rows when ``maximum`` is 0 or >= count)."""
    if maximum <= 0 or maximum >= count:
        return np.arange(count)
    return np.unique(np.floor(np.arange(maximum) * (count / maximum)).astype(np.int64))


def select_frames(config, subset: str) -> PoseTable:
    """Raw poses of ``subset``: ``"train"`` (after carving validation and ``max_train_frames``),
    ``"validation"`` (carved from the TFDS train split) or ``"test"`` (the TFDS test split)."""
    if subset not in SUBSETS:
        raise ValueError(f"subset: expected one of {SUBSETS}, got {subset!r}")
    if subset == "test":
        return load_poses(config, "test")
    train = load_poses(config, "train")
    held_out = validation_rows(config, train)
    if subset == "validation":
        return train.take(np.flatnonzero(held_out))
    kept = train.take(np.flatnonzero(~held_out))
    return kept.take(subsample_rows(len(kept), int(config.get("max_train_frames", 0))))


def position_normalization(config, train: PoseTable | None = None) -> PositionNormalization:
    """``config.position_normalization`` statistics of the training frames (:func:`select_frames`)."""
    train = select_frames(config, "train") if train is None else train
    return PositionNormalization.from_positions(train.position, config.get("position_normalization", "none"))


def label_arrays(table: PoseTable, lam: float, normalization: PositionNormalization) -> dict[str, np.ndarray]:
    """Per-row labels: ``motor`` (N, 8), ``target_position`` (N, 3), ``position`` (N, 3), ``orientation`` (N, 4).

    All float32; ``motor = cga.motor_from_pose(target_position, orientation, lam).coeffs``, computed once
    here (vectorised, in the main process) so workers only look rows up.
    """
    import cga  # here, not at the top: grain workers unpickle this module and never need JAX

    target = normalization.encode(table.position).astype(np.float32)
    orientation = table.orientation.astype(np.float32)
    if len(table):
        motor = np.asarray(cga.motor_from_pose(target, orientation, float(lam)).coeffs, np.float32)
    else:
        motor = np.zeros((0, 8), np.float32)
    if not np.all(np.isfinite(motor)):
        raise ValueError(f"non-finite motor labels for lam={lam} (lam must be > 0)")
    return {
        "motor": motor,
        "target_position": target,
        "position": table.position.astype(np.float32),
        "orientation": orientation,
    }


# --------------------------------------------------------------------------------------------------------
# Images


@dataclasses.dataclass(frozen=True)
class ImageTransform:
    """Decode + crop/resize + colour jitter + value range, for one frame, in NumPy/Pillow.

    Attributes:
      image_size: output side ``S`` (pixels).
      preprocessing: ``"inception"``: random ``S x S`` crop (training) / centre crop (evaluation) of the stored
        image (shorter side 256), values to ``[-1, 1]``; ``"paper"``: the authors' notebook, whole image
        squashed to ``S x S`` (aspect not kept, no crop), per-image min-max to ``[0, 1]``.
      color_jitter: strength ``s`` of random brightness, contrast and saturation factors in ``[1-s, 1+s]``
        (training only; 0 = off).
      train: random crop + jitter if True, deterministic centre crop otherwise.
    """

    image_size: int
    preprocessing: str
    color_jitter: float
    train: bool

    @property
    def deterministic(self) -> bool:
        """True when the output depends on the image alone (no random crop, no jitter), so it can be cached:
        evaluation, or training with ``"paper"`` preprocessing and no colour jitter."""
        return not self.train or (self.preprocessing == "paper" and self.color_jitter == 0)

    def __post_init__(self):
        if self.preprocessing not in PREPROCESSING_MODES:
            raise ValueError(f"config.preprocessing: expected one of {PREPROCESSING_MODES}, got {self.preprocessing!r}")
        if not 0.0 <= self.color_jitter < 1.0:
            raise ValueError(f"config.color_jitter: expected 0 <= s < 1, got {self.color_jitter}")

    def __call__(self, jpeg: bytes, rng: np.random.Generator | None, where: str = "") -> np.ndarray:
        """``jpeg`` bytes -> float32 ``(S, S, 3)``; ``rng`` is needed when ``train``."""
        image = Image.open(io.BytesIO(jpeg))
        image = image.convert("RGB")
        size = self.image_size
        if self.preprocessing == "paper":
            image = image.resize((size, size), Image.Resampling.BILINEAR)
        else:
            width, height = image.size
            if width < size or height < size:
                raise ValueError(f"{where}: image {width}x{height} is smaller than the {size}x{size} crop")
            if self.train:
                left = int(rng.integers(0, width - size + 1))
                top = int(rng.integers(0, height - size + 1))
            else:
                left, top = (width - size) // 2, (height - size) // 2
            image = image.crop((left, top, left + size, top + size))
        if self.train and self.color_jitter > 0:
            image = color_jitter(image, rng, self.color_jitter)
        pixels = np.asarray(image, np.float32)
        if self.preprocessing == "paper":
            low, high = float(pixels.min()), float(pixels.max())
            return (pixels - low) / (high - low) if high > low else np.zeros_like(pixels)
        return pixels * np.float32(2.0 / 255.0) - np.float32(1.0)


def color_jitter(image: Image.Image, rng: np.random.Generator, strength: float) -> Image.Image:
    """Random brightness, contrast and saturation of an RGB image, factors uniform in ``[1-s, 1+s]``.

    Brightness scales the pixels, contrast blends with the mean grey level, saturation with the grey image
    (Pillow's ``ImageEnhance``, on uint8; results clipped to [0, 255]).
    """
    brightness, contrast, saturation = rng.uniform(1.0 - strength, 1.0 + strength, size=3)
    image = ImageEnhance.Brightness(image).enhance(brightness)
    image = ImageEnhance.Contrast(image).enhance(contrast)
    return ImageEnhance.Color(image).enhance(saturation)


def _stack(elements: Sequence[dict]) -> dict[str, np.ndarray]:
    """grain ``batch_fn``: stacks dicts of arrays; ``image_path`` becomes an object array of str."""
    out = {}
    for key in elements[0]:
        values = [element[key] for element in elements]
        out[key] = np.array(values, dtype=object) if key == "image_path" else np.stack(values)
    return out


# --------------------------------------------------------------------------------------------------------
# Training stream


def _process(process_index: int | None, process_count: int | None) -> tuple[int, int]:
    if process_index is None or process_count is None:
        import jax

        process_index = jax.process_index() if process_index is None else process_index
        process_count = jax.process_count() if process_count is None else process_count
    if not 0 <= process_index < process_count:
        raise ValueError(f"process_index must be in [0, {process_count}), got {process_index}")
    return process_index, process_count


class _TrainElement:
    """Element ``k`` of one process's training stream -> preprocessed frame and labels (picklable).

    With ``cache_images`` the preprocessed frame of each training row is kept after its first use (in the
    process that computes it: the main process, or each grain worker), so later epochs skip the decoding
    and resizing; only allowed for a deterministic transform, so the stream is the same bit for bit. (Read
    threads computing two batches at once may both miss the cache for one frame and decode it twice, with
    the same result.)
    """

    def __init__(self, source, records, labels, *, seed, global_batch, local_batch, process_index, steps_per_epoch,
                 transform, cache_images=False):
        self.source = source
        self.records = records
        self.labels = labels
        self.seed = seed
        self.global_batch = global_batch
        self.local_batch = local_batch
        self.process_index = process_index
        self.steps_per_epoch = steps_per_epoch
        self.transform = transform
        if cache_images and not transform.deterministic:
            raise ValueError(
                "config.cache_train_images needs a deterministic training transform (preprocessing 'paper' "
                f"and color_jitter 0), got preprocessing={transform.preprocessing!r}, "
                f"color_jitter={transform.color_jitter}"
            )
        self.cache_images = bool(cache_images)
        self._cache: dict[int, np.ndarray] = {}
        self._permutations: dict[int, np.ndarray] = {}

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_cache"] = {}  # workers fill their own cache; never pickle images
        return state

    def image(self, row: int, rng: np.random.Generator) -> np.ndarray:
        """The preprocessed frame of training row ``row`` (cached when ``cache_images``)."""
        cached = self._cache.get(row)
        if cached is not None:
            return cached
        example = self.source[int(self.records[row])]
        image = self.transform(example["image"], rng, where=_text(example["image_path"]))
        if self.cache_images:
            image.setflags(write=False)
            self._cache[row] = image
        return image

    def permutation(self, epoch: int) -> np.ndarray:
        """The epoch's order of the training rows: a permutation drawn from ``(seed, epoch)``."""
        if epoch not in self._permutations:
            if len(self._permutations) > 2:
                self._permutations.clear()
            rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([self.seed, epoch])))
            self._permutations[epoch] = rng.permutation(len(self.records))
        return self._permutations[epoch]

    def locate(self, k: int) -> tuple[int, int, int]:
        """``(epoch, position in the epoch's permutation, row)`` of local element ``k``."""
        step, slot = divmod(int(k), self.local_batch)
        epoch, step_in_epoch = divmod(step, self.steps_per_epoch)
        position = step_in_epoch * self.global_batch + self.process_index * self.local_batch + slot
        return epoch, position, int(self.permutation(epoch)[position])

    def __call__(self, k: int) -> dict[str, np.ndarray]:
        epoch, position, row = self.locate(k)
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([self.seed, epoch, position, 1])))
        out = {"image": self.image(row, rng)}
        out.update({key: value[row] for key, value in self.labels.items()})
        return out


@dataclasses.dataclass(frozen=True)
class TrainInfo:
    """What a training stream holds: ``num_frames`` training frames, ``steps_per_epoch`` global batches
    per epoch, ``num_epochs``, ``local_batch_size`` (per process) and the ``normalization`` used."""

    num_frames: int
    steps_per_epoch: int
    num_epochs: int
    local_batch_size: int
    normalization: PositionNormalization


def make_train_dataset(
    config,
    normalization: PositionNormalization | None = None,
    *,
    num_epochs: int | None = None,
    process_index: int | None = None,
    process_count: int | None = None,
    read_threads: int = 2,
    prefetch_batches: int = 2,
) -> tuple[grain.IterDataset, TrainInfo]:
    """The training stream of this process as a grain ``IterDataset`` (``iter()`` it for a checkpointable
    ``grain.DatasetIterator``), and its :class:`TrainInfo`.

    Args:
      config: reads ``dataset``, ``data_dir``, ``manual_dir``, ``seed``, ``lam``, ``image_size``,
        ``preprocessing``, ``color_jitter``, ``position_normalization``, ``max_train_frames``,
        ``validation_*``, ``batch_size`` (global), ``num_epochs``, ``num_workers``,
        ``cache_train_images``.
      normalization: position normalisation; by default computed from the training frames.
      num_epochs: overrides ``config.num_epochs``.
      process_index, process_count: this process among all (default: ``jax.process_index/count()``).
      read_threads: batches computed concurrently per worker (or in the main process when
        ``num_workers == 0``).
      prefetch_batches: batches buffered ahead per worker (each is ``B * S * S * 3 * 4`` bytes).

    Each grain element is a whole batch (the batch is formed before ``to_iter_dataset``), so workers split
    the stream batch by batch and the batches do not depend on ``num_workers``.
    """
    process_index, process_count = _process(process_index, process_count)
    train = select_frames(config, "train")
    normalization = position_normalization(config, train) if normalization is None else normalization
    global_batch = int(config.batch_size)
    if global_batch % process_count:
        raise ValueError(f"config.batch_size {global_batch} is not divisible by the {process_count} processes")
    if len(train) < global_batch:
        raise ValueError(
            f"{config.dataset}: {len(train)} training frames, fewer than one batch of config.batch_size={global_batch}"
        )
    local_batch = global_batch // process_count
    steps_per_epoch = len(train) // global_batch
    epochs = int(config.num_epochs if num_epochs is None else num_epochs)
    element = _TrainElement(
        data_source(config, "train"),
        train.record,
        label_arrays(train, config.lam, normalization),
        seed=int(config.seed),
        global_batch=global_batch,
        local_batch=local_batch,
        process_index=process_index,
        steps_per_epoch=steps_per_epoch,
        transform=ImageTransform(
            int(config.image_size), config.preprocessing, float(config.get("color_jitter", 0.0)), train=True
        ),
        cache_images=bool(config.get("cache_train_images", False)),
    )
    dataset = (
        grain.MapDataset.range(epochs * steps_per_epoch * local_batch)
        .map(element)
        .batch(local_batch, drop_remainder=True, batch_fn=_stack)
        .to_iter_dataset(grain.ReadOptions(num_threads=read_threads, prefetch_buffer_size=prefetch_batches))
    )
    workers = int(config.get("num_workers", 0))
    if workers > 0:
        dataset = dataset.mp_prefetch(grain.MultiprocessingOptions(num_workers=workers))
    info = TrainInfo(len(train), steps_per_epoch, epochs, local_batch, normalization)
    return dataset, info


def make_train_iterator(config, normalization: PositionNormalization | None = None, **kwargs) -> grain.DatasetIterator:
    """``iter(make_train_dataset(config, normalization, **kwargs)[0])``: save/restore it with
    ``get_state()`` / ``set_state(state)`` (a dict, JSON-serialisable) for an exact resume."""
    dataset, _ = make_train_dataset(config, normalization, **kwargs)
    return iter(dataset)


# --------------------------------------------------------------------------------------------------------
# Evaluation


class _EvalElement:
    """Slot ``k`` of one process's padded evaluation stream -> frame with ``mask`` 1, or padding with 0.

    ``rows`` are this process's real rows; slots past them repeat row ``pad_row`` with ``mask = 0``.
    """

    def __init__(self, source, records, labels, image_path, rows, pad_row, transform):
        self.source = source
        self.records = records
        self.labels = labels
        self.image_path = image_path
        self.rows = rows
        self.pad_row = pad_row
        self.transform = transform

    def __call__(self, k: int) -> dict[str, Any]:
        real = k < len(self.rows)
        row = int(self.rows[k]) if real else self.pad_row
        example = self.source[int(self.records[row])]
        out = {"image": self.transform(example["image"], None, where=_text(example["image_path"]))}
        out.update({key: value[row] for key, value in self.labels.items()})
        out["image_path"] = str(self.image_path[row]) if real else ""
        out["mask"] = np.float32(1.0 if real else 0.0)
        return out


def make_eval_dataset(
    config,
    subset: str = "test",
    normalization: PositionNormalization | None = None,
    *,
    process_index: int | None = None,
    process_count: int | None = None,
    read_threads: int = 2,
    prefetch_batches: int = 2,
) -> tuple[grain.IterDataset, PoseTable]:
    """Padded evaluation batches of ``subset`` (``"test"``, ``"validation"`` or ``"train"``: the training
    frames as :func:`select_frames` gives them, evaluated like the test set) for this process.

    Process ``p`` of ``P`` gets the ``p``-th contiguous chunk of the frames (canonical order); every process
    yields the same number of batches of ``config.eval_batch_size // P`` (static shapes), the missing
    slots being copies of a real frame with ``mask = 0`` and ``image_path = ""``. Centre crop, no jitter.

    Returns:
      ``(dataset, frames)``: a re-iterable grain ``IterDataset`` and the :class:`PoseTable` of this process's
      real frames, in the order they appear in the batches.
    """
    if subset not in SUBSETS:
        raise ValueError(f"subset: expected one of {SUBSETS}, got {subset!r}")
    process_index, process_count = _process(process_index, process_count)
    table = select_frames(config, subset)
    if len(table) == 0:
        raise ValueError(f"{config.dataset}: the {subset!r} subset is empty (see config.validation_*)")
    normalization = position_normalization(config) if normalization is None else normalization
    global_batch = int(config.eval_batch_size)
    if global_batch % process_count:
        raise ValueError(f"config.eval_batch_size {global_batch} is not divisible by the {process_count} processes")
    local_batch = global_batch // process_count
    chunks = np.array_split(np.arange(len(table)), process_count)
    rows = chunks[process_index]
    num_batches = max(1, math.ceil(max(len(c) for c in chunks) / local_batch))
    element = _EvalElement(
        data_source(config, table.split),
        table.record,
        label_arrays(table, config.lam, normalization),
        table.image_path,
        rows,
        int(rows[0]) if len(rows) else 0,
        ImageTransform(int(config.image_size), config.preprocessing, 0.0, train=False),
    )
    dataset = (
        grain.MapDataset.range(num_batches * local_batch)
        .map(element)
        .batch(local_batch, drop_remainder=False, batch_fn=_stack)
        .to_iter_dataset(grain.ReadOptions(num_threads=read_threads, prefetch_buffer_size=prefetch_batches))
    )
    workers = int(config.get("num_workers", 0))
    if workers > 0:
        dataset = dataset.mp_prefetch(grain.MultiprocessingOptions(num_workers=workers))
    return dataset, table.take(rows)
