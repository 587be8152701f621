"""TFDS builder for Microsoft 7-Scenes (Shotton et al., CVPR 2013; Glocker et al., ISMAR 2013).

``tfds.builder("seven_scenes/chess")`` (after ``import datasets``); configs ``chess``, ``fire``, ``heads``,
``office``, ``pumpkin``, ``redkitchen``, ``stairs``. Splits ``train`` / ``test`` are the official ones,
read from the scene's ``TrainSplit.txt`` / ``TestSplit.txt`` (``sequence12`` is sequence 12: the whole
number is parsed). Source: ``<manual_dir>/<scene>.zip``, else its extracted ``<manual_dir>/<scene>/``
(nested ``seq-XX.zip`` or extracted ``seq-XX/`` folders: :func:`open_sequence`), else the official download
from download.microsoft.com (``scene_builder.locate_scene``); nested zips are read in place.

Each sequence holds ``seq-XX/frame-XXXXXX.color.png`` (640x480), ``.depth.png`` and ``.pose.txt``, a 4x4
camera-to-world matrix (``labels.parse_seven_scenes_pose``): its rotation is stored as a unit quaternion
``wxyz``, ``w >= 0``, its translation column is the camera centre (world metres). ``Thumbs.db`` and other
files are ignored. Dropped poses (non-finite, not a rotation, farther than ``max_abs_position``) are logged
and listed in ``info.metadata["cleaning"]``.

3D points (1.2.0): each frame stores a sample of its depth map back-projected to the world with the depth
camera's intrinsics (:meth:`Builder._frame_example`); the union of the samples is the scene cloud
(``features.SCENE_POINTS_FILE``). ``intrinsics`` (1.3.0) are the colour camera's, the camera of the stored
image: focal :data:`COLOR_FOCAL_PX` (525 px) with the principal point at the centre of the 640x480 frame
(the Kinect v1 RGB camera's nominal focal, the figure commonly used for 7-Scenes colour images, e.g. by the
DSAC* and hloc pipelines), scaled to the stored image size; 1.1.0-1.2.0 stored the depth camera's 585 px.
Colour and depth are not registered (separate sensors a few cm apart, the ``.pose.txt`` matrices are the
depth sensor's), so projecting the depth points through the colour intrinsics is approximate.
"""

from __future__ import annotations

import dataclasses
import re

import tensorflow_datasets as tfds

import numpy as np

from datasets import features as features_lib
from datasets import labels as labels_lib
from datasets import points as points_lib
from datasets import scene_builder
from datasets import sources

_URL = "http://download.microsoft.com/download/2/8/5/28564B23-0828-408F-8631-23B1EFF1DAC8/{scene}.zip"
SPLIT_FILES = {"train": "TrainSplit.txt", "test": "TestSplit.txt"}
_COLOR = re.compile(r"^frame-(?P<frame>\d+)\.color\.png$")
#: Colour camera (Kinect v1 RGB) nominal focal, px at 640x480, as commonly used for 7-Scenes colour images
#: (e.g. DSAC*, hloc); not calibrated per scene, not registered to the depth camera. The depth camera's
#: 585 px, which back-projects the depth maps, is ``points.SEVEN_SCENES_DEPTH_INTRINSICS``.
COLOR_FOCAL_PX = 525.0
#: Colour camera ``(fx, fy, cx, cy)`` of a :data:`COLOR_SIZE` frame, principal point at the image centre:
#: the stored ``intrinsics`` (scaled to the stored image size).
COLOR_SIZE = (640, 480)
COLOR_INTRINSICS = (COLOR_FOCAL_PX, COLOR_FOCAL_PX, COLOR_SIZE[0] / 2.0, COLOR_SIZE[1] / 2.0)


@dataclasses.dataclass(eq=False)
class SevenScenesConfig(scene_builder.SceneConfig):
    """One 7-Scenes scene (``scene`` is ``chess``...; the shared fields: ``SceneConfig``).

    Attributes:
      orthogonality_tolerance: rotation blocks with ``max |R^T R - I|`` above this are dropped.
    """

    orthogonality_tolerance: float = 1e-2


def _config(scene: str, train: str, test: str, frames: str) -> SevenScenesConfig:
    return SevenScenesConfig(
        name=scene,
        scene=scene,
        url=_URL.format(scene=scene),
        description=f"7-Scenes {scene}: train sequences {train}, test sequences {test} ({frames} frames).",
    )


SCENE_CONFIGS = (
    _config("chess", "1,2,4,6", "3,5", "4000/2000"),
    _config("fire", "1,2", "3,4", "2000/2000"),
    _config("heads", "2", "1", "1000/1000"),
    _config("office", "1,3,4,5,8,10", "2,6,7,9", "6000/4000"),
    _config("pumpkin", "2,3,6,8", "1,7", "4000/2000"),
    _config("redkitchen", "1,2,5,7,8,11,13", "3,4,6,12,14", "7000/5000"),
    _config("stairs", "2,3,5,6", "1,4", "2000/1000"),
)


def sequence_name(number: int) -> str:
    """``3 -> "seq-03"``, the official sequence folder / zip name."""
    return f"seq-{number:02d}"


def open_sequence(scene_tree: sources.Tree, number: int, *, split_file: str, line: int) -> sources.Tree:
    """The tree rooted at sequence ``number``'s folder (``seq-XX/`` of ``seq-XX.zip``, or ``seq-XX/``).

    Raises:
      ValueError: the split file names a sequence that is not there, or the zip holds another sequence.
    """
    name = sequence_name(number)
    if scene_tree.exists(f"{name}.zip"):
        archive = scene_tree.open_zip(f"{name}.zip")
        if archive.is_dir(name):
            return archive.subtree(name)
        found = archive.top_level()
        archive.close()
        raise ValueError(
            f"{scene_tree.describe(name + '.zip')}: expected a folder '{name}/' of frame-XXXXXX.color.png and "
            f".pose.txt files, found {found!r} (the zip of another sequence?)"
        )
    if scene_tree.is_dir(name):
        return scene_tree.subtree(name)
    raise ValueError(
        f"{scene_tree.describe(split_file)} line {line}: names sequence {number}, but neither "
        f"{scene_tree.describe(name + '.zip')} nor the folder {scene_tree.describe(name)}/ exists"
    )


def _frame_files(tree: sources.Tree) -> tuple[dict[str, tuple[str, int]], dict[str, str], dict[str, str]]:
    """The files of one sequence folder: ``({colour image: (pose file, frame number)}, {pose file: colour
    image}, {depth map: colour image})``.

    Raises:
      ValueError: a colour image without its pose file or depth map, or a folder without colour images.
    """
    colors = {}
    for path in tree.list_files(""):
        match = _COLOR.match(path)
        if match is None:
            continue  # depth maps, Thumbs.db, anything else
        pose = path.replace(".color.png", ".pose.txt")
        if not tree.exists(pose):
            raise ValueError(f"{tree.describe(path)}: expected its pose file {tree.describe(pose)}, missing")
        colors[path] = (pose, int(match["frame"]))
    if not colors:
        raise ValueError(f"{tree.describe()}: expected frame-XXXXXX.color.png files, found none")
    poses = {pose: path for path, (pose, _) in colors.items()}
    depths = {path.replace(".color.png", ".depth.png"): path for path in colors}
    for depth, path in depths.items():
        if not tree.exists(depth):
            raise ValueError(f"{tree.describe(path)}: expected its depth map {tree.describe(depth)}, missing")
    return colors, poses, depths


class Builder(scene_builder.SceneBuilder):
    """7-Scenes, one config per scene (see the module docstring)."""

    VERSION = tfds.core.Version("1.3.0")
    RELEASE_NOTES = {
        "1.0.0": "First release: 7 scenes, official splits, camera-to-world quaternions.",
        "1.0.1": scene_builder.SCIPY_QUATERNIONS_NOTE,
        "1.1.0": "New features points, points_valid (a sample of each frame's depth map back-projected to the "
                 "world) and intrinsics (depth camera, scaled to the stored image); the scene cloud (union of "
                 "the samples) in scene_points.npz; metadata 'points'. Images and poses unchanged.",
        "1.2.0": "Each frame's depth points are spread over the map (datasets.points.sample_pixels); 1.1.0 took "
                 "them evenly spaced in raster order, from four columns only. Images and poses unchanged.",
        "1.3.0": "The intrinsics feature is the colour camera's (focal 525 px, principal point at the centre of "
                 "640x480, scaled to the stored image) instead of the depth camera's 585 px. Nothing else "
                 "changed: images, poses, points (still back-projected with the depth camera's 585 px) and the "
                 "scene cloud are those of 1.2.0.",
    }
    BUILDER_CONFIGS = list(SCENE_CONFIGS)
    DEFAULT_BUILDER_CONFIG_NAME = "chess"
    HOMEPAGE = "https://www.microsoft.com/en-us/research/project/rgb-d-dataset-7-scenes/"
    SCENE_FILES = scene_builder.SceneFiles(
        dataset="7-Scenes", markers=SPLIT_FILES, contents="and seq-XX.zip (or seq-XX/) sequences"
    )
    ORIENTATION = "camera-to-world unit quaternion wxyz, w >= 0 (from the 4x4 pose matrices)"
    MANUAL_DOWNLOAD_INSTRUCTIONS = scene_builder.manual_download_instructions(
        get="get '<scene>.zip' (chess, fire, heads, office, pumpkin, redkitchen, stairs) from Microsoft "
            "Research's 'RGB-D Dataset 7-Scenes' page "
            "(https://www.microsoft.com/en-us/research/project/rgb-d-dataset-7-scenes/)",
        put="either the zip or its extracted '<scene>/' folder (TrainSplit.txt, TestSplit.txt, seq-XX.zip or "
            "seq-XX/)")

    def _split_generators(self, dl_manager: tfds.download.DownloadManager):
        tree = self._scene_tree(dl_manager)
        splits = {}
        generators = {}
        cleaning = {}
        for split, file in SPLIT_FILES.items():
            numbers = labels_lib.parse_split_file(tree.read_bytes(file).decode("utf-8-sig"), file=tree.describe(file))
            sequences = [open_sequence(tree, n, split_file=file, line=line) for n, line in numbers.items()]
            splits[split] = [sequence_name(n) for n in numbers]
            cleaning[split] = labels_lib.DropLog()
            generators[split] = self._generate_examples(list(zip(splits[split], sequences)), cleaning[split])
        self._record_metadata(tree, {}, sequences=splits, points={
            "source": "depth maps (.depth.png, mm; 0 and 65535 invalid), depth camera (fx, fy, cx, cy) = "
                      f"{points_lib.SEVEN_SCENES_DEPTH_INTRINSICS} at {points_lib.SEVEN_SCENES_DEPTH_SIZE}",
            "points_per_frame": features_lib.POINTS_PER_FRAME,
            "intrinsics": f"colour camera (fx, fy, cx, cy) = {COLOR_INTRINSICS} at {COLOR_SIZE} (nominal Kinect v1 "
                          "RGB focal, not registered to the depth camera) scaled to the stored image size; pixel "
                          "centres at integers",
        })
        self._cleaning = cleaning
        self._scene_points: list[np.ndarray] = []
        return generators

    def _generate_examples(self, sequences: list[tuple[str, sources.Tree]], drops: labels_lib.DropLog):
        """The examples of ``sequences`` (``[(name, tree)]``) in storage order; writes the scene cloud last."""
        for name, tree in sequences:
            colors, poses, depths = _frame_files(tree)
            kinds = {**{m: "pose" for m in poses}, **{m: "depth" for m in depths}}
            pending: dict[str, dict] = {}
            for member, data in tree.read_many(list(colors) + list(poses) + list(depths)):
                path = poses.get(member) or depths.get(member) or member
                entry = pending.setdefault(path, {})
                entry[kinds.get(member, "image")] = data
                if len(entry) < 3:
                    continue
                del pending[path]
                example = self._frame_example(name, tree, path, colors[path], entry, drops)
                if example is not None:
                    yield example["image_path"], example
            self._record_cleaning()
        points_lib.write_scene_points(self.data_path, np.concatenate(self._scene_points or [np.zeros((0, 3))]))

    def _frame_example(self, name: str, tree: sources.Tree, path: str, files: tuple[str, int], entry: dict,
                       drops: labels_lib.DropLog) -> dict | None:
        """The example of colour image ``path`` of sequence ``name`` (``files``: its pose file and frame
        number; ``entry``: the bytes of its ``image``, ``pose`` and ``depth``), or None for a dropped pose.

        ``points`` is a sample spread over the depth map (``points.sample_pixels``) of at most
        ``features.POINTS_PER_FRAME`` of its pixels (16-bit PNG, millimetres; 0 and 65535 skipped),
        back-projected with the depth camera's intrinsics (``points.SEVEN_SCENES_DEPTH_INTRINSICS``: 585 px,
        principal point (320, 240) for 640x480, scaled to the depth map's size) and mapped to the world by
        the frame's cleaned pose (the ``.pose.txt`` matrices are the depth sensor's). ``intrinsics`` are the
        colour camera's (:data:`COLOR_INTRINSICS`, 525 px) scaled to the stored image size, the camera of the
        stored image; it is not registered to the depth sensor (a few cm away), so projections of the points
        through them with the label pose are approximate. The sample is also kept for the scene cloud.
        """
        config = self.builder_config
        image_path = f"{name}/{path}"
        cleaned = labels_lib.parse_seven_scenes_pose(
            entry["pose"].decode("utf-8-sig"),
            file=tree.describe(files[0]),
            image_path=image_path,
            drops=drops,
            max_abs_position=config.max_abs_position,
            orthogonality_tolerance=config.orthogonality_tolerance,
        )
        if cleaned is None:
            return None
        depth = points_lib.read_depth_png(entry["depth"], where=tree.describe(path.replace(".color.png", ".depth.png")))
        camera = points_lib.scale_intrinsics(points_lib.SEVEN_SCENES_DEPTH_INTRINSICS,
                                             points_lib.SEVEN_SCENES_DEPTH_SIZE, (depth.shape[1], depth.shape[0]))
        sample = points_lib.backproject_depth(depth, camera, cleaned[0], cleaned[1])
        self._scene_points.append(sample[0][sample[1]].astype(np.float64))
        return self._pose_example(
            entry["image"],
            where=tree.describe(path),
            position=cleaned[0],
            orientation=cleaned[1],
            image_path=image_path,
            sequence=name,
            frame=files[1],
            points=sample,
            camera=COLOR_INTRINSICS,
            camera_size=COLOR_SIZE,
        )

    def _record_cleaning(self) -> None:
        """Copies the running drop counts into the metadata (written after generation)."""
        self.info.metadata["cleaning"] = {split: drops.to_dict() for split, drops in self._cleaning.items()}
