"""Pinhole camera model, pose conventions and rotation helpers for the synthetic scene.

Frames and units (used by every module of ``datasets.synthetic_scene``):

- **World frame**: right-handed, metres, ``z`` up; the ground (courtyard) or floor (room) is ``z = 0``.
- **Camera frame**: OpenCV convention, the one Cambridge Landmarks and 7-Scenes use: the camera looks
  along ``+z``, ``x`` points right in the image, ``y`` points down in the image.
- **Pose**: camera-to-world. ``position`` ``C`` (3,) is the camera centre in the world frame (metres);
  ``rotation`` ``R`` (3, 3) maps camera-frame vectors to world-frame vectors, so its columns are the
  camera's right, down and forward axes in world coordinates. A world point ``X`` has camera
  coordinates ``R.T @ (X - C)``.
- **Quaternion**: ``(w, x, y, z)``, unit, scalar first, active, the same rotation as ``R``:
  ``R v == scipy.spatial.transform.Rotation.from_quat([x, y, z, w]).apply(v)``; stored with ``w >= 0``.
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


def quaternion_from_matrix(m: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(w, x, y, z)`` with ``w >= 0`` from rotation matrices.

    Args:
      m: (*batch, 3, 3) proper rotation matrices.

    Returns:
      (*batch, 4) float64, active convention (``R v R~ == m @ v``).
    """
    m = np.asarray(m, np.float64)
    tr = np.trace(m, axis1=-2, axis2=-1)
    diag = np.diagonal(m, axis1=-2, axis2=-1)
    # Four candidate formulas (Shepperd); pick the numerically largest denominator per element.
    cand = np.stack(
        [
            np.stack([1.0 + tr, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
            np.stack([m[..., 2, 1] - m[..., 1, 2], 1.0 + 2 * diag[..., 0] - tr, m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
            np.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1.0 + 2 * diag[..., 1] - tr, m[..., 1, 2] + m[..., 2, 1]], -1),
            np.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1], 1.0 + 2 * diag[..., 2] - tr], -1),
        ],
        axis=-2,
    )  # (*batch, 4, 4)
    choice = np.argmax(np.concatenate([tr[..., None], diag], axis=-1), axis=-1)
    q = np.take_along_axis(cand, choice[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def matrix_from_quaternion(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (*batch, 3, 3) from quaternions ``(w, x, y, z)`` (*batch, 4); normalised inside."""
    q = np.asarray(q, np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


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
