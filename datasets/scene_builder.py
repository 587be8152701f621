"""What the real-scene TFDS builders (Cambridge Landmarks, 7-Scenes) share.

Both read one scene per config from an official ``<scene>.zip`` or its extracted folder, re-encode its images
(``sources.encode_frame``) and store the shared pose features (``features.pose_features``). Here:

- :class:`SceneConfig`: the config fields they share (scene, url, image size and quality, position bound);
- :class:`SceneFiles`: the files that mark a scene root, and the scene tree of a zip or a folder;
- :func:`locate_scene`: manual zip, else manual folder, else the official download;
- :class:`SceneBuilder`: the builder base class (``_info``, the scene tree, the shared metadata keys, one
  example). Each builder module keeps only its label format and its file layout.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar, Mapping

from etils import epath
import numpy as np
import tensorflow_datasets as tfds

from datasets import features as features_lib
from datasets import points as points_lib
from datasets import sources


SCIPY_QUATERNIONS_NOTE = (  # the 1.0.1 release of the Cambridge and 7-Scenes builders
    "Quaternions computed with scipy, differences of at most ~4e-16 from 1.0.0; float32 labels identical; a "
    "quaternion with w == 0 exactly takes scipy's sign (first non-zero of x, y, z > 0).")


def manual_download_instructions(get: str, put: str) -> str:
    """A scene builder's ``MANUAL_DOWNLOAD_INSTRUCTIONS``: where to ``get`` the zip by hand when its link
    is dead, and what to ``put`` in the manual directory."""
    return (f"The builder downloads the scene zip itself; if the link is dead, {get} and put {put} in the "
            "manual directory (default <data_dir>/downloads/manual/, or --manual_dir / config.manual_dir).")


@dataclasses.dataclass(eq=False)
class SceneConfig(tfds.core.BuilderConfig):
    """One scene of a real dataset.

    Attributes:
      scene: folder / zip name of the scene in the official release (``KingsCollege``, ``chess``).
      url: official download URL of ``<scene>.zip``.
      short_side: images are resized so their shorter side has this many pixels.
      jpeg_quality: JPEG quality of the stored images.
      max_abs_position: poses with ``||position||_2`` above this (metres) are dropped.
    """

    scene: str = ""
    url: str = ""
    short_side: int = features_lib.SHORT_SIDE
    jpeg_quality: int = features_lib.JPEG_QUALITY
    max_abs_position: float = 1e4


@dataclasses.dataclass(frozen=True)
class SceneFiles:
    """The files every root of a scene holds, used to find that root in a zip or a folder.

    Attributes:
      dataset: the dataset's name in messages (``"Cambridge Landmarks"``).
      markers: ``{split: file}`` that every scene root holds (label or split files), in split order.
      contents: what else an extracted scene folder holds, for the error message.
    """

    dataset: str
    markers: Mapping[str, str]
    contents: str

    def is_scene_root(self, tree: sources.Tree) -> bool:
        """Whether ``tree`` holds every marker file."""
        return all(tree.exists(name) for name in self.markers.values())

    def tree_from_zip(self, path: epath.PathLike, scene: str) -> sources.Tree:
        """Opens ``<scene>.zip`` and returns the tree rooted at its ``<scene>/`` folder (or its top level).

        Raises:
          ValueError: the zip holds no ``<scene>/<marker>`` files (for instance the zip of another scene).
        """
        archive = sources.open_zip_file(path)
        for tree in (archive.subtree(f"{scene}/"), archive):
            if self.is_scene_root(tree):
                return tree
        found = archive.top_level()
        archive.close()
        wanted = " and ".join(f"'{scene}/{name}'" for name in self.markers.values())
        raise ValueError(
            f"{path}: expected the {self.dataset} scene {scene!r}, i.e. {wanted} inside the zip; "
            f"its top level holds {found!r} (the zip of another scene?)"
        )

    def tree_from_dir(self, path: epath.PathLike, scene: str) -> sources.Tree:
        """Returns the tree of an extracted scene folder, ``<path>`` or ``<path>/<scene>``.

        Raises:
          ValueError: neither holds the marker files.
        """
        root = sources.DirTree(path)
        for candidate in (root, root.subtree(scene)):
            if self.is_scene_root(candidate):
                return candidate
        raise ValueError(
            f"{path}: expected an extracted {self.dataset} {scene!r} folder holding "
            f"{sorted(self.markers.values())} {self.contents}; they are not there"
        )


def locate_scene(dl_manager: Any, config: SceneConfig, files: SceneFiles, instructions: str) -> sources.Tree:
    """The scene's file tree: ``<manual>/<scene>.zip``, else ``<manual>/<scene>/``, else the download of ``url``.

    Raises:
      RuntimeError: the download failed; the message carries the manual download ``instructions``.
      ValueError: the zip or folder found does not hold the scene (see :class:`SceneFiles`).
    """
    scene = config.scene
    try:
        manual = dl_manager.manual_dir
    except AssertionError:  # TFDS raises it when the manual dir is missing or empty.
        manual = None
    if manual is not None:
        if (manual / f"{scene}.zip").exists():
            return files.tree_from_zip(manual / f"{scene}.zip", scene)
        if (manual / scene).is_dir():
            return files.tree_from_dir(manual / scene, scene)
    try:
        extracted = dl_manager.download_and_extract(config.url)
    except Exception as err:
        raise RuntimeError(f"Could not download {config.url} ({type(err).__name__}: {err}). {instructions}") from err
    return files.tree_from_dir(extracted, scene)


class SceneBuilder(features_lib.WithArrayRecordCopy, tfds.core.GeneratorBasedBuilder, skip_registration=True):
    """Base of the real-scene builders: one :class:`SceneConfig` per scene, the shared pose features.

    Subclasses set ``HOMEPAGE``, ``SCENE_FILES``, ``ORIENTATION`` (how the stored orientation comes from
    the files, for the metadata) and ``MANUAL_DOWNLOAD_INSTRUCTIONS``, and implement ``_split_generators``
    (calling :meth:`_scene_tree` and :meth:`_record_metadata`) and ``_generate_examples``.
    """

    HOMEPAGE: ClassVar[str]
    SCENE_FILES: ClassVar[SceneFiles]
    ORIENTATION: ClassVar[str]

    def _info(self) -> tfds.core.DatasetInfo:
        return self.dataset_info_from_configs(
            features=features_lib.pose_features(),
            supervised_keys=None,
            homepage=self.HOMEPAGE,
            metadata=tfds.core.MetadataDict(),
        )

    def _scene_tree(self, dl_manager: tfds.download.DownloadManager) -> sources.Tree:
        """The file tree of the config's scene (see :func:`locate_scene`)."""
        return locate_scene(dl_manager, self.builder_config, self.SCENE_FILES, self.MANUAL_DOWNLOAD_INSTRUCTIONS)

    def _record_metadata(self, tree: sources.Tree, cleaning: dict, **extra: Any) -> None:
        """Writes the shared metadata keys (plus ``extra``, after ``source``) into ``info.metadata``.

        Keys: ``scene``, ``source`` (where the files were read), ``extra``, ``orientation``, ``cleaning``
        (``{split: DropLog.to_dict()}``), ``short_side`` and ``max_abs_position``.
        """
        config = self.builder_config
        self.info.metadata.update(
            {
                "scene": config.scene,
                "source": tree.describe(),
                **extra,
                "orientation": self.ORIENTATION,
                "cleaning": cleaning,
                "short_side": config.short_side,
                "max_abs_position": config.max_abs_position,
            }
        )

    def _pose_example(
        self,
        image: bytes,
        *,
        where: str,
        position: np.ndarray,
        orientation: np.ndarray,
        image_path: str,
        sequence: str,
        frame: int,
        points: tuple[np.ndarray, np.ndarray],
        camera: tuple[float, float, float, float],
        camera_size: tuple[int, int] | None = None,
    ) -> dict:
        """One example of the shared features; ``image`` (an encoded file) is resized and stored as JPEG.

        ``where`` names the image in the error raised when it cannot be decoded. ``points`` is
        ``points.pad_points``'s ``(float32 (K, 3), bool (K,))``; ``camera`` the label camera's
        ``(fx, fy, cx, cy)`` in pixels of an image of ``camera_size`` ``(W, H)`` (default: the source
        image's own size), scaled here to the stored image (``points.scale_intrinsics``).
        """
        config = self.builder_config
        source_size = points_lib.image_size(image, where=where)
        stored_size = sources.resized_size(*source_size, config.short_side)
        return {
            "image": sources.encode_frame(
                image, where=where, short_side=config.short_side, jpeg_quality=config.jpeg_quality
            ),
            "position": position,
            "orientation": orientation,
            "image_path": image_path,
            "sequence": sequence,
            "frame": frame,
            "points": points[0],
            "points_valid": points[1],
            "intrinsics": points_lib.scale_intrinsics(camera, camera_size or source_size, stored_size),
        }
