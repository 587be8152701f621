"""A tiny TFDS pose dataset for the experiments tests (48 train / 12 test frames of 84x100 pixels).

Registered as ``tiny_pose_scene`` when imported. Cameras move along a line with a slow yaw; each image is
a smooth colour pattern whose phase follows the pose, so a network can fit it. Only for tests: fast to
build, same features as the real builders (``datasets.features.pose_features``): each frame's ``points``
are a grid on a plane ``PLANE_DEPTH`` m in front of its camera covering most of the image (its last 8 rows
padding, to exercise ``points_valid``), its ``intrinsics`` a centred pinhole of focal ``FOCAL`` px; the
scene cloud (``features.SCENE_POINTS_FILE``) is the union of the frames' points.
"""

from __future__ import annotations

import numpy as np
import tensorflow_datasets as tfds
from scipy.spatial.transform import Rotation

from datasets import features as features_lib
from datasets import points as points_lib
from datasets import rotations

NUM_TRAIN = 48
NUM_TEST = 12
HEIGHT, WIDTH = 84, 100
FOCAL = 80.0
PLANE_DEPTH = 4.0
INTRINSICS = np.array([FOCAL, FOCAL, (WIDTH - 1) / 2.0, (HEIGHT - 1) / 2.0], np.float32)


def frame_points(position: np.ndarray, orientation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``points.pad_points`` of a grid of pixels (8 px apart) lifted to depth ``PLANE_DEPTH``, world metres."""
    v, u = np.mgrid[4:HEIGHT:8, 4:WIDTH:8].reshape(2, -1).astype(np.float64)
    fx, fy, cx, cy = INTRINSICS.astype(np.float64)
    camera = np.stack([PLANE_DEPTH * (u - cx) / fx, PLANE_DEPTH * (v - cy) / fy, np.full_like(u, PLANE_DEPTH)], -1)
    world = rotations.from_wxyz(orientation).apply(camera) + position
    return points_lib.pad_points(world[: features_lib.POINTS_PER_FRAME - 8])


def frame(index: int, split_offset: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Image uint8 (H, W, 3), position (3,) m, orientation (4,) wxyz of frame ``index``."""
    s = index / 8.0 + split_offset
    position = np.array([4.0 * np.sin(s), 2.0 * s - 3.0, 1.6 + 0.1 * np.cos(2 * s)])
    yaw = 0.6 * np.sin(0.7 * s)
    orientation = rotations.to_wxyz(Rotation.from_euler("zyx", [yaw, 0.05 * s, 0.02]))
    yy, xx = np.mgrid[0:HEIGHT, 0:WIDTH] / np.array([HEIGHT, WIDTH])[:, None, None]
    channels = [
        np.sin(2 * np.pi * (xx * 1.5 + position[0] / 8.0)),
        np.sin(2 * np.pi * (yy * 1.2 + position[1] / 10.0)),
        np.sin(2 * np.pi * (xx + yy + yaw)),
    ]
    image = (np.stack(channels, -1) * 0.5 + 0.5) * 255.0
    return image.astype(np.uint8), position, orientation


class TinyPoseScene(features_lib.WithArrayRecordCopy, tfds.core.GeneratorBasedBuilder):
    """48 train / 12 test frames; see the module docstring."""

    VERSION = tfds.core.Version("1.1.0")

    def _info(self) -> tfds.core.DatasetInfo:
        return tfds.core.DatasetInfo(builder=self, features=features_lib.pose_features())

    def _split_generators(self, dl_manager):
        del dl_manager
        samples = [frame_points(*frame(i, offset)[1:]) for count, offset in ((NUM_TRAIN, 0.0), (NUM_TEST, 0.0625))
                   for i in range(count)]
        points_lib.write_scene_points(self.data_path, np.concatenate([p[v] for p, v in samples]))
        return {"train": self._generate_examples(NUM_TRAIN, 0.0), "test": self._generate_examples(NUM_TEST, 0.0625)}

    def _generate_examples(self, count: int, offset: float):
        for i in range(count):
            image, position, orientation = frame(i, offset)
            points, valid = frame_points(position, orientation)
            yield i, {
                "image": image,
                "position": position,
                "orientation": orientation,
                "image_path": f"seq1/frame{i:05d}.png",
                "sequence": "seq1",
                "frame": i,
                "points": points,
                "points_valid": valid,
                "intrinsics": INTRINSICS,
            }
