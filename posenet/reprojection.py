"""The reprojection loss (Kendall & Cipolla 2017): how far a predicted pose moves what the camera sees.

For one frame with ground-truth camera-to-world pose ``(t, R)``, predicted pose ``(t^, R^)``, the world
points ``p_k`` the frame observes (valid ``v_k``) and the pinhole intrinsics ``fx, fy, cx, cy`` (pixels of
the stored image):

    c_k = R^T (p_k - t),    c^_k = R^^T (p_k - t^)                      (camera coordinates)
    pi(c) = (fx X / Z + cx, fy Y / Z + cy)                               (pixels)
    e_k = min(|pi(c^_k)_u - pi(c_k)_u| + |pi(c^_k)_v - pi(c_k)_v|, clip_px)
    loss = sum_k w_k e_k / sum_k w_k,    w_k = v_k [Z(c_k) > min_depth]

The L1 norm, the minimum depth and the clip: :func:`reprojection_error`. Units: pixels whatever
``config.position_normalization``: points and positions share the normalisation ``(p - mean) / scale``,
and the projection is invariant under a common shift and uniform scale (only ``min_depth`` is in
target-space units). The principal point cancels in the difference.
"""

from __future__ import annotations

from typing import Any, Mapping

import jax.numpy as jnp

import cga

POINT_KEYS = ("points", "points_valid", "intrinsics")


def batch_points(batch: Mapping[str, Any], who: str, intrinsics: bool = True):
    """``(points (B, K, 3), points_valid (B, K)[, intrinsics (B, 4)])`` of a batch, shapes checked.

    Raises ``ValueError`` naming the missing key or the bad shape (``who`` names what needs them).
    """
    keys = POINT_KEYS if intrinsics else POINT_KEYS[:2]
    missing = [k for k in keys if k not in batch]
    if missing:
        raise ValueError(
            f"{who} needs a dataset with per-frame points (`points`, `points_valid`, "
            f"`intrinsics`): the batch lacks {missing} (it has {sorted(batch)}); use a dataset whose frames "
            "carry the 3D points they observe, or another config.loss"
        )
    points, valid = jnp.asarray(batch["points"]), jnp.asarray(batch["points_valid"])
    if points.ndim < 2 or points.shape[-1] != 3:
        raise ValueError(f"batch['points'] must have shape (B, K, 3), got {points.shape}")
    if valid.shape != points.shape[:-1]:
        raise ValueError(f"batch['points_valid'] must have shape {points.shape[:-1]} (B, K), got {valid.shape}")
    if not intrinsics:
        return points, valid
    k = jnp.asarray(batch["intrinsics"])
    if k.shape != points.shape[:-2] + (4,):
        raise ValueError(f"batch['intrinsics'] must have shape {points.shape[:-2] + (4,)} (B, 4: fx, fy, cx, cy), "
                         f"got {k.shape}")
    return points, valid, k


def camera_points(points, position, quaternion) -> jnp.ndarray:
    """World points in the camera frame of a camera-to-world pose: ``R^T (p - t)``.

    Args:
      points: ``(*B, K, 3)`` world points (target-space units).
      position: ``(*B, 3)`` camera centres ``t``, same units.
      quaternion: ``(*B, 4)`` camera-to-world rotations ``(w, x, y, z)`` (normalised here).

    Returns:
      ``(*B, K, 3)`` camera coordinates ``(X, Y, Z)``, ``Z`` the depth along the optical axis.
    """
    rotation = cga.matrix_from_rotor(cga.rotor_from_quaternion(quaternion))  # (*B, 3, 3), R v = world
    offset = points - position[..., None, :]
    return jnp.einsum("...kj,...ji->...ki", offset, rotation)  # rows (p - t)^T R = (R^T (p - t))^T


def project(camera, intrinsics) -> jnp.ndarray:
    """Pinhole projection ``(fx X / Z + cx, fy Y / Z + cy)``: ``(*B, K, 3)``, ``(*B, 4)`` -> ``(*B, K, 2)``
    pixels. ``Z`` is used as given (clamp it first)."""
    focal = intrinsics[..., None, 0:2]
    centre = intrinsics[..., None, 2:4]
    return focal * camera[..., 0:2] / camera[..., 2:3] + centre


def reprojection_error(
    pred_position, pred_quaternion, position, quaternion, points, points_valid, intrinsics, clip_px, min_depth
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The per-frame reprojection loss of the module docstring.

    - **L1**: ``e_k`` is the L1 norm of the pixel difference, as Kendall & Cipolla use. Its kink at a
      perfect prediction has the subgradient 0 (``jnp.abs``), so gradients stay finite at the ground truth.
    - **Minimum depth** (``min_depth``, target-space units): points the ground-truth camera sees at depth
      ``<= min_depth`` (behind it or at its centre) are left out (``w_k = 0``); the predicted depth is
      clamped below at ``min_depth`` (``max(Z^, min_depth)``), so the projection stays finite and its
      gradient bounded when the predicted camera has a point behind it (no gradient flows through a
      clamped depth).
    - **Clip** (``clip_px``): a point's error is at most ``clip_px`` pixels, so points projected far off the
      image (or behind the predicted camera) cannot dominate; a clipped point adds ``clip_px`` and carries
      **no gradient**. Starting from a poor pose (random initialisation), most points may be clipped: as
      Kendall & Cipolla, fine-tune from a model trained with another loss (``config.init_from_workdir``).
    - A frame without a used point contributes ``0`` (its count, reported by
      :class:`posenet.losses.PoseLoss` as ``"reprojection_points"``, is 0).

    Args:
      pred_position, position: ``(*B, 3)`` predicted and ground-truth camera centres (target space).
      pred_quaternion, quaternion: ``(*B, 4)`` predicted and ground-truth camera-to-world ``(w, x, y, z)``
        (normalised here; the sign does not matter).
      points: ``(*B, K, 3)`` world points, target space; points_valid: ``(*B, K)``, 1 real, 0 padding.
      intrinsics: ``(*B, 4)`` ``fx, fy, cx, cy`` in pixels.
      clip_px: per-point clip of the L1 pixel error (pixels, > 0).
      min_depth: minimum depth (target-space units, > 0).

    Returns:
      ``(loss (*B,), count (*B,))``: the mean clipped L1 pixel error over the used points (0 where there
      is none) and the number of points used (valid, ground-truth depth > ``min_depth``).
    """
    dtype = pred_position.dtype
    points = jnp.asarray(points, dtype)
    valid = jnp.asarray(points_valid, dtype) > 0
    intrinsics = jnp.asarray(intrinsics, dtype)
    points = jnp.where(valid[..., None], points, 0.0)  # padding may hold anything
    truth = camera_points(points, jnp.asarray(position, dtype), jnp.asarray(quaternion, dtype))
    used = valid & (truth[..., 2] > min_depth)
    truth = truth.at[..., 2].set(jnp.where(used, truth[..., 2], 1.0))  # unused: any finite depth
    pred = camera_points(points, pred_position, pred_quaternion)
    pred = pred.at[..., 2].set(jnp.maximum(pred[..., 2], min_depth))
    l1 = jnp.sum(jnp.abs(project(pred, intrinsics) - project(truth, intrinsics)), axis=-1)
    per_point = jnp.where(used, jnp.minimum(l1, clip_px), 0.0)
    count = jnp.sum(used.astype(dtype), axis=-1)
    return jnp.sum(per_point, axis=-1) / jnp.maximum(count, 1.0), count
