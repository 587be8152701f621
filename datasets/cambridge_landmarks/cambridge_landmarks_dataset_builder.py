"""TFDS builder for Cambridge Landmarks (Kendall, Grimes & Cipolla, ICCV 2015): six outdoor scenes.

``tfds.builder("cambridge_landmarks/kings_college")`` (after ``import datasets``). Each config is one scene;
splits ``train`` / ``test`` come from the scene's ``dataset_train.txt`` / ``dataset_test.txt``.

Source, first found wins:
1. ``<manual_dir>/<Scene>.zip`` (the official archive, read without extracting), or
2. ``<manual_dir>/<Scene>/`` (the extracted folder, also ``<Scene>/<Scene>/`` from a double unzip),
3. otherwise the official zip is downloaded from the University of Cambridge repository.

Labels: ``X Y Z`` is the camera centre in world coordinates (metres); ``W P Q R`` is the quaternion of the
world-to-camera rotation, stored here as its conjugate (camera-to-world), normalised, ``w >= 0``.
Poses that are non-finite or farther than ``max_abs_position`` metres (Great Court has one at ~3e9 m)
are dropped with a warning naming file and line, and listed in ``info.metadata["cleaning"]``.
Images (1920x1080 PNG) are resized so the shorter side is 256 px and stored as JPEG.
"""

from __future__ import annotations

import dataclasses
import logging

import tensorflow_datasets as tfds

from datasets import features as features_lib
from datasets import labels as labels_lib
from datasets import sources

log = logging.getLogger(__name__)

_REPOSITORY = "https://www.repository.cam.ac.uk/bitstream/handle/1810"
LABEL_FILES = {"train": "dataset_train.txt", "test": "dataset_test.txt"}


@dataclasses.dataclass(eq=False)
class CambridgeConfig(tfds.core.BuilderConfig):
    """One Cambridge Landmarks scene.

    Attributes:
      scene: folder / zip name of the scene in the official release (``KingsCollege``).
      url: official download URL of ``<scene>.zip``.
      short_side: images are resized so their shorter side has this many pixels.
      jpeg_quality: JPEG quality of the stored images.
      max_abs_position: poses with ``||X Y Z||_2`` above this (metres) are dropped.
      unit_tolerance: quaternions with ``| |q| - 1 |`` above this are counted as renormalised.
    """

    scene: str = ""
    url: str = ""
    short_side: int = 256
    jpeg_quality: int = 95
    max_abs_position: float = 1e4
    unit_tolerance: float = 1e-3


def _config(name: str, scene: str, handle: str, title: str, description: str) -> CambridgeConfig:
    return CambridgeConfig(
        name=name,
        scene=scene,
        url=f"{_REPOSITORY}/{handle}/{scene}.zip",
        description=f"{title}: {description}",
    )


SCENE_CONFIGS = (
    _config("kings_college", "KingsCollege", "251342", "King's College", "1220 train / 343 test frames, ~142x39 m."),
    _config("old_hospital", "OldHospital", "251340", "Old Hospital", "895 train / 182 test frames, ~48x40 m."),
    _config("shop_facade", "ShopFacade", "251336", "Shop Facade", "231 train / 103 test frames, ~23x36 m."),
    _config(
        "st_marys_church", "StMarysChurch", "251294", "St Mary's Church", "1487 train / 530 test frames, ~59x77 m."
    ),
    _config(
        "great_court",
        "GreatCourt",
        "251291",
        "Great Court",
        "1532 train / 760 test frames, ~97x81 m; one training pose at ~3e9 m is dropped.",
    ),
    _config(
        "street",
        "Street",
        "251292",
        "Street",
        "3015 train (img_east/, img_north/, img_south/, img_west/) / 2923 test (img/) frames, ~500x87 m.",
    ),
)


def _has_labels(tree: sources.Tree) -> bool:
    return all(tree.exists(name) for name in LABEL_FILES.values())


def scene_tree_from_zip(path, scene: str) -> sources.Tree:
    """Opens ``<scene>.zip`` and returns the tree rooted at its ``<scene>/`` folder.

    Raises:
      ValueError: the zip does not hold ``<scene>/dataset_train.txt`` and ``<scene>/dataset_test.txt``
        (for instance the zip of another scene).
    """
    archive = sources.open_zip_file(path)
    for prefix in (f"{scene}/", ""):
        tree = archive.subtree(prefix) if prefix else archive
        if _has_labels(tree):
            return tree
    found = [name for name in archive.top_level()]
    archive.close()
    raise ValueError(
        f"{path}: expected the Cambridge Landmarks scene {scene!r}, i.e. '{scene}/dataset_train.txt' and "
        f"'{scene}/dataset_test.txt' inside the zip; its top level holds {found!r} (the zip of another scene?)"
    )


def scene_tree_from_dir(path, scene: str) -> sources.Tree:
    """Returns the tree of an extracted scene folder (``<path>`` or ``<path>/<scene>``).

    Raises:
      ValueError: neither holds ``dataset_train.txt`` and ``dataset_test.txt``.
    """
    root = sources.DirTree(path)
    for candidate in (root, root.subtree(scene)):
        if _has_labels(candidate):
            return candidate
    raise ValueError(
        f"{path}: expected an extracted Cambridge Landmarks {scene!r} folder holding "
        f"{sorted(LABEL_FILES.values())} (and seqN/frameNNNNN.png images); they are not there"
    )


class Builder(features_lib.WithArrayRecordCopy, tfds.core.GeneratorBasedBuilder):
    """Cambridge Landmarks, one config per scene (see the module docstring)."""

    VERSION = tfds.core.Version("1.0.0")
    RELEASE_NOTES = {"1.0.0": "First release: 6 scenes, camera-to-world quaternions, cleaned poses."}
    BUILDER_CONFIGS = list(SCENE_CONFIGS)
    DEFAULT_BUILDER_CONFIG_NAME = "kings_college"
    MANUAL_DOWNLOAD_INSTRUCTIONS = (
        "The builder downloads the scene zip itself; if the link is dead, download it by hand from the "
        "University of Cambridge repository (https://www.repository.cam.ac.uk, search 'Cambridge Landmarks' "
        "or use the handle URLs in datasets/cambridge_landmarks/README.md: KingsCollege 1810/251342, "
        "OldHospital 1810/251340, ShopFacade 1810/251336, StMarysChurch 1810/251294, GreatCourt "
        "1810/251291, Street 1810/251292) and put either '<Scene>.zip' itself or its extracted '<Scene>/' "
        "folder (with dataset_train.txt, dataset_test.txt and the seq*/ image folders) in the manual "
        "directory (default <data_dir>/downloads/manual/, or --manual_dir / config.manual_dir)."
    )

    def _info(self) -> tfds.core.DatasetInfo:
        return self.dataset_info_from_configs(
            features=features_lib.pose_features(),
            supervised_keys=None,
            homepage="https://www.repository.cam.ac.uk/handle/1810/251342",
            metadata=tfds.core.MetadataDict(),
        )

    def _scene_tree(self, dl_manager: tfds.download.DownloadManager) -> sources.Tree:
        config = self.builder_config
        return sources.locate_scene(
            dl_manager, config.scene, config.url, self.MANUAL_DOWNLOAD_INSTRUCTIONS, scene_tree_from_zip, scene_tree_from_dir
        )

    def _split_generators(self, dl_manager: tfds.download.DownloadManager):
        config = self.builder_config
        tree = self._scene_tree(dl_manager)
        cleaning = {}
        records = {}
        for split, name in LABEL_FILES.items():
            drops = labels_lib.DropLog()
            text = tree.read_bytes(name).decode("utf-8-sig")
            records[split] = labels_lib.parse_cambridge_labels(
                text,
                file=tree.describe(name),
                drops=drops,
                max_abs_position=config.max_abs_position,
                unit_tolerance=config.unit_tolerance,
            )
            for record in records[split]:
                if not tree.exists(record.image_path):
                    raise ValueError(
                        f"{_where(record.source)}: image "
                        f"{record.image_path!r} not found (expected {tree.describe(record.image_path)})"
                    )
            cleaning[split] = drops.to_dict()
            log.info("%s %s: %d frames kept, %d dropped", config.scene, split, len(records[split]), len(drops.dropped))
        self.info.metadata.update(
            {
                "scene": config.scene,
                "source": tree.describe(),
                "orientation": "camera-to-world unit quaternion wxyz, w >= 0 (conjugate of the file's WPQR)",
                "cleaning": cleaning,
                "short_side": config.short_side,
                "max_abs_position": config.max_abs_position,
            }
        )
        return {split: self._generate_examples(tree, records[split]) for split in LABEL_FILES}

    def _generate_examples(self, tree: sources.Tree, records: list[labels_lib.PoseRecord]):
        config = self.builder_config
        by_path = {record.image_path: record for record in records}
        for path, data in tree.read_many(list(by_path)):
            record = by_path[path]
            yield path, {
                "image": sources.encode_frame(
                    data,
                    where=f"{tree.describe(path)} ({_where(record.source)})",
                    short_side=config.short_side,
                    jpeg_quality=config.jpeg_quality,
                ),
                "position": record.position,
                "orientation": record.orientation,
                "image_path": record.image_path,
                "sequence": record.sequence,
                "frame": record.frame,
            }


def _where(source: str) -> str:
    """``"file:line"`` -> ``"file line N"``."""
    file, _, line = source.rpartition(":")
    return f"{file} line {line}"

