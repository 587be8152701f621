"""The paper's point-cloud error (its Figure 8): a frame's observed points moved by the motors ``M`` and ``M^``.

For one test frame with ground-truth pose ``(t, R)`` (camera-to-world, in the training's target space
``(x - mean) / scale``) and observed world points ``p`` (same space), the points are taken into the
ground-truth camera frame, ``p_cam = R^T (p - t)``, then moved through the sphere by the ground-truth motor
``M`` and by the predicted one ``M^``: ``down(M up(p_cam) M~)`` (``cga.Motor.apply``). ``M`` puts them back
near ``p`` (exactly, up to the 1D-Up distortion); ``M^`` puts them where the prediction says the camera
sees them. The frame's error is the mean over its valid points of ``|M p - M^ p|^2`` (target units
squared; times ``scale^2`` for m^2); NaN for a frame without valid points.

Both motors are first projected onto the valid motors (``cga.Motor.normalize``): a raw network output is
not a motor, and ``down`` of a sandwich by a non-unit element does not move points rigidly. The
per-frame value is :func:`posenet.metrics.point_cloud_error` (what ``eval_step`` reports as
``point_sq_error``); this module adds the moved points (Figure 8), the median frame and the summary.
Host-side, float64.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
from absl import logging

import cga
from experiments.evaluation import plots
from posenet import metrics, reprojection

METRIC = ("paper's point-cloud error: the frame's observed points in the ground-truth camera frame, up, "
          "moved by the ground-truth motor M and by the predicted M^ (both normalised), down; mean squared "
          "distance over the frame's valid points (m^2); rms = its square root (m)")


def moved_points(points, gt_position, gt_orientation, pred_motor, lam) -> tuple[np.ndarray, np.ndarray]:
    """Points ``(*batch, K, 3)`` moved by ``M`` and by ``M^``: both ``(*batch, K, 3)``, float64, target space.

    The steps of :func:`posenet.metrics.point_cloud_error` (which gives the per-frame errors), kept here
    for the points themselves: ``c = R^T (p - t)`` (``posenet.reprojection.camera_points``), ``M`` =
    ``cga.motor_from_pose(t, q, lam)``, both motors normalised, ``down(M up(c) M~)``.

    Args:
      points: observed world points, target space.
      gt_position: ``(*batch, 3)`` ground-truth camera centres, target space.
      gt_orientation: ``(*batch, 4)`` ground-truth camera-to-world quaternions ``(w, x, y, z)``.
      pred_motor: ``(*batch, 8)`` predicted motors (motor order; raw network outputs allowed).
      lam: the 1D-Up radius of the motors (target units).
    """
    with jax.enable_x64(True):
        t = np.asarray(gt_position, np.float64)
        q = np.asarray(gt_orientation, np.float64)
        camera = reprojection.camera_points(np.asarray(points, np.float64), t, q)
        moved = []
        for coeffs in (cga.motor_from_pose(t, q, float(lam)).coeffs, np.asarray(pred_motor, np.float64)):
            motor = cga.Motor(jnp.asarray(coeffs)[..., None, :]).normalize()
            moved.append(np.asarray(motor.apply(camera, float(lam))))
        return moved[0], moved[1]


def point_sq_errors(points, points_valid, gt_position, gt_orientation, pred_motor, lam) -> np.ndarray:
    """The per-frame error ``(N,)`` (target units squared, NaN without valid points) of ``N`` frames,
    ``points`` ``(N, K, 3)``, ``points_valid`` ``(N, K)``: :func:`posenet.metrics.point_cloud_error` on
    the host in float64 (for motors averaged after the network, which ``eval_step`` never saw)."""
    with jax.enable_x64(True):
        f64 = (lambda x: np.asarray(x, np.float64))
        return np.asarray(metrics.point_cloud_error(f64(pred_motor), f64(gt_position), f64(gt_orientation),
                                                    f64(points), f64(points_valid), float(lam)))


def median_frame(values: np.ndarray) -> int | None:
    """Index of the frame at the median of the finite ``values`` (N,): the lower middle one of the sorted
    finite values (an actual frame, also for an even count); None when no value is finite."""
    values = np.asarray(values, np.float64)
    finite = np.flatnonzero(np.isfinite(values))
    if len(finite) == 0:
        return None
    order = finite[np.argsort(values[finite], kind="stable")]
    return int(order[(len(order) - 1) // 2])


def summary(point_sq_error, scale: float, num_valid_points=None, source: str = "eval_step") -> dict:
    """The ``results.json`` ``"point_cloud"`` block.

    Args:
      point_sq_error: ``(N,)`` per-frame errors in target units squared (NaN: no value).
      scale: metres per target unit (``PositionNormalization.scale``); errors are reported in m^2.
      num_valid_points: optional ``(N,)`` valid points per frame; a NaN frame with 0 counts as
        ``frames_without_points``, any other non-finite frame as ``frames_nonfinite``. Without it every
        NaN frame counts as without points.
      source: how the per-frame values were obtained (said in the block).

    Returns a dict: ``metric``, ``source``, ``per_frame_m2`` (N, None where no value), ``median_m2``,
    ``mean_m2``, ``median_rms_m``, ``mean_rms_m`` (root per frame, then the statistic; None without any
    value), ``frames`` (frames with a value), ``frames_without_points``, ``frames_nonfinite``.
    """
    m2 = np.asarray(point_sq_error, np.float64).reshape(-1) * float(scale) ** 2
    finite = np.isfinite(m2)
    if num_valid_points is None:
        no_points = ~finite
    else:
        no_points = ~finite & (np.asarray(num_valid_points).reshape(-1) == 0)
    other = ~finite & ~no_points
    if no_points.any() or other.any():
        logging.warning("point-cloud error: %d frame(s) without valid points and %d with a non-finite value "
                        "are left out of its statistics (listed as null in per_frame_m2)",
                        int(no_points.sum()), int(other.sum()))
    values = m2[finite]
    stat = (lambda f, x: float(f(x)) if len(x) else None)
    return {
        "metric": METRIC,
        "source": source,
        "median_m2": stat(np.median, values),
        "mean_m2": stat(np.mean, values),
        "median_rms_m": stat(np.median, np.sqrt(values)),
        "mean_rms_m": stat(np.mean, np.sqrt(values)),
        "frames": int(finite.sum()),
        "frames_without_points": int(no_points.sum()),
        "frames_nonfinite": int(other.sum()),
        "per_frame_m2": [float(v) if ok else None for v, ok in zip(m2, finite)],
    }


def report(pred: dict, norm, lam: float, averaged: bool, title: str) -> tuple[dict | None, dict | None]:
    """The ``results.json`` ``"point_cloud"`` block and Figure 8's arguments, from :func:`predict_split`'s
    arrays (``pred_motor`` possibly replaced by averaged motors: ``averaged``); ``(None, None)`` when the
    outputs have neither ``point_sq_error`` nor points.

    Per-frame errors come from ``eval_step``, except that they are recomputed on the host
    (:func:`experiments.point_sq_errors`) from the averaged motors (``averaged``) or when
    ``eval_step`` gave none; with averaged motors but no points to recompute them, the block is omitted
    and a warning logged. Figure 8 shows the frame at the median (:func:`median_frame`): its
    valid points moved by ``M`` and ``M^``, decoded to world metres, with both camera centres. The block's
    ``figure8`` entry names that frame, its reported error and the error of the drawn points (m^2).
    """
    has_points = "points" in pred and "points_valid" in pred
    if "point_sq_error" not in pred and not has_points:
        return None, None
    args = (pred["target_position"], pred["orientation"], pred["pred_motor"])
    if has_points and (averaged or "point_sq_error" not in pred):
        err = point_sq_errors(pred["points"], pred["points_valid"], *args, lam)
        source = ("recomputed on the host from the averaged motors (tta / sequence_smoothing)" if averaged
                  else "computed on the host (eval_step gave no point_sq_error)")
    elif averaged:
        logging.warning("point-cloud error omitted: the motors were averaged (tta / sequence_smoothing) and the "
                        "batches have no points to recompute it from")
        return None, None
    else:
        err, source = pred["point_sq_error"], "eval_step"
    num_valid = (np.asarray(pred["points_valid"]) > 0).sum(axis=-1) if has_points else None
    block = summary(err, norm.scale, num_valid, source)
    i = median_frame(err)
    if i is None or not has_points:
        logging.warning("no Figure 8: %s", "no frame has a point-cloud error" if i is None else "no points")
        return block, None
    valid = np.asarray(pred["points_valid"][i]) > 0
    by_gt, by_pred = moved_points(pred["points"][i][valid], *(a[i] for a in args), lam)
    by_gt, by_pred = norm.decode(by_gt), norm.decode(by_pred)
    error = block["per_frame_m2"][i]
    block["figure8"] = {
        "file": os.path.join(plots.FIGURES_DIR, plots.POINT_CLOUD_FIGURE),
        "frame_index": i,
        "image_path": str(pred["image_path"][i]),
        "error_m2": error,
        "drawn_error_m2": float(np.mean(np.sum((by_gt - by_pred) ** 2, axis=-1))),
        "num_points": int(valid.sum()),
    }
    cameras = (norm.decode(np.asarray(pred["target_position"][i], np.float64)),
               norm.decode(np.asarray(pred["pred_position"][i], np.float64)))
    figure = {"by_gt": by_gt, "by_pred": by_pred, "cameras": cameras,
              "title": f"{title}: {pred['image_path'][i]}\npoint-cloud error {error:.3g} m² "
                       f"(RMS {np.sqrt(error):.3g} m), the median frame"}
    return block, figure
