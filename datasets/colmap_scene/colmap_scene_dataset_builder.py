"""TFDS builder for a user's own scene: a COLMAP reconstruction directory and its images.

``tfds.builder("colmap_scene", data_dir=D).download_and_prepare(download_config=
tfds.download.DownloadConfig(manual_dir=SCENE_DIR))`` (after ``import datasets``), or in a run config
``--config.dataset=colmap_scene --config.manual_dir=SCENE_DIR``. ``SCENE_DIR`` is what
``experiments.reconstruct`` writes: ``images/`` and the sparse model (``datasets.colmap_scene.colmap_model``
reads it and converts COLMAP's conventions to the package's: camera-to-world poses, pixel centres at
integers, pinhole cameras only). Nothing is downloaded.

Features: the shared pose features (``datasets.features``), poses in the model's units (metres when
``reconstruct`` was given a scale), with each frame's observed 3D points of the model
(:meth:`Builder._generate_examples`). Splits: the config's ``split`` rule (:func:`test_names`), recorded in
``info.metadata["split"]``; the two splits hold every registered image once.

One prepared dataset per model: the metadata carries the model's fingerprint and directory; preparing or
loading a prepared ``colmap_scene`` whose model is not ``manual_dir``'s current one (another scene, or the
same scene reconstructed again) is refused in one line with the fix. ``configs/own_scene.py`` keeps each
model's dataset in its own folder, ``SCENE_DIR/tfds/<fingerprint>``, so a new reconstruction is built anew.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import re

import numpy as np
import tensorflow_datasets as tfds

from datasets import features as features_lib
from datasets import labels as labels_lib
from datasets import points as points_lib
from datasets import sources
from datasets.colmap_scene import colmap_model

log = logging.getLogger(__name__)

TEST_LIST = "test_list.txt"
TEST_SEQUENCES = "test_sequences.txt"
SPLITS = ("auto", "test_list", "sequences", "every_k")


@dataclasses.dataclass(eq=False)
class ColmapSceneConfig(tfds.core.BuilderConfig):
    """How a scene is split and stored.

    Attributes:
      split: one of :data:`SPLITS` (see the module docstring).
      every_k: the test split's spacing for ``"every_k"`` (and ``"auto"`` without a test list).
      short_side, jpeg_quality: the stored images' shorter side (px) and JPEG quality.
    """

    split: str = "auto"
    every_k: int = 8
    short_side: int = features_lib.SHORT_SIDE
    jpeg_quality: int = features_lib.JPEG_QUALITY


def sequence_of(name: str) -> str:
    """The sequence of an image name: its first folder, ``images`` for a file at the top."""
    parts = re.split(r"[\\/]", name)
    return parts[0] if len(parts) > 1 else colmap_model.IMAGES_DIR


def frame_numbers(names: list[str]) -> dict[str, int]:
    """Each name's index in natural order among the names of its sequence."""
    out, by_sequence = {}, {}
    for name in names:
        by_sequence.setdefault(sequence_of(name), []).append(name)
    for members in by_sequence.values():
        for i, name in enumerate(sorted(members, key=labels_lib.natural_key)):
            out[name] = i
    return out


def _read_list(path: str) -> list[str]:
    with open(path) as f:
        return [line.strip() for line in f if line.strip() and not line.startswith("#")]


def test_names(config: ColmapSceneConfig, scene_dir: str, names: list[str], numbers: dict[str, int]) -> tuple[set, dict]:
    """The registered names of the test split and the rule as metadata (``{"rule", ...}``).

    Rules (``config.split``): ``"auto"`` (the default) uses ``SCENE_DIR/test_list.txt`` when there is one,
    else ``"every_k"``: every ``every_k``-th frame of each sequence (frames ``k // 2, k // 2 + k, ...``);
    ``"test_list"``: one name per line of ``test_list.txt``; ``"sequences"``: the sequences listed in
    ``SCENE_DIR/test_sequences.txt``.

    Raises:
      ValueError: a test list names an image the model does not hold, a listed sequence does not exist, a
        rule's file is missing, or a rule leaves no training (or no test) image.
    """
    rule = config.split
    if rule not in SPLITS:
        raise ValueError(f"colmap_scene config {config.name!r}: split {rule!r}, expected one of {SPLITS}")
    if rule == "auto":
        rule = "test_list" if os.path.exists(os.path.join(scene_dir, TEST_LIST)) else "every_k"
    if rule == "test_list":
        path = os.path.join(scene_dir, TEST_LIST)
        listed = _read_list(path)
        unknown = sorted(set(listed) - set(names))
        if unknown:
            raise ValueError(f"{path}: {len(unknown)} names are not registered images of the model, e.g. {unknown[:3]}")
        chosen, meta = set(listed), {"rule": "test_list", "file": path}
    elif rule == "sequences":
        path = os.path.join(scene_dir, TEST_SEQUENCES)
        wanted = set(_read_list(path))
        have = {sequence_of(n) for n in names}
        if wanted - have:
            raise ValueError(f"{path}: sequences {sorted(wanted - have)} do not exist (the model's: {sorted(have)})")
        chosen, meta = {n for n in names if sequence_of(n) in wanted}, {"rule": "sequences", "sequences": sorted(wanted)}
    else:
        k = int(config.every_k)
        chosen = {n for n in names if numbers[n] % k == k // 2}
        meta = {"rule": "every_k", "k": k, "frames": f"k // 2 + j k of each sequence (k = {k})"}
    if not chosen or len(chosen) == len(names):
        raise ValueError(f"{scene_dir}: the split rule {meta} gives {len(chosen)} test images of {len(names)}: "
                         "both splits need images")
    return chosen, meta


class Builder(features_lib.WithArrayRecordCopy, tfds.core.GeneratorBasedBuilder):
    """DatasetBuilder for ``colmap_scene`` (see the module docstring)."""

    VERSION = tfds.core.Version("1.0.0")
    RELEASE_NOTES = {"1.0.0": "First release: a COLMAP model and its images, pinhole cameras."}
    BUILDER_CONFIGS = [ColmapSceneConfig(name="default", description="test list if given, else every 8th frame"),
                       ColmapSceneConfig(name="every_8th", split="every_k"),
                       ColmapSceneConfig(name="test_list", split="test_list"),
                       ColmapSceneConfig(name="sequences", split="sequences")]
    DEFAULT_BUILDER_CONFIG_NAME = "default"
    MANUAL_DOWNLOAD_INSTRUCTIONS = (
        "Set manual_dir to the scene directory experiments.reconstruct wrote (images/ and sparse/): "
        "python -m experiments.reconstruct --images=PHOTOS --out=SCENE_DIR")

    def _info(self) -> tfds.core.DatasetInfo:
        return self.dataset_info_from_configs(features=features_lib.pose_features(), supervised_keys=None,
                                              metadata=tfds.core.MetadataDict())

    def check_manual_dir(self, manual_dir) -> None:
        """Refuses a prepared dataset made from another model than ``manual_dir``'s (see the module docstring)."""
        if not manual_dir or not self.is_prepared():
            return
        frames, _, _ = colmap_model.read_frames(os.fspath(manual_dir))
        mine, theirs = self.info.metadata.get("fingerprint"), colmap_model.fingerprint(frames)
        if mine != theirs:
            raise ValueError(
                f"colmap_scene in {self.data_dir} was prepared from model {mine} of {self.info.metadata.get('scene_dir')}, "
                f"but {manual_dir} now holds model {theirs} (reconstructed again?): give another --config.data_dir "
                "(configs/own_scene.py uses SCENE_DIR/tfds/<model fingerprint>), or remove that folder to rebuild")

    def download_and_prepare(self, *args, download_config=None, **kwargs):
        """As TFDS', after refusing a prepared dataset of another scene (:meth:`check_manual_dir`)."""
        if download_config is not None:
            self.check_manual_dir(download_config.manual_dir)
        return super().download_and_prepare(*args, download_config=download_config, **kwargs)

    def _scene_dir(self, dl_manager) -> str:
        try:
            manual = dl_manager.manual_dir
        except AssertionError:
            manual = None
        if manual is None:
            raise ValueError(f"colmap_scene needs manual_dir: {self.MANUAL_DOWNLOAD_INSTRUCTIONS}")
        return os.fspath(manual)

    def _split_generators(self, dl_manager: tfds.download.DownloadManager):
        scene_dir = self._scene_dir(dl_manager)
        images_dir, model_dir = colmap_model.scene_paths(scene_dir)
        frames, cloud, colors = colmap_model.read_model_frames(model_dir)
        if not frames:
            raise ValueError(f"{model_dir}: the model has no registered image")
        names = [f.name for f in frames]
        report = colmap_model.read_report(scene_dir)
        numbers = frame_numbers(list(report.get("image_names", [])) or names)
        test, rule = test_names(self.builder_config, scene_dir, names, numbers)
        self.info.metadata.update({
            "scene_dir": os.path.abspath(scene_dir), "model": os.path.abspath(model_dir),
            "images": os.path.abspath(images_dir),
            "fingerprint": colmap_model.fingerprint(frames), "split": rule,
            "registered": len(frames), "units": report.get("units", "model units (no scale given)"),
            "points": "colmap model"})
        points_lib.write_scene_points(self.data_path, cloud, colors)
        log.info("colmap_scene: %d registered images of %s, %d test (%s)", len(frames), scene_dir, len(test), rule)
        return {"train": self._generate_examples(images_dir, [f for f in frames if f.name not in test], numbers),
                "test": self._generate_examples(images_dir, [f for f in frames if f.name in test], numbers)}

    def _generate_examples(self, images_dir, frames, numbers):
        """The examples of ``frames``: JPEG with shorter side ``short_side``, the camera centre and
        camera-to-world quaternion, ``image_path`` the name given to ``reconstruct`` (relative to
        ``images_dir``), ``sequence`` its sub-folder (``images`` for a flat folder), ``frame`` its index in
        natural order among its sequence's images (``numbers``), ``points`` a sample spread over the image
        (``points.sample_pixels``) of the 3D points the frame observes, and its ``intrinsics``."""
        config = self.builder_config
        for frame in frames:
            path = os.path.join(images_dir, frame.name)
            if not os.path.exists(path):
                raise ValueError(f"{path}: the model registers image {frame.name!r}, but the file is missing")
            with open(path, "rb") as f:
                data = f.read()
            chosen = points_lib.sample_pixels(np.round(frame.pixels[:, 1]).astype(int),
                                              np.round(frame.pixels[:, 0]).astype(int), frame.size[1],
                                              frame.size[0], features_lib.POINTS_PER_FRAME)
            source_size = points_lib.image_size(data, where=path)
            stored = sources.resized_size(*source_size, config.short_side)
            yield frame.name, {
                "image": sources.encode_frame(data, where=path, short_side=config.short_side,
                                              jpeg_quality=config.jpeg_quality),
                "position": frame.position, "orientation": frame.orientation,
                "image_path": frame.name, "sequence": sequence_of(frame.name), "frame": numbers[frame.name],
                "points": points_lib.pad_points(frame.points[chosen])[0],
                "points_valid": points_lib.pad_points(frame.points[chosen])[1],
                "intrinsics": points_lib.scale_intrinsics(frame.intrinsics, frame.size, stored),
            }
