"""The files of ``experiments.localize``: the images it is given and the poses it writes.

:func:`localize_to_file` is what the command does. :func:`expand_images` turns ``--images`` arguments
(files, directories, globs) into files in natural order;
:func:`write_poses` writes the ``--format=poses`` CSV (``image_path, x, y, z, qw, qx, qy, qz``, then the
motor coefficients and the uncertainty columns when asked; :func:`untrusted` marks the poses over a
threshold), :func:`write_cambridge` the layout of Cambridge Landmarks' ``dataset_*.txt``.
"""

from __future__ import annotations

import csv
import glob
import os

import numpy as np
from absl import logging

import cga
from datasets import labels as labels_lib
from experiments.inference import calibration, estimate
from experiments.refinement import refine as refine_lib

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


def expand_images(arguments: list[str]) -> list[str]:
    """The image files named by ``arguments``: files as given, directories' image files and glob matches
    sorted in natural order (``frame2`` before ``frame10``).

    Raises:
      ValueError: an argument that is neither a file, a directory nor a glob matching something.
    """
    files = []
    for argument in arguments:
        if os.path.isfile(argument):
            files.append(argument)
        elif os.path.isdir(argument):
            found = [os.path.join(argument, n) for n in os.listdir(argument) if n.lower().endswith(IMAGE_SUFFIXES)]
            if not found:
                raise ValueError(f"--images={argument}: the directory holds no image files ({', '.join(IMAGE_SUFFIXES)})")
            files += sorted(found, key=labels_lib.natural_key)
        else:
            matches = [m for m in glob.glob(argument, recursive=True) if os.path.isfile(m)]
            if not matches:
                raise ValueError(f"--images={argument}: no such file, and no file matches it as a glob")
            files += sorted(matches, key=labels_lib.natural_key)
    return files


def write_poses(path: str, images: list[str], positions, quaternions, motors=None, sigmas=None,
                untrusted=None, refinement=None) -> None:
    """The ``--format=poses`` CSV: positions ``(N, 3)`` (world, metres), quaternions ``(N, 4)``; optionally
    the motor coefficients ``(N, 8)``, the uncertainty ``sigmas`` (``{"position_sigma_m": (N,),
    "rotation_sigma_deg": (N,)}`` and any bound columns, columns of those names), ``untrusted`` ``(N,)``
    bools (a column ``untrusted``, 1 for a pose over a ``--max_*_sigma`` threshold) and ``refinement``
    (``{"refined" (N,) bool, "inliers" (N,) int}``: columns ``refined`` (1 or 0) and ``inliers``)."""
    header = ["image_path", "x", "y", "z", "qw", "qx", "qy", "qz"]
    columns = [positions, quaternions]
    if motors is not None:
        header += [f"motor_{b}" for b in cga.MOTOR_BLADE_NAMES]
        columns.append(motors)
    for name, values in (sigmas or {}).items():
        header.append(name)
        columns.append(np.asarray(values, np.float64).reshape(-1, 1))
    if untrusted is not None:
        header.append("untrusted")
        columns.append(np.asarray(untrusted, np.float64).reshape(-1, 1))
    if refinement is not None:
        header += ["refined", "inliers"]
        columns += [np.asarray(refinement[k], np.float64).reshape(-1, 1) for k in ("refined", "inliers")]
    table = np.concatenate([np.asarray(c, np.float64) for c in columns], axis=1)
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        for image, row in zip(images, table):
            writer.writerow([image] + [f"{v:.9g}" for v in row])  # untrusted: 1 or 0


def calibrated_bounds(calibrations: dict, estimator: str, sigmas: dict, refinement: dict | None) -> dict:
    """Per-pose bounds ``(N,)`` (``calibration.bounds``' keys): ``estimator``'s calibration, and the
    refinement's for the refined poses; NaN where the needed calibration is missing."""
    n = len(sigmas["position_sigma_m"])
    refined = refinement["refined"] if refinement is not None else np.zeros(n, bool)
    out = {}
    for name, rows in ((estimator, ~refined), (refine_lib.ESTIMATOR, refined)):
        if name not in calibrations or not rows.any():
            continue
        for key, values in calibration.bounds(calibrations[name], sigmas).items():
            out.setdefault(key, np.full(n, np.nan))[rows] = values[rows]
    return out


def parse_intrinsics(values) -> np.ndarray | None:
    """``--intrinsics`` (four numbers ``fx, fy, cx, cy``, pixels) as float64 ``(4,)``, or None when not given.

    Raises:
      ValueError: not four numbers, or a non-positive focal length.
    """
    if not values:
        return None
    try:
        numbers = np.array([float(v) for v in values], np.float64)
    except ValueError:
        numbers = np.zeros(0)
    if numbers.shape != (4,) or not np.all(np.isfinite(numbers)) or np.any(numbers[:2] <= 0):
        raise ValueError(f"--intrinsics={','.join(map(str, values))}: expected fx,fy,cx,cy (four numbers, pixels, "
                         "focal lengths > 0)")
    return numbers


def write_cambridge(path: str, images: list[str], positions, quaternions) -> None:
    """Cambridge Landmarks' label layout: ``X Y Z`` camera centre, ``W P Q R`` world-to-camera quaternion."""
    world_to_camera = labels_lib.conjugate(quaternions)
    with open(path, "w") as f:
        f.write("\n".join(labels_lib.CAMBRIDGE_HEADER) + "\n")
        for image, t, q in zip(images, positions, world_to_camera):
            f.write(" ".join([image] + [f"{v:.6f}" for v in (*t, *q)]) + "\n")


def untrusted(sigmas: dict, max_position: float | None, max_rotation: float | None) -> np.ndarray:
    """``(N,)`` bools: a pose whose ``position_sigma_m`` or ``rotation_sigma_deg`` exceeds its threshold
    (None: that one is not checked)."""
    out = np.zeros(len(sigmas["position_sigma_m"]), bool)
    if max_position is not None:
        out |= np.asarray(sigmas["position_sigma_m"]) > max_position
    if max_rotation is not None:
        out |= np.asarray(sigmas["rotation_sigma_deg"]) > max_rotation
    return out


def output_options(run, fmt: str, motors: bool, tta: int, sequence_smoothing: int, max_position: float | None,
                   max_rotation: float | None) -> bool:
    """Checks ``localize``'s output options against ``run``'s uncertainty estimator; returns whether the
    uncertainty columns are written.

    Raises:
      ValueError: columns the Cambridge layout does not have, or thresholds without an estimator (or with
        smoothing).
    """
    thresholds = max_position is not None or max_rotation is not None
    if fmt == "cambridge" and (motors or thresholds):
        raise ValueError("--motors and --max_*_sigma add columns, which the Cambridge layout does not have: use "
                         "--format=poses")
    estimator = run.estimator(tta)
    if thresholds and (estimator is None or sequence_smoothing > 1):
        raise ValueError("--max_position_sigma / --max_rotation_sigma need an uncertainty estimator on (several "
                         "--workdir, --tta > 1 or a run with a learned variance) and no --sequence_smoothing")
    with_sigmas = estimator is not None and fmt == "poses"
    if with_sigmas and sequence_smoothing > 1:
        logging.warning("--sequence_smoothing=%d: smoothed poses have no uncertainty estimator, so the %s columns "
                        "are not written", sequence_smoothing, " and ".join(estimate.SIGMAS))
        return False
    return with_sigmas


def localize_to_file(run, images: list[str], out: str, *, fmt: str = "poses", motors: bool = False, tta: int = 1,
                     sequence_smoothing: int = 0, skip_unreadable: bool = False, max_position: float | None = None,
                     max_rotation: float | None = None, refine: str | None = None, intrinsics=None,
                     refine_frames: int | None = None, refine_min_inliers: int | None = None,
                     calibrations: dict | None = None) -> dict:
    """What ``python -m experiments.localize`` does: the poses of ``images`` by ``run`` (an
    ``experiments.inference.run.Run`` or ``Ensemble``) written to ``out`` in ``fmt`` (``"poses"``:
    :func:`write_poses`, with the motors, the uncertainty columns when an estimator is on and the
    ``untrusted`` marks of :func:`untrusted`; ``"cambridge"``: :func:`write_cambridge`). Returns ``{"poses",
    "estimator", "untrusted"}`` (the estimator whose sigmas were written, or None; the count marked).
    ``refine=MAP_DIR`` refines each pose on the map (``Localizer.refine_poses``, with ``intrinsics``,
    ``refine_frames``, ``refine_min_inliers``): the poses written are the refined ones where refined, the
    ``refined`` and ``inliers`` columns say which, and the result gains ``"refined"`` (the count); the
    sigmas written are each pose's (the refinement's where refined). ``calibrations`` (estimator ->
    ``experiments.inference.calibration.fit``) adds each pose's calibrated bounds
    (``position_bound_68_m`` ...; the refinement's where refined, the estimator's elsewhere).

    Raises:
      ValueError: what :func:`output_options` raises, or an unreadable image (unless ``skip_unreadable``).
    """
    with_sigmas = output_options(run, fmt, motors, tta, sequence_smoothing, max_position, max_rotation)
    map_ = refine_lib.load(refine) if refine is not None else None  # a bad map is refused before any work
    result = run.localize_files(images, tta, sequence_smoothing, skip_unreadable=skip_unreadable, progress=True,
                                uncertainty=with_sigmas)
    kept, positions, quaternions, motor_values = result[:4]
    sigmas = result[4] if with_sigmas else None
    refinement = None
    if map_ is not None:
        refinement = run.refine_poses(kept, positions, quaternions, map_, intrinsics, refine_frames,
                                      refine_min_inliers, sigmas)
        positions, quaternions = refinement["position"], refinement["quaternion"]
        sigmas = {k: refinement[k] for k in estimate.SIGMAS} if with_sigmas else None
    if sigmas is not None and calibrations:
        sigmas = {**sigmas, **calibrated_bounds(calibrations, run.estimator(tta), sigmas, refinement)}
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    marks = None
    if fmt == "cambridge":
        write_cambridge(out, kept, positions, quaternions)
    else:
        thresholds = max_position is not None or max_rotation is not None
        marks = untrusted(sigmas, max_position, max_rotation) if thresholds else None
        write_poses(out, kept, positions, quaternions, motor_values if motors else None, sigmas, marks, refinement)
    done = {"poses": len(kept), "estimator": run.estimator(tta) if with_sigmas else None,
            "untrusted": None if marks is None else int(marks.sum())}
    if refinement is not None:
        done["refined"] = int(refinement["refined"].sum())
    return done
