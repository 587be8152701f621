"""Ray casting for box scenes: camera rays through pixel centres, nearest hit, and frustum culling.

Frames and units: see ``camera`` (world metres, OpenCV camera, pixel centres at integer ``(u, v)``); face
ids: see ``materials``. One primary ray per pixel. Everything is float32 JAX, traced inside the
renderer's jitted programs; :func:`cast` is exact with or without culling (:func:`frustum_visible` only
skips boxes that no ray of the batch can hit).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from datasets.synthetic_scene.camera import Intrinsics
from datasets.synthetic_scene.materials import SceneArrays


def camera_rays(intrinsics: Intrinsics, rotation):
    """World-frame unit ray directions (B, H, W, 3) through the pixel centres for rotations (B, 3, 3)."""
    u = jnp.arange(intrinsics.width, dtype=jnp.float32)
    v = jnp.arange(intrinsics.height, dtype=jnp.float32)
    x = (u - intrinsics.cx) / intrinsics.fx
    y = (v - intrinsics.cy) / intrinsics.fy
    xx, yy = jnp.meshgrid(x, y)  # (H, W)
    dc = jnp.stack([xx, yy, jnp.ones_like(xx)], axis=-1)
    dc = dc / jnp.linalg.norm(dc, axis=-1, keepdims=True)
    return jnp.einsum("bij,hwj->bhwi", rotation, dc)


def cast(scene: SceneArrays, origins, directions, visible=None):
    """Nearest intersection of rays with the scene.

    Args:
      scene: the scene.
      origins: (P, 3) float32 ray origins (world, m), inside the enclosure and outside every box.
      directions: (P, 3) float32 unit ray directions (world).
      visible: optional (N,) bool; boxes marked False are skipped (``lax.cond``), which must only be done
        for boxes no ray can hit (see ``frustum_visible``), so the result is the same with or without it.

    Returns:
      ``(t, face)``: (P,) float32 distance (m) to the hit and (P,) int32 face id.
    """
    o = [origins[:, a] for a in range(3)]
    d = [directions[:, a] for a in range(3)]
    inv = [1.0 / jnp.where(jnp.abs(x) < 1e-12, jnp.where(x < 0, -1e-12, 1e-12), x) for x in d]
    # Enclosure, seen from the inside: the exit distance along each axis.
    lo_e, hi_e = scene.enclosure
    t_axes = [jnp.where(d[a] > 0, float(hi_e[a]) - o[a], float(lo_e[a]) - o[a]) * inv[a] for a in range(3)]
    best_t = jnp.minimum(jnp.minimum(t_axes[0], t_axes[1]), t_axes[2])
    exit_axis = jnp.where(t_axes[0] == best_t, 0, jnp.where(t_axes[1] == best_t, 1, 2))
    d_exit = jnp.where(exit_axis == 0, d[0], jnp.where(exit_axis == 1, d[1], d[2]))
    enclosure_face = 2 * exit_axis + (d_exit > 0).astype(jnp.int32)
    # Solid boxes: slab test, keep the nearest box index (0 = none).
    best_k = jnp.zeros(best_t.shape, jnp.int32)
    for k in range(scene.boxes.shape[0]):
        lo, hi = scene.boxes[k]
        t_near, t_far = None, None
        for a in range(3):
            t1 = (float(lo[a]) - o[a]) * inv[a]
            t2 = (float(hi[a]) - o[a]) * inv[a]
            near, far = jnp.minimum(t1, t2), jnp.maximum(t1, t2)
            t_near = near if t_near is None else jnp.maximum(t_near, near)
            t_far = far if t_far is None else jnp.minimum(t_far, far)
        hit = (t_near <= t_far) & (t_near > 0.0) & (t_near < best_t)
        new_t, new_k = jnp.where(hit, t_near, best_t), jnp.where(hit, k + 1, best_k)
        if visible is None:
            best_t, best_k = new_t, new_k
        else:
            best_t, best_k = jax.lax.cond(visible[k], lambda a, b: a, lambda a, b: b, (new_t, new_k), (best_t, best_k))
    # Which face of the nearest box: the axis whose entry distance equals t. (Materialised first: a gather
    # in the same fused loop as the slab tests would keep XLA:CPU from vectorising them.)
    best_t, best_k = jax.lax.optimization_barrier((best_t, best_k))
    boxes = jnp.asarray(np.concatenate([scene.enclosure[None], scene.boxes]))  # (N + 1, 2, 3)
    lo_k, hi_k = boxes[best_k, 0], boxes[best_k, 1]
    entry = [jnp.minimum((lo_k[:, a] - o[a]) * inv[a], (hi_k[:, a] - o[a]) * inv[a]) for a in range(3)]
    entry_max = jnp.maximum(jnp.maximum(entry[0], entry[1]), entry[2])
    axis = jnp.where(entry[0] == entry_max, 0, jnp.where(entry[1] == entry_max, 1, 2))
    d_axis = jnp.where(axis == 0, d[0], jnp.where(axis == 1, d[1], d[2]))
    box_face = 6 * best_k + 2 * axis + (d_axis < 0).astype(jnp.int32)
    return best_t, jnp.where(best_k > 0, box_face, enclosure_face).astype(jnp.int32)


def frustum_visible(scene: SceneArrays, intrinsics: Intrinsics, positions, rotations, margin_px: float = 2.0):
    """Whether each box may be seen by any of the cameras: (N,) bool.

    Conservative test: a box is invisible when all 8 corners lie strictly outside one side plane of a
    camera's viewing frustum (the image widened by ``margin_px`` pixels), for every camera.

    Args:
      positions: (B, 3) camera centres (world, m); rotations: (B, 3, 3) camera-to-world.
    """
    lo, hi = scene.boxes[:, 0], scene.boxes[:, 1]
    corners = np.stack([np.stack([(hi if (c >> a) & 1 else lo)[:, a] for a in range(3)], -1) for c in range(8)], 1)  # (N, 8, 3)
    pc = jnp.einsum("bji,bnkj->bnki", rotations, jnp.asarray(corners)[None] - positions[:, None, None, :])  # (B, N, 8, 3)
    x, y, z = pc[..., 0], pc[..., 1], pc[..., 2]
    xl = (-0.5 - margin_px - intrinsics.cx) / intrinsics.fx
    xr = (intrinsics.width - 0.5 + margin_px - intrinsics.cx) / intrinsics.fx
    yt = (-0.5 - margin_px - intrinsics.cy) / intrinsics.fy
    yb = (intrinsics.height - 0.5 + margin_px - intrinsics.cy) / intrinsics.fy
    eps = 1e-3
    outside = (jnp.all(x - xl * z < -eps, axis=-1) | jnp.all(xr * z - x < -eps, axis=-1)
               | jnp.all(y - yt * z < -eps, axis=-1) | jnp.all(yb * z - y < -eps, axis=-1))  # (B, N)
    return jnp.any(~outside, axis=0)
