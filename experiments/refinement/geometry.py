"""Camera geometry of the refinement: poses as COLMAP wants them, which frames see the same place, and
how far a match is from its epipolar line.

Our poses are camera-to-world: centre ``c`` (world metres) and quaternion ``q`` ``(w, x, y, z)`` of the
rotation ``R_wc`` of an OpenCV camera (looks along +z). COLMAP's ``cam_from_world`` is ``(R_wc^T,
-R_wc^T c)``. Intrinsics ``(fx, fy, cx, cy)`` are in pixels with the centre of the top-left pixel at
``(0, 0)`` (the builders' convention); COLMAP's keypoints put it at ``(0.5, 0.5)``, so its principal point
is ``(cx + 0.5, cy + 0.5)`` (:data:`COLMAP_PIXEL_OFFSET`).
"""

from __future__ import annotations

import numpy as np

from datasets import rotations

COLMAP_PIXEL_OFFSET = 0.5  # COLMAP's pixel (0.5, 0.5) is our (0, 0): the centre of the top-left pixel


def rotation_matrices(quaternions: np.ndarray) -> np.ndarray:
    """Camera-to-world rotations ``(N, 3, 3)`` of quaternions ``(N, 4)`` ``(w, x, y, z)``."""
    return rotations.from_wxyz(np.asarray(quaternions, np.float64).reshape(-1, 4)).as_matrix()


def viewing_directions(quaternions: np.ndarray) -> np.ndarray:
    """Unit optical axes ``(N, 3)`` in the world frame (the cameras' +z) of quaternions ``(N, 4)``."""
    return rotation_matrices(quaternions)[:, :, 2]


def pose_distance(centres_a, directions_a, centres_b, directions_b, depth: float) -> np.ndarray:
    """``(A, B)`` metres: how far apart the views of two sets of cameras are, as the distance of their
    centres plus the distance of the points ``depth`` metres along their optical axes (``centres_*``
    ``(N, 3)`` m, ``directions_*`` ``(N, 3)`` unit). Two cameras at one place looking opposite ways are
    ``2 depth`` apart; two looking at one point from nearby are close."""
    a, b = np.asarray(centres_a, np.float64), np.asarray(centres_b, np.float64)
    seen_a = a + depth * np.asarray(directions_a, np.float64)
    seen_b = b + depth * np.asarray(directions_b, np.float64)
    return (np.linalg.norm(a[:, None] - b[None], axis=-1) + np.linalg.norm(seen_a[:, None] - seen_b[None], axis=-1))


def nearest_frames(distance: np.ndarray, k: int) -> np.ndarray:
    """Int ``(A, min(k, B))``: for each row of a distance matrix ``(A, B)``, its ``k`` nearest columns,
    nearest first (inf distances last)."""
    k = min(int(k), distance.shape[1])
    part = np.argpartition(distance, k - 1, axis=1)[:, :k] if k < distance.shape[1] else np.tile(
        np.arange(distance.shape[1]), (len(distance), 1))
    order = np.argsort(np.take_along_axis(distance, part, axis=1), axis=1, kind="stable")
    return np.take_along_axis(part, order, axis=1)


def cam_from_world(position: np.ndarray, quaternion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(R (N, 3, 3), t (N, 3))`` world-to-camera of camera-to-world poses (centres ``(N, 3)`` m,
    quaternions ``(N, 4)``): ``x_cam = R X + t``."""
    r_wc = rotation_matrices(quaternion)
    r_cw = np.transpose(r_wc, (0, 2, 1))
    t = -np.einsum("nij,nj->ni", r_cw, np.asarray(position, np.float64).reshape(-1, 3))
    return r_cw, t


def pose_from_cam_from_world(r_cw: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera centre ``(3,)`` m and camera-to-world quaternion ``(4,)`` ``(w, x, y, z)``, ``w >= 0``, of
    one world-to-camera pose ``(R (3, 3), t (3,))``."""
    r_cw, t = np.asarray(r_cw, np.float64), np.asarray(t, np.float64)
    return -r_cw.T @ t, rotations.quaternion_from_matrix(r_cw.T)


def calibration_matrix(intrinsics: np.ndarray) -> np.ndarray:
    """``(3, 3)`` K of ``(fx, fy, cx, cy)`` in COLMAP's pixel convention (principal point + 0.5)."""
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    return np.array([[fx, 0.0, cx + COLMAP_PIXEL_OFFSET], [0.0, fy, cy + COLMAP_PIXEL_OFFSET], [0.0, 0.0, 1.0]])


def sampson_distances(points_a: np.ndarray, points_b: np.ndarray, pose_a, pose_b, k_a: np.ndarray,
                      k_b: np.ndarray) -> np.ndarray:
    """``(M,)`` pixels: the Sampson distance of matched keypoints ``points_a``, ``points_b`` ``(M, 2)``
    (COLMAP's pixel convention) of two cameras of known world-to-camera poses ``pose_*`` ``(R (3, 3),
    t (3,))`` and calibration matrices ``k_*`` ``(3, 3)``: the first-order distance of a match from
    satisfying the epipolar constraint the known poses imply."""
    (r_a, t_a), (r_b, t_b) = pose_a, pose_b
    r = r_b @ r_a.T  # camera a -> camera b
    t = t_b - r @ t_a
    tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    f = np.linalg.inv(k_b).T @ (tx @ r) @ np.linalg.inv(k_a)
    xa = np.c_[points_a, np.ones(len(points_a))]
    xb = np.c_[points_b, np.ones(len(points_b))]
    fxa = xa @ f.T
    ftxb = xb @ f
    numerator = np.sum(xb * fxa, axis=1) ** 2
    denominator = fxa[:, 0] ** 2 + fxa[:, 1] ** 2 + ftxb[:, 0] ** 2 + ftxb[:, 1] ** 2
    return np.sqrt(numerator / np.maximum(denominator, 1e-12))
