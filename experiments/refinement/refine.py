"""Each query's pose refined on a map (``experiments.refinement.mapping``), or its prior kept.

For a query (a stored frame's grey levels, its camera, a prior pose): the ``frames`` map frames nearest
to the prior (``geometry.pose_distance``) are its candidates; its SIFT features (``features.extract``,
as the map's) are matched to theirs (``features.match``), each match to a keypoint with a triangulated
point giving a 2D-3D correspondence (a query keypoint keeps its match in the nearest frame); COLMAP's
LO-RANSAC PnP with non-linear refinement (``pycolmap.estimate_and_refine_absolute_pose``) gives a pose,
its inliers and its covariance. The refined pose replaces the prior when it has at least ``min_inliers``
inliers, its centre moved at most ``max_shift_fraction`` of the map's extent and its rotation at most
``max_turn_deg`` from the prior; otherwise the prior is returned exactly, flagged ``refined = False``.

The estimator ``"refinement"``'s sigmas (``experiments.inference.estimate.SIGMAS``): for a refined pose,
the RMS of its covariance propagated to the camera centre (metres) and to the rotation (degrees); for a
kept prior, NaN (its error is the regressor's; ``experiments.inference.calibration`` bounds the two
groups separately).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time

import numpy as np
from absl import logging

from datasets.colmap_scene import colmap_model
from experiments.refinement import features, geometry, mapping

ESTIMATOR = "refinement"


@dataclasses.dataclass
class Settings:
    """What a refinement does (``config.refinement``, with ``--refine_frames`` / ``--refine_min_inliers``
    in place of ``frames`` / ``min_inliers``)."""

    frames: int
    min_inliers: int
    ratio: float
    ransac_max_error_px: float
    max_shift_fraction: float
    max_turn_deg: float
    max_features: int

    @classmethod
    def of(cls, refinement_config, frames: int | None = None, min_inliers: int | None = None) -> "Settings":
        c = refinement_config
        return cls(int(frames or c.frames), int(min_inliers if min_inliers is not None else c.min_inliers),
                   float(c.ratio), float(c.ransac_max_error_px), float(c.max_shift_fraction), float(c.max_turn_deg),
                   int(c.max_features))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


class Map:
    """A built map, read for queries: its frames' poses, cameras and (lazily, cached) their keypoints
    with triangulated points. ``Map.load(map_dir)``."""

    def __init__(self, directory: str, report: dict, model, database):
        self.directory, self.report, self._model, self._database = directory, report, model, database
        images = sorted(model.images.values(), key=lambda im: im.image_id)
        self.image_ids = np.array([im.image_id for im in images], np.int64)
        self.names = [im.name for im in images]
        centres, quaternions = [], []
        for im in images:
            pose = im.cam_from_world()
            centre, quaternion = geometry.pose_from_cam_from_world(pose.rotation.matrix(), pose.translation)
            centres.append(centre)
            quaternions.append(quaternion)
        self.positions = np.array(centres, np.float64).reshape(-1, 3)
        self.quaternions = np.array(quaternions, np.float64).reshape(-1, 4)
        self.directions = geometry.viewing_directions(self.quaternions)
        self.camera_ids = [im.camera_id for im in images]
        self.view_depth_m = float(report["view_depth_m"])
        self.extent_m = float(report["extent_m"])
        self._cache: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    @classmethod
    def load(cls, map_dir: str) -> "Map":
        """The map in ``map_dir``; ValueError naming what is missing when it is not a complete map."""
        pycolmap = colmap_model.import_pycolmap()
        map_dir = os.path.abspath(os.fspath(map_dir))
        report = mapping.read_report(map_dir)
        if report is None or not report.get("complete"):
            raise ValueError(f"--refine {map_dir}: not a complete map (no finished {mapping.MAP_FILE}): build one with "
                             "python -m experiments.build_map --workdir=RUN --out=MAP_DIR")
        model = pycolmap.Reconstruction(os.path.join(map_dir, mapping.MODEL_DIR))
        database = pycolmap.Database.open(os.path.join(map_dir, mapping.DATABASE_FILE))
        logging.info("map %s: %d frames, %d points (%s)", map_dir, model.num_images(), model.num_points3D(),
                     report.get("dataset"))
        return cls(map_dir, report, model, database)

    @property
    def num_frames(self) -> int:
        return len(self.names)

    @property
    def num_points(self) -> int:
        return int(self._model.num_points3D())

    def camera(self, row: int):
        return self._model.camera(self.camera_ids[row])

    def camera_of_size(self, width: int, height: int):
        """The intrinsics ``(fx, fy, cx, cy)`` (our pixel convention) of the map's camera of that image size,
        or None (several of that size: the first's)."""
        for camera in self._model.cameras.values():
            if (camera.width, camera.height) == (int(width), int(height)):
                fx, fy, cx, cy = camera.params
                return np.array([fx, fy, cx - geometry.COLMAP_PIXEL_OFFSET, cy - geometry.COLMAP_PIXEL_OFFSET])
        return None

    def frame_points(self, row: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(keypoints (P, 2), descriptors (P, 128) uint8, points (P, 3) world m)`` of map frame ``row``'s
        keypoints that have a triangulated point."""
        if row not in self._cache:
            image_id = int(self.image_ids[row])
            image = self._model.image(image_id)
            xy = np.asarray(self._database.read_keypoints(image_id))[:, :2]
            desc = np.asarray(self._database.read_descriptors(image_id).data, np.uint8)
            ids = np.array([p.point3D_id if p.has_point3D() else -1 for p in image.points2D], np.int64)
            keep = np.flatnonzero(ids >= 0)
            xyz = np.array([self._model.point3D(int(i)).xyz for i in ids[keep]], np.float64).reshape(-1, 3)
            self._cache[row] = (xy[keep], desc[keep], xyz)
        return self._cache[row]


@functools.lru_cache(maxsize=4)
def _load_cached(map_dir: str, stamp: float) -> Map:
    del stamp  # part of the cache key: a rebuilt map is read again
    return Map.load(map_dir)


def load(map_dir) -> Map:
    """``Map.load(map_dir)``, read once per process while its report is unchanged; a :class:`Map` is
    returned as it is."""
    if isinstance(map_dir, Map):
        return map_dir
    path = os.path.abspath(os.fspath(map_dir))
    report = os.path.join(path, mapping.MAP_FILE)
    return _load_cached(path, os.path.getmtime(report) if os.path.exists(report) else 0.0)


def query_intrinsics(map_: Map, size: tuple[int, int], given, original_size: tuple[int, int], where: str):
    """``(fx, fy, cx, cy)`` of a query prepared to ``size`` ``(W, H)`` px: ``given`` (intrinsics of the
    photo as given, ``original_size``, scaled with it; our pixel convention), else the map's camera of that
    size. ValueError naming ``--intrinsics`` when neither exists."""
    if given is not None:
        fx, fy, cx, cy = (float(v) for v in given)
        sx, sy = size[0] / original_size[0], size[1] / original_size[1]
        half = geometry.COLMAP_PIXEL_OFFSET
        return np.array([fx * sx, fy * sy, (cx + half) * sx - half, (cy + half) * sy - half])
    camera = map_.camera_of_size(*size)
    if camera is None:
        raise ValueError(f"{where}: prepared to {size[0]}x{size[1]} px, a size none of the map's cameras has: pass "
                         "--intrinsics=fx,fy,cx,cy (pixels of the photo as given)")
    return camera


def candidates(map_: Map, position: np.ndarray, quaternion: np.ndarray, frames: int) -> np.ndarray:
    """Int ``(Q, min(frames, M))``: the map frames nearest to each prior pose (centres ``(Q, 3)`` m,
    quaternions ``(Q, 4)``), nearest first."""
    distance = geometry.pose_distance(position, geometry.viewing_directions(quaternion), map_.positions,
                                      map_.directions, map_.view_depth_m)
    return geometry.nearest_frames(distance, frames)


def correspondences(map_: Map, keypoints: np.ndarray, descriptors: np.ndarray, rows, ratio: float):
    """``(points2D (C, 2), points3D (C, 3))`` of a query's features against map frames ``rows`` (nearest
    first; a query keypoint keeps its first match)."""
    used = np.zeros(len(keypoints), bool)
    xy, xyz = [], []
    for row in rows:
        _, desc, points = map_.frame_points(int(row))
        pairs = features.match(descriptors, desc, ratio)
        pairs = pairs[~used[pairs[:, 0]]] if len(pairs) else pairs
        used[pairs[:, 0]] = True
        xy.append(keypoints[pairs[:, 0]])
        xyz.append(points[pairs[:, 1]])
    if not xy:
        return np.zeros((0, 2)), np.zeros((0, 3))
    return np.concatenate(xy).reshape(-1, 2), np.concatenate(xyz).reshape(-1, 3)


def _sigmas(r_cw: np.ndarray, t: np.ndarray, covariance: np.ndarray) -> tuple[float, float]:
    """``(position sigma m, rotation sigma deg)``: RMS of the PnP covariance ``(6, 6)`` (rotation then
    translation of ``cam_from_world``, left perturbation) propagated to ``c = -R^T t``."""
    skew = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    jacobian = np.concatenate([-r_cw.T @ skew, -r_cw.T], axis=1)  # dc / d(omega, dt)
    position = jacobian @ covariance @ jacobian.T
    rotation = np.degrees(np.sqrt(max(np.trace(covariance[:3, :3]), 0.0)))
    return float(np.sqrt(max(np.trace(position), 0.0))), float(rotation)


def rotation_angle_deg(q_a: np.ndarray, q_b: np.ndarray) -> float:
    """Geodesic angle (degrees) between two unit quaternions ``(4,)``: ``2 arccos |<q_a, q_b>|``."""
    return float(np.degrees(2.0 * np.arccos(np.clip(abs(float(np.dot(q_a, q_b))), 0.0, 1.0))))


def refine_one(map_: Map, grey: np.ndarray, intrinsics: np.ndarray, prior_position: np.ndarray,
               prior_quaternion: np.ndarray, settings: Settings) -> dict:
    """One query (grey uint8 ``(H, W)``, intrinsics ``(fx, fy, cx, cy)`` of that image, prior centre
    ``(3,)`` m and quaternion ``(4,)``): ``{"position", "quaternion", "refined", "inliers",
    "position_sigma_m", "rotation_sigma_deg", "why"}`` (module docstring; the prior's arrays when kept)."""
    pycolmap = colmap_model.import_pycolmap()
    kept = {"position": np.array(prior_position, np.float64), "quaternion": np.array(prior_quaternion, np.float64),
            "refined": False, "inliers": 0, "position_sigma_m": np.nan, "rotation_sigma_deg": np.nan}
    keypoints, descriptors = features.extract(grey, settings.max_features)
    rows = candidates(map_, kept["position"][None], kept["quaternion"][None], settings.frames)[0]
    points2d, points3d = correspondences(map_, keypoints, descriptors, rows, settings.ratio)
    if len(points2d) < max(settings.min_inliers, 4):
        return {**kept, "why": f"{len(points2d)} 2D-3D matches"}
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    camera = pycolmap.Camera(model="PINHOLE", width=int(grey.shape[1]), height=int(grey.shape[0]),
                             params=[fx, fy, cx + geometry.COLMAP_PIXEL_OFFSET, cy + geometry.COLMAP_PIXEL_OFFSET])
    options = pycolmap.AbsolutePoseEstimationOptions()
    options.ransac.max_error = settings.ransac_max_error_px
    options.ransac.random_seed = 0
    result = pycolmap.estimate_and_refine_absolute_pose(points2d, points3d, camera, options,
                                                        pycolmap.AbsolutePoseRefinementOptions(),
                                                        return_covariance=True)
    if result is None:
        return {**kept, "why": "PnP failed"}
    inliers = int(result["num_inliers"])
    pose = result["cam_from_world"]
    r_cw, t = pose.rotation.matrix(), np.asarray(pose.translation, np.float64)
    position, quaternion = geometry.pose_from_cam_from_world(r_cw, t)
    shift = float(np.linalg.norm(position - kept["position"]))
    turn = rotation_angle_deg(quaternion, kept["quaternion"])
    if inliers < settings.min_inliers:
        return {**kept, "inliers": inliers, "why": f"{inliers} inliers"}
    if shift > settings.max_shift_fraction * map_.extent_m or turn > settings.max_turn_deg:
        return {**kept, "inliers": inliers, "why": f"moved {shift:.2f} m / {turn:.1f} deg from the prior"}
    position_sigma, rotation_sigma = _sigmas(r_cw, t, np.asarray(result["covariance"], np.float64))
    return {"position": position, "quaternion": quaternion, "refined": True, "inliers": inliers,
            "position_sigma_m": position_sigma, "rotation_sigma_deg": rotation_sigma, "why": ""}


def refine(map_: Map, greys, intrinsics: np.ndarray, prior_position: np.ndarray, prior_quaternion: np.ndarray,
           settings: Settings) -> dict[str, np.ndarray]:
    """:func:`refine_one` of each query: ``greys`` (Q uint8 ``(H, W)`` images), ``intrinsics`` ``(Q, 4)``,
    priors ``(Q, 3)`` m and ``(Q, 4)``. Returns ``position`` ``(Q, 3)``, ``quaternion`` ``(Q, 4)``
    (float64; the prior's rows exactly where kept), ``refined`` ``(Q,)`` bool, ``inliers`` ``(Q,)`` int,
    ``position_sigma_m``, ``rotation_sigma_deg``, ``seconds`` ``(Q,)`` (each query's refinement time)."""
    rows = []
    for grey, k, p, q in zip(greys, np.asarray(intrinsics), np.asarray(prior_position), np.asarray(prior_quaternion)):
        t0 = time.perf_counter()
        rows.append(refine_one(map_, grey, k, p, q, settings))
        rows[-1]["seconds"] = time.perf_counter() - t0
    if not rows:
        return {"position": np.zeros((0, 3)), "quaternion": np.zeros((0, 4)), "refined": np.zeros(0, bool),
                "inliers": np.zeros(0, np.int64), "position_sigma_m": np.zeros(0), "rotation_sigma_deg": np.zeros(0),
                "seconds": np.zeros(0)}
    kept = [r["why"] for r in rows if not r["refined"]]
    if kept:
        logging.info("refinement kept %d of %d priors (e.g. %s)", len(kept), len(rows), kept[0])
    return {
        "position": np.stack([r["position"] for r in rows]), "quaternion": np.stack([r["quaternion"] for r in rows]),
        "refined": np.array([r["refined"] for r in rows], bool),
        "inliers": np.array([r["inliers"] for r in rows], np.int64),
        "position_sigma_m": np.array([r["position_sigma_m"] for r in rows], np.float64),
        "rotation_sigma_deg": np.array([r["rotation_sigma_deg"] for r in rows], np.float64),
        "seconds": np.array([r["seconds"] for r in rows], np.float64),
    }


def summary(map_: Map) -> dict:
    """``{"map_frames", "map_points", "map_dir"}`` of a map, for reports."""
    return {"map_frames": map_.num_frames, "map_points": map_.num_points, "map_dir": map_.directory}
