"""Renders frames of a registered box scene: ray cast, shading, tone curve, 8-bit output, batching.

``render`` takes camera poses (world metres, OpenCV camera-to-world, see ``camera``) and returns uint8
images with the depth and face id of every pixel. A scene is registered once under a key
(:func:`register_scene`): scenes are static arguments of the two jitted programs, the ray cast
(``raycast``) and the shading (``shading``), kept separate because compiled as one XLA:CPU fuses them
into a much slower program.

Everything runs in float32 under ``jax.jit`` on the CPU; for a given jax/XLA version and machine the
output bytes are a pure function of the inputs (no randomness, no atomics, no reductions in float), and
each frame's pixels depend only on its own pose (batch padding and frustum culling do not change them).
They do depend on XLA's optimisations, so the renderer always compiles with them on, whatever the
process's ``jax_disable_most_optimizations`` (which a training run may set: ``config.disable_most_optimizations``)
says: a dataset prepared inside such a run is the one a plain build writes (:func:`optimized_compiles`).
"""

from __future__ import annotations

import contextlib
import functools
import threading

import jax
import jax.numpy as jnp
import numpy as np

from datasets.synthetic_scene.camera import Intrinsics
from datasets.synthetic_scene.materials import SceneArrays
from datasets.synthetic_scene.raycast import camera_rays, cast, frustum_visible
from datasets.synthetic_scene.shading import shade

RENDERER_VERSION = "1.0.0"


@functools.partial(jax.jit, static_argnums=(0, 1))
def _cast_jit(scene_key, intrinsics: Intrinsics, positions, rotations):
    scene = _SCENES[scene_key]
    b = positions.shape[0]
    d = camera_rays(intrinsics, rotations).reshape(-1, 3)
    o = jnp.broadcast_to(positions[:, None, :], (b, intrinsics.height * intrinsics.width, 3)).reshape(-1, 3)
    t, face = cast(scene, o, d, frustum_visible(scene, intrinsics, positions, rotations))
    return o, d, t, face


@functools.partial(jax.jit, static_argnums=(0, 1))
def _shade_jit(scene_key, intrinsics: Intrinsics, o, d, t, face):
    scene = _SCENES[scene_key]
    # Display tone curve (close to x ** 0.87, lifts the shadows a little; sqrt is cheap on XLA:CPU where
    # pow is not), then round to 8 bits. Returns the three (P,) uint8 channels separately: stacking them
    # inside the program would double its cost (see ``shade``); the host stacks them.
    out = []
    for x in shade(scene, o, d, t, face, 1.0 / intrinsics.fx):
        x = jnp.clip(x, 0.0, 1.0)
        out.append(jnp.floor((0.74 * x + 0.26 * jnp.sqrt(x)) * 255.0 + 0.5).astype(jnp.uint8))
    return tuple(out)


_OPTIONS_LOCK = threading.Lock()
_optimized_depth = 0
_saved_option = False


@contextlib.contextmanager
def optimized_compiles():
    """Within it, JAX compiles with XLA's optimisations on (``jax_disable_most_optimizations`` False), the
    process's setting restored when the last of the overlapping (e.g. per-thread) uses ends. Every
    renderer call runs in it, so the renderer's compiled programs, which jit caches whatever the option
    said, are always the optimised ones."""
    global _optimized_depth, _saved_option
    with _OPTIONS_LOCK:
        if _optimized_depth == 0:
            _saved_option = bool(jax.config.read("jax_disable_most_optimizations"))
            if _saved_option:
                jax.config.update("jax_disable_most_optimizations", False)
        _optimized_depth += 1
    try:
        yield
    finally:
        with _OPTIONS_LOCK:
            _optimized_depth -= 1
            if _optimized_depth == 0 and _saved_option:
                jax.config.update("jax_disable_most_optimizations", True)


def _render_batch(scene_key, intrinsics: Intrinsics, positions, rotations):
    """One batch: images (B, H, W, 3) uint8, depth (B, H, W) float32 (m), face ids (B, H, W) int32."""
    with optimized_compiles():
        o, d, t, face = _cast_jit(scene_key, intrinsics, positions, rotations)
        img = np.stack([np.asarray(c) for c in _shade_jit(scene_key, intrinsics, o, d, t, face)], axis=-1)
    shape = (positions.shape[0], intrinsics.height, intrinsics.width)
    return img.reshape(shape + (3,)), np.asarray(t).reshape(shape), np.asarray(face).reshape(shape)


_SCENES: dict[str, SceneArrays] = {}


def register_scene(key: str, scene: SceneArrays) -> None:
    """Makes ``scene`` renderable under ``key`` (scenes are static arguments of the jitted renderer)."""
    if key in _SCENES and _SCENES[key] is not scene:
        raise ValueError(f"register_scene: a different scene is already registered as {key!r}")
    _SCENES[key] = scene


def render(scene_key: str, intrinsics: Intrinsics, positions: np.ndarray, rotations: np.ndarray, batch_size: int = 4):
    """Renders frames.

    Args:
      scene_key: key of a scene given to ``register_scene``.
      intrinsics: the pinhole camera.
      positions: (B, 3) camera centres (world, m).
      rotations: (B, 3, 3) camera-to-world rotations (OpenCV camera frame).
      batch_size: frames per jitted call (the last call is padded; the padding is discarded).

    Returns:
      ``(images, depth, face)``: (B, H, W, 3) uint8 sRGB-ish images, (B, H, W) float32 ray length to the
      hit (m) and (B, H, W) int32 face ids.
    """
    positions = np.asarray(positions, np.float32).reshape(-1, 3)
    rotations = np.asarray(rotations, np.float32).reshape(-1, 3, 3)
    n = positions.shape[0]
    out_img, out_t, out_face = [], [], []
    for start in range(0, n, batch_size):
        p = positions[start:start + batch_size]
        r = rotations[start:start + batch_size]
        m = p.shape[0]
        if m < batch_size:
            p = np.concatenate([p, np.repeat(p[-1:], batch_size - m, 0)])
            r = np.concatenate([r, np.repeat(r[-1:], batch_size - m, 0)])
        img, t, face = _render_batch(scene_key, intrinsics, jnp.asarray(p), jnp.asarray(r))
        out_img.append(np.asarray(img)[:m])
        out_t.append(np.asarray(t)[:m])
        out_face.append(np.asarray(face)[:m])
    return np.concatenate(out_img), np.concatenate(out_t), np.concatenate(out_face)
