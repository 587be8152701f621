"""The feature dictionary shared by every pose dataset in this package, and how it is stored.

All builders (``cambridge_landmarks``, ``seven_scenes``, ``synthetic_scene``, ``colmap_scene``) store the
same features (:func:`pose_features`: image, raw camera-to-world pose, the frame's name, its observed 3D
points and camera intrinsics), so the input pipeline and the experiments never special-case a dataset.
Raw poses only: motors depend on ``lam``, a training choice, and are computed by the input pipeline.
The scene's whole cleaned point cloud is a file next to the prepared data (``SCENE_POINTS_FILE``,
``datasets.points.load_scene_points``).

Storage: builders mix in :class:`WithArrayRecordCopy`, so a prepared dataset holds its records twice,
as TFRecord (what ``tfds.load`` / ``as_dataset`` read) and as ArrayRecord (what ``tfds.data_source`` and
the grain pipeline read: random access, no TensorFlow in the training loop; :func:`undecoded_source`).
"""

from __future__ import annotations

import io
import os

import numpy as np
from PIL import Image
import tensorflow_datasets as tfds
from tensorflow_datasets.core import file_adapters


def pose_features() -> tfds.features.FeaturesDict:
    """Returns the ``FeaturesDict`` every pose builder declares:

    - ``image``: JPEG-encoded uint8 ``(H, W, 3)``, resized at prepare time so the shorter side is
      ``short_side`` pixels (``SHORT_SIDE`` by default), aspect ratio kept.
    - ``position``: float64 ``(3,)``, the camera centre in world coordinates, metres.
    - ``orientation``: float64 ``(4,)``, unit quaternion ``(w, x, y, z)`` of the camera-to-world rotation
      (active, scalar first; ``R v R~ == scipy Rotation.from_quat([x, y, z, w]).apply(v)``).
    - ``image_path``: the frame's path relative to the scene root, as written in the official files.
    - ``sequence``: the sequence name (``seq1``, ``seq-03``, ``img_east``, ``train_00``...).
    - ``frame``: the frame number inside its sequence.
    - ``points``: float32 ``(K, 3)``, ``K = POINTS_PER_FRAME``: world coordinates (metres) of 3D points of
      the scene this frame observes, a deterministic sample (``datasets.points.sample_rows``); rows past
      the frame's own points are zero padding, never duplicates.
    - ``points_valid``: bool ``(K,)``, False for the padding rows.
    - ``intrinsics``: float32 ``(4,)`` ``fx, fy, cx, cy`` in pixels of the STORED image, for the camera
      whose pose is the label: pinhole, x right, y down, z forward, the centre of the top-left pixel at
      ``(0, 0)``; a camera point ``p_cam = R^T (p_world - position)`` projects to
      ``(fx X/Z + cx, fy Y/Z + cy)``.
    """
    return tfds.features.FeaturesDict(
        {
            "image": tfds.features.Image(shape=(None, None, 3), dtype=np.uint8, encoding_format="jpeg"),
            # BYTES: stored as raw float64 (tf.train.Example float lists would round to float32).
            "position": tfds.features.Tensor(shape=(3,), dtype=np.float64, encoding=tfds.features.Encoding.BYTES),
            "orientation": tfds.features.Tensor(shape=(4,), dtype=np.float64, encoding=tfds.features.Encoding.BYTES),
            "image_path": tfds.features.Text(),
            "sequence": tfds.features.Text(),
            "frame": tfds.features.Scalar(dtype=np.int64),
            "points": tfds.features.Tensor(shape=(POINTS_PER_FRAME, 3), dtype=np.float32),
            "points_valid": tfds.features.Tensor(shape=(POINTS_PER_FRAME,), dtype=np.bool_),
            "intrinsics": tfds.features.Tensor(shape=(4,), dtype=np.float32),
        }
    )


ARRAY_RECORD = file_adapters.FileFormat.ARRAY_RECORD

#: Rows of every frame's ``points`` / ``points_valid`` (the most 3D points a frame stores).
POINTS_PER_FRAME = 128
#: The scene's cleaned point cloud, next to ``dataset_info.json``: ``np.savez`` with ``points`` float64
#: ``(N, 3)`` world metres (and ``colors`` uint8 ``(N, 3)`` where the source has them).
SCENE_POINTS_FILE = "scene_points.npz"

#: Shorter side (pixels) and JPEG quality of the frames the builders store (PoseNet's resize to 256
#: before 224 crops); TFDS's own JPEG encoder, which stores the synthetic scenes' renders, uses 95 too.
SHORT_SIDE = 256
JPEG_QUALITY = 95


def add_array_record_copy(builder: tfds.core.DatasetBuilder) -> None:
    """Writes an ArrayRecord copy of every split of a prepared builder and records it in its info.

    After this, ``builder.as_data_source()`` / ``tfds.data_source(...)`` work while ``tfds.load`` keeps
    reading the TFRecord files. Each shard is copied record for record (same serialized examples, same
    order), so both formats hold identical data. A no-op when the copy (or an ArrayRecord primary) exists.
    """
    info = builder.info
    if has_array_record(info):
        return
    if info.file_format != file_adapters.FileFormat.TFRECORD:
        raise ValueError(f"{builder.name}: cannot copy {info.file_format} files to array_record (only tfrecord)")
    from tensorflow_datasets.core.utils.lazy_imports_utils import tensorflow as tf  # prepare time only

    writer = file_adapters.ADAPTER_FOR_FORMAT[ARRAY_RECORD]
    for split in info.splits.values():
        template = split.filename_template.replace(filetype_suffix=ARRAY_RECORD.file_suffix)
        targets = sorted(template.sharded_filepaths(split.num_shards))
        for source, target in zip(split.filepaths, targets, strict=True):
            partial = target.parent / f"{target.name}.incomplete"
            records = tf.data.TFRecordDataset(os.fspath(source)).as_numpy_iterator()
            writer.write_examples(partial, ((None, record) for record in records))
            partial.rename(target)
    info.add_alternative_file_format(ARRAY_RECORD)
    info.write_dataset_info_json(builder.data_path)


def has_array_record(info: tfds.core.DatasetInfo) -> bool:
    """Whether the prepared dataset holds ArrayRecord files (primary format or recorded copy)."""
    # Read the proto: DatasetInfo.read_from_directory restores the list there, not in .alternative_file_formats.
    alternatives = set(info.as_proto.alternative_file_formats) | {f.value for f in info.alternative_file_formats}
    return info.file_format == ARRAY_RECORD or ARRAY_RECORD.value in alternatives


class WithArrayRecordCopy:
    """Builder mixin: ``download_and_prepare`` also writes the ArrayRecord copy (:func:`add_array_record_copy`).

    Use as ``class Builder(WithArrayRecordCopy, tfds.core.GeneratorBasedBuilder)``.
    """

    def download_and_prepare(self, *args, **kwargs):
        """Prepares the dataset as usual (TFRecord), then adds the ArrayRecord copy."""
        result = super().download_and_prepare(*args, **kwargs)
        add_array_record_copy(self)
        return result

    def as_data_source(self, *args, **kwargs):
        """Random-access splits read from the ArrayRecord copy (see ``tfds.core.DatasetBuilder``)."""
        if self.info.file_format != ARRAY_RECORD and has_array_record(self.info):
            self.info.set_file_format(ARRAY_RECORD, override=True, override_if_initialized=True)
        return super().as_data_source(*args, **kwargs)


def undecoded_source(builder: tfds.core.DatasetBuilder, split: str):
    """``tfds`` random-access source of ``split`` of a prepared builder, read from its ArrayRecord copy,
    with undecoded images (``example["image"]`` is JPEG bytes)."""
    if builder.info.file_format != ARRAY_RECORD:
        builder.info.set_file_format(ARRAY_RECORD, override=True, override_if_initialized=True)
    return builder.as_data_source(split=split, decoders={"image": tfds.decode.SkipDecoding()})


def stored_image_format(builder: tfds.core.DatasetBuilder) -> dict[str, int]:
    """How a prepared builder stores its frames: ``{"short_side": px, "jpeg_quality": q}``.

    The short side is read off the first stored test frame (any dataset, also the tests' small ones); the
    quality is the builder config's ``jpeg_quality`` where it has one, else ``JPEG_QUALITY``. A photo
    prepared like this (``datasets.transforms.prepare_photo``) is what the network saw in training.
    """
    example = undecoded_source(builder, "test")[0]
    width, height = Image.open(io.BytesIO(example["image"])).size
    quality = getattr(builder.builder_config, "jpeg_quality", JPEG_QUALITY)
    return {"short_side": int(min(width, height)), "jpeg_quality": int(quality)}
