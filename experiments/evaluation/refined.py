"""``evaluate --refine``: each evaluated frame's regressed pose refined on a map
(``experiments.refinement.refine``), and what ``results.json["refinement"]`` says of it.

The query of a dataset frame is the frame as stored (its JPEG bytes, decoded as the map's frames were)
with its stored intrinsics; its prior is the pose ``evaluate`` reports without refinement. The
refinement's own uncertainty (estimator ``"refinement"``) is the PnP covariance of the refined frames.
"""

from __future__ import annotations

import numpy as np

from datasets import frames
from experiments.refinement import features
from experiments.refinement import refine as refine_lib
from posenet import metrics

BLOCK_KEYS = ("share_refined", "median_position_m", "median_rotation_deg", "regressed_median_position_m",
              "regressed_median_rotation_deg", "seconds_per_query", "map_frames", "map_points")


def refine_split(config, split: str, image_paths, position: np.ndarray, quaternion: np.ndarray, map_,
                 settings: refine_lib.Settings) -> dict[str, np.ndarray]:
    """``refine_lib.refine`` of the frames ``image_paths`` ``(N,)`` of ``split`` (``"test"``,
    ``"validation"`` or ``"train"`` as ``datasets.frames.select_frames`` takes it) from priors ``position``
    ``(N, 3)`` m and ``quaternion`` ``(N, 4)``; the frames' stored images and intrinsics.

    Raises:
      ValueError: an image path that is not a frame of the split.
    """
    table = frames.select_frames(config, split)
    rows = {str(p): k for k, p in enumerate(table.image_path)}
    missing = [str(p) for p in image_paths if str(p) not in rows]
    if missing:
        raise ValueError(f"{config.dataset} {split}: {len(missing)} evaluated frames are not in the split "
                         f"(e.g. {missing[0]})")
    picked = np.array([rows[str(p)] for p in image_paths], np.int64)
    source = frames.data_source(config, table.split)
    greys = [features.grey(source[int(table.record[k])]["image"], where=str(table.image_path[k])) for k in picked]
    return refine_lib.refine(map_, greys, table.intrinsics[picked].astype(np.float64), position, quaternion, settings)


def errors(done: dict, gt_position: np.ndarray, gt_orientation: np.ndarray) -> dict[str, np.ndarray]:
    """Standard errors ``(N,)`` (m, deg) of the poses :func:`refine_split` returned (refined or kept)."""
    return {"position_error_m": np.asarray(metrics.position_error(done["position"], gt_position), np.float64),
            "rotation_error_deg": np.asarray(metrics.rotation_error(done["quaternion"], gt_orientation), np.float64)}


def block(done: dict, refined_errors: dict, regressed_errors: dict, map_) -> dict:
    """``results.json["refinement"]`` (exactly :data:`BLOCK_KEYS`): the share of frames refined, the median
    errors of the poses with refinement on (refined where refined, regressed elsewhere) and of the same
    frames' regressed poses, the mean refinement seconds per query (the network's time not included), and
    the map's size."""
    summary = refine_lib.summary(map_)
    return {
        "share_refined": float(np.mean(done["refined"])) if len(done["refined"]) else 0.0,
        "median_position_m": float(np.median(refined_errors["position_error_m"])),
        "median_rotation_deg": float(np.median(refined_errors["rotation_error_deg"])),
        "regressed_median_position_m": float(np.median(regressed_errors["position_error_m"])),
        "regressed_median_rotation_deg": float(np.median(regressed_errors["rotation_error_deg"])),
        "seconds_per_query": float(np.mean(done["seconds"])) if len(done["seconds"]) else 0.0,
        "map_frames": summary["map_frames"],
        "map_points": summary["map_points"],
    }


def columns(done: dict, refined_errors: dict) -> dict[str, np.ndarray]:
    """``predictions.csv`` columns: ``refined`` (1/0), ``inliers``, ``refined_position_error_m``,
    ``refined_rotation_error_deg`` and the refined poses ``refined_x, _y, _z, _qw, _qx, _qy, _qz``."""
    out = {"refined": done["refined"].astype(np.float64), "inliers": done["inliers"].astype(np.float64),
           "refined_position_error_m": refined_errors["position_error_m"],
           "refined_rotation_error_deg": refined_errors["rotation_error_deg"]}
    out.update({f"refined_{a}": done["position"][:, k] for k, a in enumerate("xyz")})
    out.update({f"refined_q{a}": done["quaternion"][:, k] for k, a in enumerate("wxyz")})
    return out


def sigmas(done: dict) -> dict[str, np.ndarray]:
    """The ``"refinement"`` estimator's sigmas ``(N,)``: the refined frames' PnP covariance, NaN where kept."""
    return {"position_sigma_m": done["position_sigma_m"], "rotation_sigma_deg": done["rotation_sigma_deg"]}
