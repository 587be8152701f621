"""Which frames a run uses: the prepared TFDS dataset, its poses as a table, and the split selection.

Reading order of the data path: ``frames`` (this module: what is there and which rows a subset takes) ->
``targets`` (what the network regresses) -> ``transforms`` (what an image becomes) -> ``streams`` (the
grain datasets that put them together).

Frames of a TFDS split are put in a canonical order (sequences in natural order, then frame number, then
path; TFDS stores records shuffled). From the ``train`` split a validation part is carved
(``config.validation_mode``: ``"last_fraction"``, the last ``config.validation_fraction`` of that order as
Keras' ``validation_split`` takes it; ``"sequences"``, the sequences named in
``config.validation_sequences``), and what remains is subsampled to ``config.max_train_frames`` evenly
spaced frames; the ``test`` split is subsampled the same way to ``config.max_test_frames`` (0 = all).
Both subsamplings apply to what the builders' cleaning kept (dropped poses are never in a split).
:func:`select_frames` returns any subset as a :class:`PoseTable` of raw poses, with each frame's 3D
points and intrinsics; :func:`load_scene_points` gives the scene's whole cleaned point cloud.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import re

import numpy as np
import tensorflow_datasets as tfds

from datasets import features as features_lib
from datasets import labels as labels_lib
from datasets import points as points_lib

log = logging.getLogger(__name__)

VALIDATION_MODES = ("last_fraction", "sequences")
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


def _builder(dataset: str, data_dir: str | None) -> tfds.core.DatasetBuilder:
    import datasets  # noqa: F401  (registers the builders)

    return tfds.builder(dataset, data_dir=data_dir or None)


def _prepared(dataset: str, data_dir: str | None, manual_dir: str | None) -> tfds.core.DatasetBuilder:
    builder = _builder(dataset, data_dir)
    if hasattr(builder, "check_manual_dir"):  # a builder over a user's directory refuses another one's data
        builder.check_manual_dir(manual_dir)
    if not builder.is_prepared():
        builder.download_and_prepare(download_config=tfds.download.DownloadConfig(manual_dir=manual_dir or None))
        builder = _builder(dataset, data_dir)
    if not features_lib.has_array_record(builder.info):
        features_lib.add_array_record_copy(builder)
    log.info("dataset %s %s: %s", dataset, builder.version, builder.data_dir)
    return builder


def prepare(config) -> tfds.core.DatasetBuilder:
    """Prepares ``config.dataset`` in ``config.data_dir`` if needed (manual dir ``config.manual_dir``).

    Returns the prepared builder, with the ArrayRecord copy the streams read.
    """
    return _prepared(config.dataset, config.data_dir, config.manual_dir)


def _source(dataset: str, data_dir: str | None, manual_dir: str | None, split: str):
    builder = _prepared(dataset, data_dir, manual_dir)
    if builder.info.file_format != features_lib.ARRAY_RECORD:
        builder.info.set_file_format(features_lib.ARRAY_RECORD, override=True, override_if_initialized=True)
    return builder.as_data_source(split=split, decoders={"image": tfds.decode.SkipDecoding()})


def data_source(config, split: str):
    """``tfds`` random-access source of ``split`` with undecoded images (``example["image"]`` is JPEG bytes)."""
    return _source(config.dataset, config.data_dir, config.manual_dir, split)


@functools.lru_cache(maxsize=16)
def _load_poses(dataset: str, data_dir: str | None, manual_dir: str | None, split: str) -> PoseTable:
    source = _source(dataset, data_dir, manual_dir, split)
    rows = []
    chunk = 256
    for start in range(0, len(source), chunk):
        indices = list(range(start, min(len(source), start + chunk)))
        for index, example in zip(indices, source.__getitems__(indices)):
            rows.append((index, np.asarray(example["position"], np.float64),
                         np.asarray(example["orientation"], np.float64), text(example["image_path"]),
                         text(example["sequence"]), int(example["frame"]),
                         np.asarray(example["points"], np.float32), np.asarray(example["points_valid"], bool),
                         np.asarray(example["intrinsics"], np.float32)))
    rows.sort(key=lambda r: (labels_lib.natural_key(r[4]), r[5], r[3]))
    return PoseTable(
        split=split,
        record=np.array([r[0] for r in rows], np.int64),
        position=np.array([r[1] for r in rows], np.float64).reshape(-1, 3),
        orientation=np.array([r[2] for r in rows], np.float64).reshape(-1, 4),
        image_path=np.array([r[3] for r in rows], object),
        sequence=np.array([r[4] for r in rows], object),
        frame=np.array([r[5] for r in rows], np.int64),
        points=np.array([r[6] for r in rows], np.float32).reshape(-1, features_lib.POINTS_PER_FRAME, 3),
        points_valid=np.array([r[7] for r in rows], bool).reshape(-1, features_lib.POINTS_PER_FRAME),
        intrinsics=np.array([r[8] for r in rows], np.float32).reshape(-1, 4),
    )


def load_poses(config, split: str) -> PoseTable:
    """All frames of TFDS split ``split`` (``"train"`` / ``"test"``) of ``config.dataset``, canonical order.

    Read once per process and dataset location (cached).
    """
    return _load_poses(config.dataset, config.data_dir or None, config.manual_dir or None, split)


def stored_image_format(config) -> dict[str, int]:
    """How ``config.dataset`` stores its frames: ``{"short_side": px, "jpeg_quality": q}``.

    The short side is read off the first stored test frame (any dataset, also the tests' small ones); the
    quality is the builder config's ``jpeg_quality`` where it has one, else ``features.JPEG_QUALITY``.
    A photo prepared like this (``datasets.transforms.prepare_photo``) is what the network saw in training.
    """
    import io

    from PIL import Image

    example = data_source(config, "test")[0]
    width, height = Image.open(io.BytesIO(example["image"])).size
    builder = _builder(config.dataset, config.data_dir)
    quality = getattr(builder.builder_config, "jpeg_quality", features_lib.JPEG_QUALITY)
    return {"short_side": int(min(width, height)), "jpeg_quality": int(quality)}


def _sequence_matches(name: str, wanted) -> bool:
    """``wanted`` names the sequence ``name``: the same string, or a number equal to its last number."""
    if isinstance(wanted, (int, np.integer)) or (isinstance(wanted, str) and wanted.isdigit()):
        digits = re.findall(r"\d+", name)
        return bool(digits) and int(digits[-1]) == int(wanted)
    return name == wanted


def validation_rows(config, train: PoseTable) -> np.ndarray:
    """Bool ``(N,)``: which rows of the (canonically ordered) training split form the validation set."""
    mode = config.validation_mode
    mask = np.zeros(len(train), bool)
    if mode == "last_fraction":
        fraction = float(config.validation_fraction)
        if not 0.0 <= fraction < 1.0:
            raise ValueError(f"config.validation_fraction: expected 0 <= fraction < 1, got {fraction}")
        count = int(math.floor(len(train) * fraction))
        if count:
            mask[len(train) - count :] = True
        return mask
    if mode != "sequences":
        raise ValueError(f"config.validation_mode: expected one of {VALIDATION_MODES}, got {mode!r}")
    wanted = tuple(config.validation_sequences)
    if not wanted:
        raise ValueError("config.validation_sequences: expected at least one sequence for validation_mode 'sequences'")
    names = sorted(set(train.sequence), key=labels_lib.natural_key)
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


def subsample_rows(count: int, maximum: int) -> np.ndarray:
    """``maximum`` evenly spaced row indices out of ``count`` (all rows when ``maximum`` is 0 or >= count)."""
    if maximum <= 0 or maximum >= count:
        return np.arange(count)
    return np.unique(np.floor(np.arange(maximum) * (count / maximum)).astype(np.int64))


def select_frames(config, subset: str) -> PoseTable:
    """Raw poses of ``subset``: ``"train"`` (after carving validation and ``max_train_frames``),
    ``"validation"`` (carved from the TFDS train split) or ``"test"`` (the TFDS test split, subsampled to
    ``max_test_frames`` evenly spaced frames of its canonical order; 0 = all)."""
    if subset not in SUBSETS:
        raise ValueError(f"subset: expected one of {SUBSETS}, got {subset!r}")
    if subset == "test":
        test = load_poses(config, "test")
        if int(config.max_test_frames) > len(test):
            logging.info("%s: config.max_test_frames = %d, but the test split has %d frames: all are used",
                         config.dataset, config.max_test_frames, len(test))
        return test.take(subsample_rows(len(test), int(config.max_test_frames)))
    train = load_poses(config, "train")
    held_out = validation_rows(config, train)
    if subset == "validation":
        return train.take(np.flatnonzero(held_out))
    kept = train.take(np.flatnonzero(~held_out))
    return kept.take(subsample_rows(len(kept), int(config.max_train_frames)))


def load_scene_points(config) -> np.ndarray:
    """The whole cleaned point cloud of ``config.dataset``'s scene: float64 ``(N, 3)``, world metres.

    Read from ``features.SCENE_POINTS_FILE`` next to the prepared data (prepared first if needed):
    Cambridge, the cleaned ``reconstruction.nvm`` points (their colours: ``datasets.points.read_scene_points``);
    7-Scenes and the synthetic scenes, the union of the frames' stored samples.

    Raises:
      FileNotFoundError: the dataset was prepared by a builder version that stored no cloud.
    """
    builder = prepare(config)
    return np.asarray(points_lib.read_scene_points(builder.data_path)["points"], np.float64)
