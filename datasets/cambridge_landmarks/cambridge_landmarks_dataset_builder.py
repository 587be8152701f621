"""TFDS builder for Cambridge Landmarks (Kendall, Grimes & Cipolla, ICCV 2015): six outdoor scenes.

``tfds.builder("cambridge_landmarks/kings_college")`` (after ``import datasets``). Each config is one scene;
splits ``train`` / ``test`` come from the scene's ``dataset_train.txt`` / ``dataset_test.txt``, read from
``<manual_dir>/<Scene>.zip``, else the extracted ``<manual_dir>/<Scene>/`` (also ``<Scene>/<Scene>/``), else
the official download (``scene_builder.locate_scene``).

Labels (``labels.parse_cambridge_labels``): ``X Y Z`` is the camera centre (world metres), ``W P Q R`` the
world-to-camera quaternion, stored as its conjugate (camera-to-world), normalised, ``w >= 0``. Poses that
are non-finite or farther than ``max_abs_position`` metres (Great Court has one at ~3e9 m) are dropped,
logged and listed in ``info.metadata["cleaning"]``. Images (1920x1080 PNG) are stored as JPEG, shorter side
256 px.

3D points (1.1.0) come from the scene's ``reconstruction.nvm`` (``datasets.nvm``), cleaned like the poses:
each frame stores a sample of the points its nvm camera observes and the intrinsics of the nvm focal
(:meth:`Builder._with_points`); the whole cloud is ``features.SCENE_POINTS_FILE``. A scene without the nvm
(a partial download, a user's own scene in this layout) is built without points
(:meth:`Builder._without_points`): every frame's ``points_valid`` is False, ``info.metadata["points"]`` is
``"none"``, and what needs points refuses the dataset (``datasets.points.require_points``).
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
        "1.0.1": scene_builder.SCIPY_QUATERNIONS_NOTE,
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
    MANUAL_DOWNLOAD_INSTRUCTIONS = scene_builder.manual_download_instructions(
        get="download it by hand from the University of Cambridge repository (https://www.repository.cam.ac.uk, "
            "search 'Cambridge Landmarks' or use the handle URLs in datasets/cambridge_landmarks/README.md: "
            "KingsCollege 1810/251342, OldHospital 1810/251340, ShopFacade 1810/251336, StMarysChurch "
            "1810/251294, GreatCourt 1810/251291, Street 1810/251292)",
        put="either '<Scene>.zip' itself or its extracted '<Scene>/' folder (with dataset_train.txt, "
            "dataset_test.txt and the seq*/ image folders)")

    def _split_generators(self, dl_manager: tfds.download.DownloadManager):
        tree = self._scene_tree(dl_manager)
        records, cleaning = self._read_labels(tree)
        model = self._read_model(tree)
        if model is None:
            scene, points_metadata = _NO_SCENE_POINTS, self._without_points(tree)
        else:
            scene, points_metadata = self._with_points(tree, model, records)
        self._record_metadata(tree, cleaning, **points_metadata)
        return {split: self._generate_examples(tree, records[split], scene) for split in LABEL_FILES}

    def _read_labels(self, tree: sources.Tree) -> tuple[dict[str, list[labels_lib.PoseRecord]], dict[str, dict]]:
        """``({split: kept records}, {split: DropLog.to_dict()})`` of the label files; every labelled image
        must exist."""
        config = self.builder_config
        records, cleaning = {}, {}
        for split, name in LABEL_FILES.items():
            drops = labels_lib.DropLog()
            records[split] = labels_lib.parse_cambridge_labels(
                tree.read_bytes(name).decode("utf-8-sig"),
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
        return records, cleaning

    def _read_model(self, tree: sources.Tree) -> nvm_lib.NvmModel | None:
        """The cleaned ``reconstruction.nvm`` of the scene, or None when the scene has none."""
        if not tree.exists(RECONSTRUCTION):
            return None
        config = self.builder_config
        return nvm_lib.parse_nvm(
            tree.read_bytes(RECONSTRUCTION).decode("utf-8-sig"), file=tree.describe(RECONSTRUCTION),
            max_abs_position=config.max_abs_position, unit_tolerance=config.unit_tolerance,
        )

    def _with_points(self, tree: sources.Tree, model: nvm_lib.NvmModel,
                     records: dict[str, list[labels_lib.PoseRecord]]) -> tuple["_ScenePoints", dict]:
        """The frames' points and focal lengths from ``model``, and the ``points`` metadata; writes the
        scene cloud with its colours (``features.SCENE_POINTS_FILE``).

        A frame's nvm camera is matched by image name (the nvm's ``.jpg`` against the release's ``.png``,
        ``nvm.image_key``); the frame stores an evenly spaced sample of at most ``features.POINTS_PER_FRAME``
        of the cleaned points that camera observes, and the nvm focal, assumed to be in pixels of the
        full-size frame (the reconstruction was made on the 1920x1080 images; its measurements are relative
        to their centre), scaled by stored / original width and height, principal point at the stored
        image's centre. A frame without an nvm camera stores no points (``points_valid`` all False) and the
        median focal of the model; such frames are listed in the metadata (``frames_without_camera``), the
        dropped points counted there too (``nvm.NvmModel.cleaning``).

        Raises:
          ValueError: labelled frames without a camera in a model that has no camera at all.
        """
        config = self.builder_config
        cameras = model.by_image()
        focals = [camera.focal for camera in model.cameras.values()]
        fallback_focal = float(np.median(focals)) if focals else float("nan")
        without = {split: [r.image_path for r in rows if nvm_lib.image_key(r.image_path) not in cameras]
                   for split, rows in records.items()}
        if any(without.values()):
            if not focals:
                raise ValueError(
                    f"{tree.describe(RECONSTRUCTION)}: expected cameras for the labelled images, found none")
            log.warning("%s: %s frames have no camera in %s (stored without points)", config.scene,
                        {k: len(v) for k, v in without.items()}, RECONSTRUCTION)
        points_lib.write_scene_points(self.data_path, model.points, model.colors)
        metadata = {
            "source": tree.describe(RECONSTRUCTION),
            "num_scene_points": int(len(model.points)),
            "points_per_frame": features_lib.POINTS_PER_FRAME,
            "frames_without_camera": without,
            "fallback_focal_px": fallback_focal,
            "intrinsics": "nvm focal (px of the full-size frame) scaled by stored / original size; principal "
                          "point at the stored image centre; pixel centres at integers",
            **model.cleaning,
        }
        return _ScenePoints(model.points, cameras, fallback_focal), {"points": metadata}

    def _without_points(self, tree: sources.Tree) -> dict:
        """The metadata of a scene without ``reconstruction.nvm``, after one warning saying what is then
        unavailable: ``points`` is ``points.NO_POINTS`` (``"none"``; with an nvm it is the dict of
        :meth:`_with_points`) and ``points_missing`` says what to add. Every frame then stores no points
        (``points_valid`` all False) and intrinsics of unknown focal (``fx = fy = NaN``, principal point at
        the stored image's centre); no scene cloud is written."""
        log.warning("%s: no %s in %s: the scene is built without 3D points (every frame's points invalid, focal "
                    "length unknown, no %s); the point-cloud check and the reprojection loss are unavailable for it",
                    self.builder_config.scene, RECONSTRUCTION, tree.describe(), features_lib.SCENE_POINTS_FILE)
        return {
            "points": points_lib.NO_POINTS,
            "points_missing": f"{tree.describe(RECONSTRUCTION)} is missing: add the scene's {RECONSTRUCTION} "
                              "(its VisualSFM reconstruction, NVM_V3, part of every official scene zip) there",
        }

    def _generate_examples(self, tree: sources.Tree, records: list[labels_lib.PoseRecord], scene: "_ScenePoints"):
        by_path = {record.image_path: record for record in records}
        for path, data in tree.read_many(list(by_path)):
            record = by_path[path]
            where = f"{tree.describe(path)} ({_where(record.source)})"
            size = points_lib.image_size(data, where=where)
            points, focal = scene.of_frame(path)
            yield path, self._pose_example(
                data,
                where=where,
                position=record.position,
                orientation=record.orientation,
                image_path=record.image_path,
                sequence=record.sequence,
                frame=record.frame,
                points=points,
                camera=points_lib.centred_intrinsics(focal, size),
                camera_size=size,
            )


@dataclasses.dataclass(frozen=True)
class _ScenePoints:
    """What each frame stores of the scene's reconstruction.

    Attributes:
      points: float64 ``(N, 3)`` world metres, the cleaned nvm points.
      cameras: ``{nvm.image_key(path): (camera, int64 (n,) indices into points it observes)}``.
      fallback_focal: focal (px of the full-size frame) of a frame without a camera; NaN: none known.
    """

    points: np.ndarray
    cameras: dict
    fallback_focal: float

    def of_frame(self, path: str) -> tuple[tuple[np.ndarray, np.ndarray], float]:
        """``(points.pad_points of the frame's observed points, its focal px)`` for the image ``path``."""
        camera, observed = self.cameras.get(nvm_lib.image_key(path), (None, np.zeros(0, np.int64)))
        focal = camera.focal if camera is not None else self.fallback_focal
        return points_lib.pad_points(self.points[observed]), focal


#: A scene without ``reconstruction.nvm``: no frame observes a point, no focal length is known.
_NO_SCENE_POINTS = _ScenePoints(np.zeros((0, 3)), {}, float("nan"))


def _where(source: str) -> str:
    """``"file:line"`` -> ``"file line N"``."""
    file, _, line = source.rpartition(":")
    return f"{file} line {line}"

