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

3D points (1.1.0): ``reconstruction.nvm`` (VisualSFM, read from the same zip or folder; ``datasets.nvm``)
is cleaned like the poses (non-finite or farther than ``max_abs_position`` points dropped, logged and
counted in ``info.metadata["points"]``). Each frame stores ``points``: an evenly spaced sample of at most
``features.POINTS_PER_FRAME`` of the cleaned points its nvm camera observes (matched by image name, the
nvm's ``.jpg`` against the release's ``.png``), and ``intrinsics``: the nvm focal length, assumed to be in
pixels of the full-size frame (the reconstruction was made on the 1920x1080 images; its measurements are
relative to their centre), scaled by stored / original width and height, principal point at the stored
image's centre. A frame without an nvm camera stores no points (``points_valid`` all False) and the
median focal of the model; such frames are listed in the metadata. The scene's whole cleaned cloud (with
colours) is ``features.SCENE_POINTS_FILE`` next to the prepared data (``datasets.frames.load_scene_points``).
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import tensorflow_datasets as tfds

from datasets import features as features_lib
from datasets import labels as labels_lib
from datasets import nvm as nvm_lib
from datasets import points as points_lib
from datasets import scene_builder
from datasets import sources

log = logging.getLogger(__name__)

_REPOSITORY = "https://www.repository.cam.ac.uk/bitstream/handle/1810"
LABEL_FILES = {"train": "dataset_train.txt", "test": "dataset_test.txt"}
RECONSTRUCTION = "reconstruction.nvm"


@dataclasses.dataclass(eq=False)
class CambridgeConfig(scene_builder.SceneConfig):
    """One Cambridge Landmarks scene (``scene`` is ``KingsCollege``...; the shared fields: ``SceneConfig``).

    Attributes:
      unit_tolerance: quaternions with ``| |q| - 1 |`` above this are counted as renormalised.
    """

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


class Builder(scene_builder.SceneBuilder):
    """Cambridge Landmarks, one config per scene (see the module docstring)."""

    VERSION = tfds.core.Version("1.1.0")
    RELEASE_NOTES = {
        "1.0.0": "First release: 6 scenes, camera-to-world quaternions, cleaned poses.",
        "1.0.1": "Quaternions computed with scipy, differences of at most ~4e-16 from 1.0.0; float32 labels "
                 "identical; a quaternion with w == 0 exactly takes scipy's sign (first non-zero of x, y, z > 0).",
        "1.1.0": "New features points, points_valid (a sample of the cleaned reconstruction.nvm points each frame "
                 "observes) and intrinsics (nvm focal scaled to the stored image); the scene's cleaned cloud in "
                 "scene_points.npz; metadata 'points'. Images and poses unchanged.",
    }
    BUILDER_CONFIGS = list(SCENE_CONFIGS)
    DEFAULT_BUILDER_CONFIG_NAME = "kings_college"
    HOMEPAGE = "https://www.repository.cam.ac.uk/handle/1810/251342"
    SCENE_FILES = scene_builder.SceneFiles(
        dataset="Cambridge Landmarks", markers=LABEL_FILES, contents="(and seqN/frameNNNNN.png images)"
    )
    ORIENTATION = "camera-to-world unit quaternion wxyz, w >= 0 (conjugate of the file's WPQR)"
    MANUAL_DOWNLOAD_INSTRUCTIONS = (
        "The builder downloads the scene zip itself; if the link is dead, download it by hand from the "
        "University of Cambridge repository (https://www.repository.cam.ac.uk, search 'Cambridge Landmarks' "
        "or use the handle URLs in datasets/cambridge_landmarks/README.md: KingsCollege 1810/251342, "
        "OldHospital 1810/251340, ShopFacade 1810/251336, StMarysChurch 1810/251294, GreatCourt "
        "1810/251291, Street 1810/251292) and put either '<Scene>.zip' itself or its extracted '<Scene>/' "
        "folder (with dataset_train.txt, dataset_test.txt and the seq*/ image folders) in the manual "
        "directory (default <data_dir>/downloads/manual/, or --manual_dir / config.manual_dir)."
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
        model = self._read_model(tree)
        cameras = model.by_image()
        focals = [camera.focal for camera in model.cameras.values()]
        fallback_focal = float(np.median(focals)) if focals else float("nan")
        without = {split: [r.image_path for r in rows if nvm_lib.image_key(r.image_path) not in cameras]
                   for split, rows in records.items()}
        if any(without.values()):
            if not focals:
                raise ValueError(f"{tree.describe(RECONSTRUCTION)}: expected cameras for the labelled images, found none")
            log.warning("%s: %s frames have no camera in %s (stored without points)", config.scene,
                        {k: len(v) for k, v in without.items()}, RECONSTRUCTION)
        points_lib.write_scene_points(self.data_path, model.points, model.colors)
        self._record_metadata(tree, cleaning, points={
            "source": tree.describe(RECONSTRUCTION),
            "num_scene_points": int(len(model.points)),
            "points_per_frame": features_lib.POINTS_PER_FRAME,
            "frames_without_camera": without,
            "fallback_focal_px": fallback_focal,
            "intrinsics": "nvm focal (px of the full-size frame) scaled by stored / original size; principal "
                          "point at the stored image centre; pixel centres at integers",
            **model.cleaning,
        })
        return {split: self._generate_examples(tree, records[split], model, cameras, fallback_focal)
                for split in LABEL_FILES}

    def _read_model(self, tree: sources.Tree) -> nvm_lib.NvmModel:
        """The cleaned ``reconstruction.nvm`` of the scene (an error naming the expected file if missing)."""
        config = self.builder_config
        if not tree.exists(RECONSTRUCTION):
            raise ValueError(f"{tree.describe(RECONSTRUCTION)}: expected the scene's VisualSFM reconstruction "
                             f"(NVM_V3, part of every official scene zip); it is missing")
        return nvm_lib.parse_nvm(
            tree.read_bytes(RECONSTRUCTION).decode("utf-8-sig"), file=tree.describe(RECONSTRUCTION),
            max_abs_position=config.max_abs_position, unit_tolerance=config.unit_tolerance,
        )

    def _generate_examples(self, tree: sources.Tree, records: list[labels_lib.PoseRecord], model: nvm_lib.NvmModel,
                           cameras: dict, fallback_focal: float):
        by_path = {record.image_path: record for record in records}
        for path, data in tree.read_many(list(by_path)):
            record = by_path[path]
            where = f"{tree.describe(path)} ({_where(record.source)})"
            size = points_lib.image_size(data, where=where)
            camera, observed = cameras.get(nvm_lib.image_key(path), (None, np.zeros(0, np.int64)))
            focal = camera.focal if camera is not None else fallback_focal
            yield path, self._pose_example(
                data,
                where=where,
                position=record.position,
                orientation=record.orientation,
                image_path=record.image_path,
                sequence=record.sequence,
                frame=record.frame,
                points=points_lib.pad_points(model.points[observed]),
                camera=points_lib.centred_intrinsics(focal, size),
                camera_size=size,
            )


def _where(source: str) -> str:
    """``"file:line"`` -> ``"file line N"``."""
    file, _, line = source.rpartition(":")
    return f"{file} line {line}"

