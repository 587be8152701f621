"""Where the reprojection loss puts a camera whose rotation is off: the loss study's fine-tune diagnosis.

For stored frames (true centre ``t``, rotation ``R``, the world points each frame observes): the rotation
is turned by a fixed angle about a random axis and held there, and the reprojection loss
(:func:`posenet.reprojection.reprojection_error`) is minimised over the camera centre alone, starting at
the true centre. At angle 0 the best centre is the true one (the loss's minimum is the true pose:
``tests/datasets/test_synthetic_scene.py``). With the rotation off, the best centre moves: the loss
trades a sideways shift of the camera against the rotation's shift of the image, and a network whose
rotations are off by about that angle lowers its loss by moving its positions away from the truth.

Units: centres and points in metres (world frame), angles in degrees, losses in pixels of the stored
image. :func:`measure` runs it on a study scene; ``experiments.reprojection_diagnosis`` is the command.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
from scipy.spatial.transform import Rotation

from datasets import frames as frames_lib
from posenet import reprojection


def turn(orientation: np.ndarray, angle_deg: float, seed: int = 0) -> np.ndarray:
    """``(N, 4)`` unit quaternions ``(w, x, y, z)`` turned by ``angle_deg`` about random axes (one per
    row, uniform on the sphere, from ``seed``; applied in the camera frame: ``R ∘ turn``)."""
    orientation = np.asarray(orientation, np.float64)
    axis = np.random.default_rng(seed).normal(size=(len(orientation), 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    turned = Rotation.from_quat(orientation[:, [1, 2, 3, 0]]) * Rotation.from_rotvec(np.deg2rad(angle_deg) * axis)
    return turned.as_quat()[:, [3, 0, 1, 2]]


def best_centres(frames: dict, rotation: np.ndarray, clip_px: float, min_depth: float, steps: int = 2000,
                 rate: float = 0.02) -> np.ndarray:
    """The centres ``(N, 3)`` that minimise each frame's reprojection loss with its rotation held at
    ``rotation`` ``(N, 4)``: Adam from the true centres, ``rate`` (m) decaying to a thousandth over
    ``steps``. ``frames``: ``position (N, 3)``, ``orientation (N, 4)``, ``points (N, K, 3)``,
    ``points_valid (N, K)``, ``intrinsics (N, 4)`` (fx, fy, cx, cy)."""
    truth = [jnp.asarray(frames[k], jnp.float32) for k in ("position", "orientation", "points", "points_valid",
                                                           "intrinsics")]
    held = jnp.asarray(rotation, jnp.float32)
    optimiser = optax.adam(optax.exponential_decay(rate, steps, 1e-3))

    def loss(centre):
        return jnp.sum(reprojection.reprojection_error(centre, held, *truth, clip_px, min_depth)[0])

    def step(carry, _):
        centre, state = carry
        updates, state = optimiser.update(jax.grad(loss)(centre), state, centre)
        return (optax.apply_updates(centre, updates), state), None

    start = truth[0]
    (centre, _), _ = jax.lax.scan(step, (start, optimiser.init(start)), None, length=steps)
    return np.asarray(centre, np.float64)


def frame_losses(frames: dict, centre: np.ndarray, rotation: np.ndarray, clip_px: float,
                 min_depth: float) -> np.ndarray:
    """Each frame's reprojection loss ``(N,)`` (pixels) at the pose ``(centre, rotation)``."""
    truth = [jnp.asarray(frames[k], jnp.float32) for k in ("position", "orientation", "points", "points_valid",
                                                           "intrinsics")]
    out, _ = reprojection.reprojection_error(jnp.asarray(centre, jnp.float32), jnp.asarray(rotation, jnp.float32),
                                             *truth, clip_px, min_depth)
    return np.asarray(out, np.float64)


def probe(frames: dict, angles, clip_px: float, min_depth: float, steps: int = 2000, seed: int = 0) -> list[dict]:
    """Per angle (degrees): ``{"angle_deg", "median_shift_m", "p90_shift_m", "median_loss_at_true_centre_px",
    "median_loss_at_best_centre_px"}``, the shift being the best centre's distance from the true one."""
    out = []
    for angle in angles:
        rotation = turn(frames["orientation"], float(angle), seed)
        centre = best_centres(frames, rotation, clip_px, min_depth, steps)
        shift = np.linalg.norm(centre - np.asarray(frames["position"], np.float64), axis=1)
        out.append({"angle_deg": float(angle), "median_shift_m": float(np.median(shift)),
                    "p90_shift_m": float(np.quantile(shift, 0.9)),
                    "median_loss_at_true_centre_px": float(np.median(
                        frame_losses(frames, frames["position"], rotation, clip_px, min_depth))),
                    "median_loss_at_best_centre_px": float(np.median(
                        frame_losses(frames, centre, rotation, clip_px, min_depth)))})
    return out


def measure(config, angles, num_frames: int, steps: int = 2000, seed: int = 0) -> dict:
    """:func:`probe` on ``num_frames`` evenly spaced training frames of ``config``'s dataset (its
    validation walks left out), with its ``reprojection_clip_px`` and ``reprojection_min_depth``."""
    train = frames_lib.select_frames(config, "train")
    rows = frames_lib.subsample_rows(len(train.position), int(num_frames))
    table = {"position": train.position[rows], "orientation": train.orientation[rows],
             "points": train.points[rows], "points_valid": train.points_valid[rows],
             "intrinsics": train.intrinsics[rows]}
    return {"dataset": config.dataset, "frames": int(len(rows)), "steps": int(steps), "seed": int(seed),
            "clip_px": float(config.reprojection_clip_px), "min_depth": float(config.reprojection_min_depth),
            "angles": probe(table, angles, float(config.reprojection_clip_px), float(config.reprojection_min_depth),
                            steps, seed)}
