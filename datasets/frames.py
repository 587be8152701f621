"""Which frames a run uses: the prepared TFDS dataset, its poses as a table, and the split selection.

Reading order of the data path: ``frames`` (this module: what is there and which rows a subset takes) ->
``targets`` (what the network regresses) -> ``transforms`` (what an image becomes) -> ``streams`` (the
grain datasets that put them together).

Frames of a TFDS split are put in a canonical order (sequences in natural order, then frame number, then
path; TFDS stores records shuffled). From the ``train`` split a validation part is carved
(``config.validation_mode``: ``"last_fraction"``, the last ``config.validation_fraction`` of that order as
Keras' ``validation_split`` takes it; ``"sequences"``, the sequences named in
``config.validation_sequences``; or ``"split"``: nothing is carved and validation is the dataset's own
``validation`` split, where it has one); of what remains a run keeps ``config.train_sequence_share`` of
the sequences (:func:`sequence_share_rows`; 1.0 = all) and subsamples them to ``config.max_train_frames``
evenly spaced frames; the ``test`` split is subsampled the same way to ``config.max_test_frames`` (0 = all).
Both subsamplings apply to what the builders' cleaning kept (dropped poses are never in a split).
:func:`select_frames` returns any subset as a :class:`PoseTable` of raw poses, with each frame's 3D
points and intrinsics. A dataset is found by its :class:`DatasetLocation` (name, data dir, manual dir),
which every reader here also takes in place of a run config.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import re
from typing import Any

import numpy as np
import tensorflow_datasets as tfds

import datasets  # noqa: F401  (registers the package's builders with TFDS)

from datasets import features as features_lib
from datasets import labels as labels_lib

log = logging.getLogger(__name__)

VALIDATION_MODES = ("last_fraction", "sequences", "split")
VALIDATION_SPLIT = "validation"  # the TFDS split validation_mode "split" reads (synthetic_scene's courtyard configs)
SUBSETS = ("train", "validation", "test")


@dataclasses.dataclass(frozen=True)
class PoseTable:
    """Raw poses of frames of one TFDS split, host NumPy, in canonical (sequence, frame) order.

    Attributes:
      split: the TFDS split the rows come from (``"train"`` or ``"test"``).
      record: int64 ``(N,)``: index of each row's record in the TFDS split's data source.
      position: float64 ``(N, 3)``: camera centre, world frame, metres.
      orientation: float64 ``(N, 4)``: unit quaternion ``(w, x, y, z)``, camera-to-world.
      image_path: object ``(N,)`` of str; sequence: object ``(N,)`` of str; frame: int64 ``(N,)``.
      points: float32 ``(N, K, 3)``: world metres, the stored ``points`` (``features.POINTS_PER_FRAME``).
      points_valid: bool ``(N, K)``: False for padding rows.
      intrinsics: float32 ``(N, 4)``: ``fx, fy, cx, cy`` in pixels of the stored image.
    """

    split: str
    record: np.ndarray
    position: np.ndarray
    orientation: np.ndarray
    image_path: np.ndarray
    sequence: np.ndarray
    frame: np.ndarray
    points: np.ndarray
    points_valid: np.ndarray
    intrinsics: np.ndarray

    def __len__(self) -> int:
        return len(self.record)

    def take(self, rows: np.ndarray) -> "PoseTable":
        """The table restricted to ``rows`` (int indices or bool mask), in that order."""
        rows = np.asarray(rows)
        columns = {f.name: getattr(self, f.name)[rows] for f in dataclasses.fields(self) if f.name != "split"}
        return PoseTable(split=self.split, **columns)


def text(value) -> str:
    """A TFDS text feature (bytes from a data source, or str) as str."""
    return value.decode("utf-8") if isinstance(value, bytes) else str(value)


@dataclasses.dataclass(frozen=True)
class DatasetLocation:
    """Where a run's TFDS dataset is: what ``tfds.builder`` and its preparation need (hashable, so that
    what is read from it can be cached per location).

    Attributes:
      name: TFDS name ``"<builder>/<config>"`` (``config.dataset``; may end in ``:<version>``).
      data_dir: TFDS data dir; None: TFDS' default.
      manual_dir: folder of manually downloaded or extracted sources; None: TFDS' default.
    """

    name: str
    data_dir: str | None = None
    manual_dir: str | None = None

    @classmethod
    def of(cls, where: Any) -> "DatasetLocation":
        """``where`` itself, or the location a run config names (``dataset``, ``data_dir``, ``manual_dir``;
        an empty directory counts as None)."""
        if isinstance(where, cls):
            return where
        return cls(where.dataset, where.data_dir or None, where.manual_dir or None)

    def builder(self) -> tfds.core.DatasetBuilder:
        """The TFDS builder at this location, prepared or not."""
        return tfds.builder(self.name, data_dir=self.data_dir)


def prepare(where) -> tfds.core.DatasetBuilder:
    """The prepared builder of ``where`` (a run config or a :class:`DatasetLocation`), with the ArrayRecord
    copy the streams read; prepares it first (from the manual dir) where needed."""
    location = DatasetLocation.of(where)
    builder = location.builder()
    if hasattr(builder, "check_manual_dir"):  # a builder over a user's directory refuses another one's data
        builder.check_manual_dir(location.manual_dir)
    if not builder.is_prepared():
        builder.download_and_prepare(download_config=tfds.download.DownloadConfig(manual_dir=location.manual_dir))
        builder = location.builder()
    if not features_lib.has_array_record(builder.info):
        features_lib.add_array_record_copy(builder)
    log.info("dataset %s %s: %s", location.name, builder.version, builder.data_dir)
    return builder


def data_source(where, split: str):
    """``tfds`` random-access source of ``split`` of ``where`` (a run config or a :class:`DatasetLocation`)
    with undecoded images (``example["image"]`` is JPEG bytes)."""
    return features_lib.undecoded_source(prepare(where), split)


def _cached_by_location(read):
    """``read(location, *args)`` cached per :class:`DatasetLocation` and arguments; the result also takes a
    run config in place of the location."""
    cached = functools.lru_cache(maxsize=16)(read)

    @functools.wraps(read)
    def by_location(where, *args):
        return cached(DatasetLocation.of(where), *args)

    by_location.cache_clear = cached.cache_clear
    return by_location


def _pose_row(index: int, example) -> tuple:
    """One record of a data source as the row ``(record, position, orientation, image_path, sequence,
    frame, points, points_valid, intrinsics)`` of a :class:`PoseTable`."""
    return (index, np.asarray(example["position"], np.float64), np.asarray(example["orientation"], np.float64),
            text(example["image_path"]), text(example["sequence"]), int(example["frame"]),
            np.asarray(example["points"], np.float32), np.asarray(example["points_valid"], bool),
            np.asarray(example["intrinsics"], np.float32))


@_cached_by_location
def load_poses(location: DatasetLocation, split: str) -> PoseTable:
    """All frames of TFDS split ``split`` (``"train"`` / ``"test"``) of a run config's dataset (or of a
    :class:`DatasetLocation`), in canonical order. Read once per process and location (cached)."""
    source = data_source(location, split)
    rows = []
    chunk = 256
    for start in range(0, len(source), chunk):
        indices = list(range(start, min(len(source), start + chunk)))
        rows += [_pose_row(index, example) for index, example in zip(indices, source.__getitems__(indices))]
    rows.sort(key=lambda r: (labels_lib.natural_key(r[4]), r[5], r[3]))
    k = features_lib.POINTS_PER_FRAME
    return PoseTable(
        split=split,
        record=np.array([r[0] for r in rows], np.int64),
        position=np.array([r[1] for r in rows], np.float64).reshape(-1, 3),
        orientation=np.array([r[2] for r in rows], np.float64).reshape(-1, 4),
        image_path=np.array([r[3] for r in rows], object),
        sequence=np.array([r[4] for r in rows], object),
        frame=np.array([r[5] for r in rows], np.int64),
        points=np.array([r[6] for r in rows], np.float32).reshape(-1, k, 3),
        points_valid=np.array([r[7] for r in rows], bool).reshape(-1, k),
        intrinsics=np.array([r[8] for r in rows], np.float32).reshape(-1, 4),
    )


def stored_image_format(where) -> dict[str, int]:
    """``features.stored_image_format`` of the prepared dataset of ``where`` (a run config or a
    :class:`DatasetLocation`); kept here for ``experiments.training.loop``."""
    return features_lib.stored_image_format(prepare(where))


def _sequence_matches(name: str, wanted) -> bool:
    """``wanted`` names the sequence ``name``: the same string, or a number equal to its last number."""
    if isinstance(wanted, (int, np.integer)) or (isinstance(wanted, str) and wanted.isdigit()):
        digits = re.findall(r"\d+", name)
        return bool(digits) and int(digits[-1]) == int(wanted)
    return name == wanted


def _last_fraction(config, train: PoseTable) -> np.ndarray:
    """The last ``floor(N * config.validation_fraction)`` rows, as Keras' ``validation_split`` takes them."""
    mask = np.zeros(len(train), bool)
    count = int(math.floor(len(train) * float(config.validation_fraction)))
    if count:
        mask[len(train) - count :] = True
    return mask


def _named_sequences(config, train: PoseTable) -> np.ndarray:
    """The rows of the sequences ``config.validation_sequences`` names (names, or numbers of their last number).

    Raises:
      ValueError: a name that is no training sequence, or sequences that take every training frame.
    """
    wanted = tuple(config.validation_sequences)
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


def _own_split(config, train: PoseTable) -> np.ndarray:
    """No rows: validation mode ``"split"`` takes its frames from the dataset's own validation split."""
    del config
    return np.zeros(len(train), bool)


_VALIDATION_ROWS = {"last_fraction": _last_fraction, "sequences": _named_sequences, "split": _own_split}


def validation_rows(config, train: PoseTable) -> np.ndarray:
    """Bool ``(N,)``: which rows of the (canonically ordered) training split form the validation set, by
    ``config.validation_mode`` (checked by ``experiments.core.config_check``; ``"split"``: none)."""
    return _VALIDATION_ROWS[config.validation_mode](config, train)


def validation_split(config) -> PoseTable:
    """Every frame of the dataset's own :data:`VALIDATION_SPLIT` (validation mode ``"split"``).

    Raises:
      ValueError: the dataset has no such split, naming the splits it has.
    """
    splits = sorted(prepare(config).info.splits.keys())
    if VALIDATION_SPLIT not in splits:
        raise ValueError(f"config.validation_mode = 'split': {config.dataset} has no {VALIDATION_SPLIT!r} split "
                         f"(its splits: {', '.join(splits)}); use 'sequences' or 'last_fraction'")
    return load_poses(config, VALIDATION_SPLIT)


def subsample_rows(count: int, maximum: int) -> np.ndarray:
    """``maximum`` evenly spaced row indices out of ``count`` (all rows when ``maximum`` is 0 or >= count)."""
    if maximum <= 0 or maximum >= count:
        return np.arange(count)
    return np.unique(np.floor(np.arange(maximum) * (count / maximum)).astype(np.int64))


def select_frames(config, subset: str, *, all_sequences: bool = False) -> PoseTable:
    """Raw poses of ``subset``: ``"train"`` (after carving validation, keeping ``train_sequence_share`` of the
    sequences unless ``all_sequences``, and ``max_train_frames``),
    ``"validation"`` (carved from the TFDS train split, or with validation mode ``"split"`` the dataset's own
    validation split, all of it) or ``"test"`` (the TFDS test split, subsampled to
    ``max_test_frames`` evenly spaced frames of its canonical order; 0 = all)."""
    if subset not in SUBSETS:
        raise ValueError(f"subset: expected one of {SUBSETS}, got {subset!r}")
    if subset == "test":
        test = load_poses(config, "test")
        if int(config.max_test_frames) > len(test):
            log.info("%s: config.max_test_frames = %d, but the test split has %d frames: all are used",
                     config.dataset, config.max_test_frames, len(test))
        return test.take(subsample_rows(len(test), int(config.max_test_frames)))
    if subset == "validation" and config.validation_mode == "split":
        return validation_split(config)
    train = load_poses(config, "train")
    held_out = validation_rows(config, train)
    if subset == "validation":
        return train.take(np.flatnonzero(held_out))
    kept = train.take(np.flatnonzero(~held_out))
    if not all_sequences:
        kept = kept.take(sequence_share_rows(config, kept))
    return kept.take(subsample_rows(len(kept), int(config.max_train_frames)))


def sequence_share_rows(config, train: PoseTable) -> np.ndarray:
    """Row indices of ``train`` in the ``config.train_sequence_share`` of its sequences that a run trains on.

    ``round(share * S)`` (at least 1) of the ``S`` sequences, drawn without replacement by
    ``numpy.random.default_rng(config.seed)`` from their natural order, so each seed of an ensemble trains
    on its own walks (bagging by walk); share 1.0 takes every row. The kept and the left-out sequences are
    logged and counted.
    """
    share = float(config.train_sequence_share)
    if share >= 1.0:
        return np.arange(len(train))
    names = sorted(set(train.sequence), key=labels_lib.natural_key)
    count = max(1, int(round(share * len(names))))
    drawn = np.random.default_rng(int(config.seed)).choice(len(names), size=count, replace=False)
    chosen = [names[i] for i in sorted(drawn)]
    left_out = [n for n in names if n not in chosen]
    log.info("%s: config.train_sequence_share = %g (seed %d) trains on %d of %d training sequences %s; "
             "left out %d: %s", config.dataset, share, config.seed, count, len(names), chosen, len(left_out),
             left_out)
    return np.flatnonzero(np.isin(train.sequence, chosen))

