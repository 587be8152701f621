"""Pinhole camera model, pose conventions and heading-angle rotations for the synthetic scene.

Frames and units (used by every module of ``datasets.synthetic_scene``):

- **World frame**: right-handed, metres, ``z`` up; the ground (courtyard) or floor (room) is ``z = 0``.
- **Camera frame**: OpenCV convention, the one Cambridge Landmarks and 7-Scenes use: the camera looks
  along ``+z``, ``x`` points right in the image, ``y`` points down in the image.
- **Pose**: camera-to-world. ``position`` ``C`` (3,) is the camera centre in the world frame (metres);
  ``rotation`` ``R`` (3, 3) maps camera-frame vectors to world-frame vectors, so its columns are the
  camera's right, down and forward axes in world coordinates. A world point ``X`` has camera
  coordinates ``R.T @ (X - C)``.
- **Quaternion**: ``(w, x, y, z)``, unit, scalar first, active, the same rotation as ``R``:
  ``R v == scipy.spatial.transform.Rotation.from_quat([x, y, z, w]).apply(v)``; stored with ``w >= 0``
  (``datasets.rotations.quaternion_from_matrix``).
- **Pixels**: ``(u, v) = (column, row)``; the centre of the top-left pixel is ``(0, 0)`` (OpenCV), so a
  pixel covers ``[u - 0.5, u + 0.5]``. ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` and a camera-frame
  point ``(x, y, z)`` with ``z > 0`` projects to ``(fx x / z + cx, fy y / z + cy)``.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of an undistorted camera, in pixels (see the module docstring)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_horizontal_fov(cls, width: int, height: int, hfov_deg: float) -> "Intrinsics":
        """Square pixels, principal point at the image centre, horizontal field of view ``hfov_deg``."""
        if width <= 0 or height <= 0 or not 0.0 < hfov_deg < 180.0:
            raise ValueError(f"Intrinsics: need width, height > 0 and 0 < hfov_deg < 180, got {width}, {height}, {hfov_deg}")
        f = 0.5 * width / np.tan(np.deg2rad(hfov_deg) / 2.0)
        return cls(width=width, height=height, fx=float(f), fy=float(f), cx=(width - 1) / 2.0, cy=(height - 1) / 2.0)

    @property
    def matrix(self) -> np.ndarray:
        """The (3, 3) float64 calibration matrix ``K``."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_dict(self) -> dict:
        """Plain-Python dict (JSON-serialisable) for the dataset metadata."""
        return {
            "width": int(self.width),
            "height": int(self.height),
            "fx": float(self.fx),
            "fy": float(self.fy),
            "cx": float(self.cx),
            "cy": float(self.cy),
            "K": self.matrix.tolist(),
        }


def look_rotation(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Camera-to-world rotation matrices from heading angles (radians).

    Args:
      yaw: (*batch,) heading of the optical axis in the world ``xy`` plane, counter-clockwise from ``+x``.
      pitch: (*batch,) elevation of the optical axis above the horizon (positive looks up).
      roll: (*batch,) rotation about the optical axis (positive turns the image clockwise, i.e. the
        camera's right axis tilts down).

    Returns:
      (*batch, 3, 3) float64 rotation ``R`` whose columns are the camera right, down, forward axes.
    """
    yaw, pitch, roll = (np.asarray(a, np.float64) for a in (yaw, pitch, roll))
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    forward = np.stack([cp * cy, cp * sy, sp], axis=-1)
    right0 = np.stack([sy, -cy, np.zeros_like(yaw)], axis=-1)  # horizontal, forward x right0 = down-ish
    down0 = np.cross(forward, right0)
    cr, sr = np.cos(roll)[..., None], np.sin(roll)[..., None]
    right = cr * right0 + sr * down0
    down = -sr * right0 + cr * down0
    return np.stack([right, down, forward], axis=-1)


def project(points: np.ndarray, position: np.ndarray, rotation: np.ndarray, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Projects world points into a camera.

    Args:
      points: (*batch, 3) world points, metres.
      position: (*batch, 3) camera centres, world, metres.
      rotation: (*batch, 3, 3) camera-to-world rotations.
      intrinsics: the pinhole model.

    Returns:
      ``(uv, depth)``: (*batch, 2) pixel coordinates (column, row; OpenCV centres) and (*batch,) camera-frame
      ``z`` in metres (the point is in front of the camera where ``depth > 0``).
    """
    pc = np.einsum("...ji,...j->...i", rotation, np.asarray(points) - np.asarray(position))
    z = pc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intrinsics.fx * pc[..., 0] / z + intrinsics.cx
        v = intrinsics.fy * pc[..., 1] / z + intrinsics.cy
    return np.stack([u, v], axis=-1), z
