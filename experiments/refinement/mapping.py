"""A map of a dataset's training split: SIFT features of every training frame as stored, matched between
frames whose known poses see the same place, triangulated with those poses (never re-estimated).

``build_map(config, out_dir)`` writes ``out_dir`` (:data:`OWN_ENTRIES`): ``images/`` (the stored JPEG
frames, the pixels the network saw), ``database.db`` (COLMAP's feature database: one camera per distinct
intrinsics, keypoints, descriptors, the verified matches), ``sparse/`` (the COLMAP model: the known poses
and the triangulated points) and :data:`MAP_FILE` (what was built, from which dataset and split, with
which settings, its size and how long it took). The map holds the training frames only: the validation
frames are queries for choosing the settings (``config.refinement``).

Pairs: each frame with its ``config.refinement.map_neighbours`` nearest frames by
``geometry.pose_distance`` (centres and the points ``view_depth_m`` along the optical axes). Matches:
mutual nearest SIFT neighbours passing the ratio test, kept when their Sampson distance to the epipolar
geometry of the two known poses is below ``max_epipolar_px``. Points: ``pycolmap.triangulate_points``
(COLMAP's point triangulator: tracks from the verified matches, poses and intrinsics held fixed).

Ownership: the folder is the map's when it holds :data:`MAP_FILE` with :data:`MAP_KIND` (written first).
A non-empty folder that is not is refused before any work; an existing map is refused unless
``overwrite``, and then only its own entries are replaced.
"""

from __future__ import annotations

import json
import os
import shutil
import time

import numpy as np
from absl import logging

from datasets import frames as frames_lib
from datasets.colmap_scene import colmap_model
from experiments.core import config_check, rundir
from experiments.refinement import features, geometry

MAP_FILE = "map.json"
MAP_KIND = "cga-posenet refinement map"
IMAGES_DIR = "images"
DATABASE_FILE = "database.db"
MODEL_DIR = "sparse"
OWN_ENTRIES = (MAP_FILE, IMAGES_DIR, DATABASE_FILE, MODEL_DIR)
DEPTH_FALLBACK_FRACTION = 0.25  # view depth without stored points: this share of the training extent


def read_report(map_dir: str) -> dict | None:
    """The :data:`MAP_FILE` of ``map_dir``, or None when it has none or it is not a map's."""
    path = os.path.join(map_dir, MAP_FILE)
    if not os.path.isfile(path):
        return None
    try:
        with open(path) as f:
            report = json.load(f)
    except (OSError, ValueError):
        return None
    return report if isinstance(report, dict) and report.get("kind") == MAP_KIND else None


def claim(out_dir: str, overwrite: bool) -> None:
    """Makes ``out_dir`` the map's, before any work (module docstring).

    Raises:
      ValueError: a file in place of the folder; a non-empty folder that is not a map's (names an entry);
        a map's folder without ``overwrite``, or one holding entries the map did not write.
    """
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise ValueError(f"--out {out_dir}: a file, not a folder")
    entries = sorted(os.listdir(out_dir)) if os.path.isdir(out_dir) else []
    if entries:
        if read_report(out_dir) is None:
            raise ValueError(f"--out {out_dir}: not empty and not a map's folder (it holds {entries[0]!r}, and no "
                             f"{MAP_FILE} of a map): choose a new or empty folder; nothing was written")
        if not overwrite:
            raise ValueError(f"--out {out_dir}: already holds a map: pass --overwrite to replace it, or choose "
                             "another folder")
        foreign = [e for e in entries if e not in OWN_ENTRIES]
        if foreign:
            raise ValueError(f"--out {out_dir}: holds {foreign[0]!r}, which the map did not write: move it out "
                             "first; nothing was replaced")
        for entry in entries:
            logging.info("replacing the map's own %s", os.path.join(out_dir, entry))
            path = os.path.join(out_dir, entry)
            shutil.rmtree(path) if os.path.isdir(path) else os.remove(path)
    os.makedirs(out_dir, exist_ok=True)
    _write_report(out_dir, {"kind": MAP_KIND, "complete": False})


def _write_report(out_dir: str, report: dict) -> None:
    tmp = os.path.join(out_dir, MAP_FILE + ".tmp")
    with open(tmp, "w") as f:
        json.dump(report, f, indent=2)
    os.replace(tmp, os.path.join(out_dir, MAP_FILE))


def check_intrinsics(dataset: str, table: frames_lib.PoseTable) -> None:
    """Raises ValueError (one line) when a frame has no usable intrinsics (a NaN or non-positive focal,
    e.g. a Cambridge frame without an nvm file)."""
    bad = ~np.all(np.isfinite(table.intrinsics), axis=1) | np.any(table.intrinsics[:, :2] <= 0, axis=1)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{dataset}: {int(bad.sum())} of {len(table)} training frames have no focal length (e.g. "
                         f"{table.image_path[first]}: intrinsics {table.intrinsics[first].tolist()}); a map needs "
                         "every frame's camera: nothing was written")


def view_depth(settings, table: frames_lib.PoseTable) -> float:
    """Metres along the optical axis used by the pose distance: ``settings.view_depth_m`` when positive,
    else the median depth of the frames' stored points, else :data:`DEPTH_FALLBACK_FRACTION` of the
    training extent."""
    if float(settings.view_depth_m) > 0:
        return float(settings.view_depth_m)
    axes = geometry.viewing_directions(table.orientation)
    depth = np.einsum("nkj,nj->nk", table.points - table.position[:, None].astype(np.float32), axes)
    depth = depth[table.points_valid & (depth > 0)]
    if depth.size:
        return float(np.median(depth))
    return DEPTH_FALLBACK_FRACTION * extent(table.position)


def extent(positions: np.ndarray) -> float:
    """The diagonal (m) of the bounding box of positions ``(N, 3)``."""
    positions = np.asarray(positions, np.float64)
    return float(np.linalg.norm(positions.max(0) - positions.min(0))) if len(positions) else 0.0


def map_pairs(table: frames_lib.PoseTable, neighbours: int, depth: float) -> list[tuple[int, int]]:
    """Sorted unordered pairs ``(i, j)``, ``i < j``, of rows of ``table``: each frame with its
    ``neighbours`` nearest others by ``geometry.pose_distance``."""
    axes = geometry.viewing_directions(table.orientation)
    distance = geometry.pose_distance(table.position, axes, table.position, axes, depth)
    np.fill_diagonal(distance, np.inf)
    nearest = geometry.nearest_frames(distance, neighbours)
    return sorted({(min(i, j), max(i, j)) for i, row in enumerate(nearest) for j in row.tolist() if i != j})


def verified_matches(feats_a, feats_b, pose_a, pose_b, k_a, k_b, settings) -> np.ndarray:
    """Int ``(M, 2)`` keypoint index pairs of two frames (``feats_*``: ``(keypoints, descriptors)``) that
    match (``features.match``) and agree with the known poses (Sampson distance below
    ``settings.max_epipolar_px``)."""
    pairs = features.match(feats_a[1], feats_b[1], float(settings.ratio))
    if not len(pairs):
        return pairs
    distance = geometry.sampson_distances(feats_a[0][pairs[:, 0]], feats_b[0][pairs[:, 1]], pose_a, pose_b, k_a, k_b)
    return pairs[distance < float(settings.max_epipolar_px)]


def _camera_key(intrinsics: np.ndarray, size: tuple[int, int]) -> tuple:
    return (int(size[0]), int(size[1])) + tuple(round(float(v), 4) for v in intrinsics)


def _write_database(pycolmap, path: str, names, sizes, intrinsics, keypoints, descriptors) -> tuple[list, dict]:
    """Writes cameras, rigs, frames, images, keypoints and descriptors; returns ``(image ids, {camera key:
    pycolmap.Camera})`` in row order."""
    cameras: dict[tuple, object] = {}
    rigs: dict[tuple, int] = {}
    image_ids = []
    with pycolmap.Database.open(path) as db:
        for name, size, k, xy, desc in zip(names, sizes, intrinsics, keypoints, descriptors):
            key = _camera_key(k, size)
            if key not in cameras:
                fx, fy, cx, cy = (float(v) for v in k)
                camera = pycolmap.Camera(model="PINHOLE", width=int(size[0]), height=int(size[1]),
                                         params=[fx, fy, cx + geometry.COLMAP_PIXEL_OFFSET,
                                                 cy + geometry.COLMAP_PIXEL_OFFSET])
                camera.camera_id = db.write_camera(camera)
                rig = pycolmap.Rig()
                rig.add_ref_sensor(camera.sensor_id)
                rigs[key] = db.write_rig(rig)
                cameras[key] = camera
            camera = cameras[key]
            image = pycolmap.Image(name=name, camera_id=camera.camera_id)
            image.image_id = db.write_image(image)
            frame = pycolmap.Frame()
            frame.rig_id = rigs[key]
            frame.add_data_id(image.data_id)
            db.write_frame(frame)
            db.write_keypoints(image.image_id, np.asarray(xy, np.float32))
            db.write_descriptors(image.image_id, pycolmap.FeatureDescriptors(pycolmap.FeatureExtractorType.SIFT, desc))
            image_ids.append(int(image.image_id))
    return image_ids, cameras


def _write_matches(pycolmap, path: str, image_ids, matches: dict) -> None:
    with pycolmap.Database.open(path) as db:
        for (i, j), pairs in matches.items():
            pairs = np.asarray(pairs, np.uint32).reshape(-1, 2)
            db.write_matches(image_ids[i], image_ids[j], pairs)
            two_view = pycolmap.TwoViewGeometry()
            two_view.config = pycolmap.TwoViewGeometryConfiguration.CALIBRATED
            two_view.inlier_matches = pairs
            db.write_two_view_geometry(image_ids[i], image_ids[j], two_view)


def _known_pose_model(pycolmap, table, names, image_ids, sizes, cameras):
    """A ``pycolmap.Reconstruction`` of the frames at their known poses, no points."""
    model = pycolmap.Reconstruction()
    for camera in cameras.values():
        model.add_camera_with_trivial_rig(camera)
    r_cw, t = geometry.cam_from_world(table.position, table.orientation)
    for row, (name, image_id) in enumerate(zip(names, image_ids)):
        camera = cameras[_camera_key(table.intrinsics[row], sizes[row])]
        image = pycolmap.Image(name=name, camera_id=camera.camera_id, image_id=image_id)
        model.add_image_with_trivial_frame(image, pycolmap.Rigid3d(pycolmap.Rotation3d(r_cw[row]), t[row]))
    return model


def triangulation_options(pycolmap, settings):
    """COLMAP's triangulator options with the map's thresholds: a point needs rays at least
    ``settings.min_triangulation_deg`` apart and reprojects within ``settings.max_reprojection_px``."""
    options = pycolmap.IncrementalPipelineOptions()
    options.triangulation.min_angle = float(settings.min_triangulation_deg)
    options.mapper.filter_min_tri_angle = float(settings.min_triangulation_deg)
    options.mapper.filter_max_reproj_error = float(settings.max_reprojection_px)
    options.triangulation.complete_max_reproj_error = float(settings.max_reprojection_px)
    options.triangulation.merge_max_reproj_error = float(settings.max_reprojection_px)
    return options


def _check_poses_kept(model, table, names) -> float:
    """The largest change (m) of a camera centre by the triangulation; raises when one moved (it must
    keep the known poses)."""
    by_name = {im.name: im for im in model.images.values()}
    worst = 0.0
    for row, name in enumerate(names):
        centre = by_name[name].projection_center()
        worst = max(worst, float(np.linalg.norm(np.asarray(centre) - table.position[row])))
    if worst > 1e-6:
        raise RuntimeError(f"the triangulation moved a known camera by {worst:.3g} m: the map would not be in the "
                           "dataset's frame")
    return worst


def _split_words(config) -> str:
    """Which frames the map holds, in words (``map.json["split"]``)."""
    if config.validation_mode == "split":
        return "train (all of it; validation is the dataset's own split)"
    return f"train (validation carved out: {config.validation_mode})"


def build_map(config, out_dir: str, *, overwrite: bool = False, run_dir: str | None = None) -> dict:
    """Builds the map of ``config``'s dataset's training split (``datasets.frames.select_frames(config,
    "train", all_sequences=True)``: validation frames carved out, every training walk even for a run
    bagged by walk) into ``out_dir`` with ``config.refinement``'s settings;
    returns the report (also :data:`MAP_FILE`): ``frames``, ``points``, ``mean_track_length``,
    ``reprojection_error_px``, ``seconds``, ``pairs``, ``view_depth_m``, ``extent_m``, the dataset, the
    run directory it was built for (``run_dir``, or None) and the settings.

    Raises:
      ValueError: ``out_dir`` is not the map's to write (:func:`claim`), or a frame has no focal length
        (:func:`check_intrinsics`); both before anything is written.
    """
    pycolmap = colmap_model.import_pycolmap()
    settings = config.refinement
    out_dir = os.path.abspath(out_dir)
    table = frames_lib.select_frames(config, "train", all_sequences=True)
    if not len(table):
        raise ValueError(f"{config.dataset}: the training split has no frames")
    check_intrinsics(config.dataset, table)
    claim(out_dir, overwrite)
    t0 = time.perf_counter()
    source = frames_lib.data_source(config, "train")
    names = [str(n) for n in table.image_path]
    keypoints, descriptors, sizes = [], [], []
    logging.info("map of %s (%d training frames) -> %s", config.dataset, len(table), out_dir)
    for row, record in enumerate(table.record):
        data = source[int(record)]["image"]
        path = os.path.join(out_dir, IMAGES_DIR, names[row])
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(path, "wb") as f:
            f.write(data)
        grey = features.grey(data)
        xy, desc = features.extract(grey, settings.max_features)
        keypoints.append(xy)
        descriptors.append(desc)
        sizes.append((grey.shape[1], grey.shape[0]))
    seconds_features = time.perf_counter() - t0
    depth = view_depth(settings, table)
    pairs = map_pairs(table, int(settings.map_neighbours), depth)
    r_cw, t = geometry.cam_from_world(table.position, table.orientation)
    ks = [geometry.calibration_matrix(k) for k in table.intrinsics]
    matches = {}
    for i, j in pairs:
        kept = verified_matches((keypoints[i], descriptors[i]), (keypoints[j], descriptors[j]), (r_cw[i], t[i]),
                                (r_cw[j], t[j]), ks[i], ks[j], settings)
        if len(kept) >= int(settings.min_pair_matches):
            matches[(i, j)] = kept
    seconds_matching = time.perf_counter() - t0 - seconds_features
    database = os.path.join(out_dir, DATABASE_FILE)
    image_ids, cameras = _write_database(pycolmap, database, names, sizes, table.intrinsics, keypoints, descriptors)
    _write_matches(pycolmap, database, image_ids, matches)
    model = _known_pose_model(pycolmap, table, names, image_ids, sizes, cameras)
    sparse = os.path.join(out_dir, MODEL_DIR)
    os.makedirs(sparse, exist_ok=True)
    model = pycolmap.triangulate_points(model, database, os.path.join(out_dir, IMAGES_DIR), sparse,
                                        options=triangulation_options(pycolmap, settings))
    moved = _check_poses_kept(model, table, names)
    report = {
        "kind": MAP_KIND, "complete": True, "dataset": str(config.dataset), "split": _split_words(config),
        "run_dir": run_dir, "frames": len(table), "points": int(model.num_points3D()),
        "mean_track_length": float(model.compute_mean_track_length()) if model.num_points3D() else 0.0,
        "reprojection_error_px": float(model.compute_mean_reprojection_error()) if model.num_points3D() else None,
        "pairs": len(pairs), "matched_pairs": len(matches),
        "mean_features": float(np.mean([len(k) for k in keypoints])),
        "view_depth_m": depth, "extent_m": extent(table.position), "largest_pose_change_m": moved,
        "seconds": time.perf_counter() - t0, "seconds_features": seconds_features, "seconds_matching": seconds_matching,
        "settings": {k: settings[k] for k in sorted(settings.keys())},
        "size_bytes": _folder_size(out_dir),
    }
    _write_report(out_dir, report)
    logging.info("map: %d frames, %d points (track %.2f, %.2f px) in %.0f s -> %s", report["frames"],
                 report["points"], report["mean_track_length"], report["reprojection_error_px"] or float("nan"),
                 report["seconds"], out_dir)
    return report


def _folder_size(folder: str) -> int:
    return sum(os.path.getsize(os.path.join(base, f)) for base, _, files in os.walk(folder) for f in files)


def build_map_for_run(workdir: str, out_dir: str, *, overwrite: bool = False) -> dict:
    """:func:`build_map` of the run in ``workdir``: its dataset, its training split (its validation frames
    carved out as it carved them) and its ``config.refinement``."""
    workdir = os.path.abspath(os.fspath(workdir))
    if not os.path.isdir(workdir):
        raise ValueError(f"--workdir {workdir}: no such run directory")
    config = rundir.read_config(workdir)
    config_check.check(config)
    return build_map(config, out_dir, overwrite=overwrite, run_dir=workdir)
