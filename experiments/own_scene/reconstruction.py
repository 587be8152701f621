"""Your own scene: photos (or a video) -> a COLMAP model the ``colmap_scene`` builder reads.

``reconstruct(images_dir, out_dir, ...)`` checks every argument and every photo first (no COLMAP work
before: :func:`check_arguments`, ``experiments.own_scene.inputs.scan``, ``scene_dir.claim``), then runs
COLMAP through ``pycolmap`` in stages (``experiments.own_scene.colmap_run``): SIFT with one camera per
group of ``experiments.own_scene.cameras``, matching (exhaustive up to ``EXHAUSTIVE_MAX`` images, else
sequential with ``SEQUENTIAL_OVERLAP`` neighbours and quadratic loop closure), incremental mapping with
triangulation angles down to ``MIN_TRI_ANGLE_DEG``; when the model comes out in pieces or leaves images
out, :func:`join_pieces` matches the left-out images against all others and maps again. The largest piece
is kept (it must hold ``MIN_IMAGES`` images); a camera model with distortion is undistorted.

The scene directory (``SCENE_DIR``) holds only what ``reconstruct`` wrote (``experiments.own_scene.scene_dir``
says which, and never touches the photos): ``sparse/`` (the model as estimated), ``undistorted/`` (pinhole
images and model, for a model with distortion), ``upright/`` (copies COLMAP reads when some photos carry
an EXIF rotation or are HEIC), ``colmap/`` (the database: a killed run resumes from it), ``colmap.log``,
``reconstruction_report.json`` (``images_dir`` and ``model_dir`` tell the builder where the images and the
model are) and ``reconstruct_state.json``. Scale: an SfM model's units are arbitrary; ``scale_from=(a, b,
metres)`` (two photos whose camera centres are that far apart) or ``scale`` rescales it to metres.
"""

from __future__ import annotations

import hashlib
import json
import os
import time

import numpy as np
from absl import logging

from datasets import labels as labels_lib
from datasets.colmap_scene import colmap_model
from experiments.own_scene import cameras as cameras_lib
from experiments.own_scene import colmap_run, lam_rule, pairs as pairs_lib, scene_dir, video as video_lib
from experiments.own_scene import inputs as inputs_lib

MIN_IMAGES = 10  # fewer cannot make a model worth training on (checked on the input and on the model kept)
EXHAUSTIVE_MAX = 60  # matcher "auto": exhaustive up to this many images (all pairs), sequential above
SEQUENTIAL_OVERLAP = 20  # sequential matching: each image against this many following ones
MIN_TRI_ANGLE_DEG = 0.5  # the smallest triangulation angle a 3D point is made (and kept) with; COLMAP's 1.5
#                          split a walk that turns into pieces where turning leaves little parallax
INIT_MIN_TRI_ANGLE_DEG = 8.0  # the initial pair's smallest triangulation angle (COLMAP's 16)
JOIN_WINDOW = 60  # joining pieces: each left-out image matched with this many neighbours each way in walk order
JOIN_RETRIEVED = 10  # joining pieces: each left-out image matched with its this many most similar images
JOIN_MAX_DRIFT = 0.02  # a new mapping may move the images the old piece held by this share of their extent
MATCHERS = ("auto", "exhaustive", "sequential")
CAMERA_MODELS = cameras_lib.CAMERA_MODELS
RANDOM_SEED = 0  # COLMAP's random numbers (RANSAC, mapping): with num_threads=1 a run is then repeatable
VERSION = 2  # of the scene directory's layout (1: before 2026-12-23, images/ copied into it)


def choose_matcher(count: int, matcher: str = "auto") -> str:
    """``matcher``, or for ``"auto"`` exhaustive up to ``EXHAUSTIVE_MAX`` images and sequential above."""
    if matcher not in MATCHERS:
        raise ValueError(f"--matcher={matcher}: expected one of {MATCHERS}")
    if matcher != "auto":
        return matcher
    return "exhaustive" if count <= EXHAUSTIVE_MAX else "sequential"


def mapping_options(num_threads: int, min_tri_angle: float = MIN_TRI_ANGLE_DEG,
                    init_min_tri_angle: float = INIT_MIN_TRI_ANGLE_DEG, fixed_intrinsics: bool = False):
    """``pycolmap.IncrementalPipelineOptions`` with the triangulation angles (degrees) ``min_tri_angle``
    (making a point and filtering it) and ``init_min_tri_angle`` (the initial pair); with
    ``fixed_intrinsics`` the cameras are not refined (a known calibration)."""
    pycolmap = colmap_model.import_pycolmap()
    options = pycolmap.IncrementalPipelineOptions()
    options.num_threads = int(num_threads)
    options.triangulation.min_angle = float(min_tri_angle)
    options.mapper.filter_min_tri_angle = float(min_tri_angle)
    options.mapper.init_min_tri_angle = float(init_min_tri_angle)
    if fixed_intrinsics:
        options.ba_refine_focal_length = False
        options.ba_refine_principal_point = False
        options.ba_refine_extra_params = False
    return options


def parse_scale_from(text: str | None) -> tuple[str, str, float] | None:
    """``"IMG_A IMG_B METRES"`` -> ``(a, b, metres)``."""
    if not text:
        return None
    parts = text.split()
    try:
        a, b, metres = parts[0], parts[1], float(parts[2])
        if len(parts) != 3 or not metres > 0:
            raise ValueError
    except (ValueError, IndexError):
        raise ValueError(f"--scale_from={text!r}: expected 'IMG_A IMG_B METRES' (two image names and a positive "
                         "distance between their camera centres)") from None
    return a, b, metres


def check_arguments(*, matcher: str, camera_model: str, camera_mode: str, scale_from, scale, fps: float | None,
                    max_image_size: int) -> None:
    """The arguments that need no file, checked before anything is read or written.

    Raises:
      ValueError: naming the flag and what it accepts.
    """
    choose_matcher(MIN_IMAGES, matcher)
    if camera_model not in CAMERA_MODELS:
        raise ValueError(f"--camera_model={camera_model}: expected one of {CAMERA_MODELS}")
    if camera_mode not in cameras_lib.CAMERA_MODES:
        raise ValueError(f"--camera_mode={camera_mode}: expected one of {cameras_lib.CAMERA_MODES}")
    if scale_from and scale is not None:
        raise ValueError("give --scale_from or --scale, not both")
    if scale is not None and not scale > 0:
        raise ValueError(f"--scale={scale}: expected a positive factor (model units -> metres)")
    if fps is not None and not fps > 0:
        raise ValueError(f"--fps={fps}: expected a positive number of frames a second")
    if not max_image_size > 0:
        raise ValueError(f"--max_image_size={max_image_size}: expected a positive number of pixels")


def check_scale_names(scale_from, names: list[str]) -> None:
    """``--scale_from``'s two images must be photos of ``--images`` (names as in the folder)."""
    if not scale_from:
        return
    a, b, _ = scale_from
    for name in (a, b):
        if name not in names:
            raise ValueError(f"--scale_from: {name!r} is not a readable photo of --images (names as in the folder, "
                             f"e.g. {names[0]!r})")
    if a == b:
        raise ValueError(f"--scale_from: {a!r} twice; give two different photos")


def scale_factor(model, scale_from: tuple[str, str, float] | None, scale: float | None) -> float | None:
    """The factor that makes the model metric: ``scale``, or ``metres / |c_a - c_b|`` for ``scale_from``
    (model names); None when neither is given.

    Raises:
      ValueError: an image that the model did not register, or coincident centres.
    """
    if scale is not None:
        return float(scale)
    if not scale_from:
        return None
    a, b, metres = scale_from
    centres = {}
    for name in (a, b):
        image = model.find_image_with_name(name)
        if image is None or not image.has_pose:
            raise ValueError(f"--scale_from: {name!r} was not registered by the reconstruction; the model is kept in "
                             "model units. Run again with two registered images (the report lists the others): the "
                             "features and matches are reused")
        centres[name] = np.asarray(image.projection_center(), np.float64)
    distance = float(np.linalg.norm(centres[a] - centres[b]))
    if distance < 1e-9:
        raise ValueError(f"--scale_from: {a!r} and {b!r} have the same camera centre in the model")
    return float(metres) / distance


def extraction_key(inputs: inputs_lib.Inputs, groups, camera_model: str, intrinsics, max_image_size: int) -> str:
    """A digest of what the feature database depends on: the photos (names, sizes in bytes, times
    modified), their camera groups and the camera and extraction options."""
    digest = hashlib.sha256()
    for photo in inputs.photos:
        stat = os.stat(os.path.join(inputs.images_dir, photo.name))
        digest.update(f"{photo.name}|{stat.st_size}|{stat.st_mtime_ns}\n".encode())
    digest.update(repr([[p.name for p in g] for g in groups]).encode())
    digest.update(repr((camera_model, intrinsics, int(max_image_size))).encode())
    return digest.hexdigest()[:16]


def _pieces_summary(pieces: dict, names: list[str]) -> dict:
    sizes = {k: rec.num_reg_images() for k, rec in pieces.items()}
    chosen = max(sizes, key=lambda k: (sizes[k], -k)) if sizes else None
    registered = set()
    if chosen is not None:
        registered = {pieces[chosen].images[i].name for i in pieces[chosen].reg_image_ids()}
    return {"pieces": len(pieces), "sizes": sorted(sizes.values(), reverse=True), "chosen": chosen,
            "registered": len(registered), "left_out": [n for n in names if n not in registered]}


def drift(old, new) -> float:
    """How far mapping again moved the camera centres of the images two models share: the median distance
    after the similarity that best maps ``new``'s centres onto ``old``'s, as a share of ``old``'s extent
    (``inf`` when they share fewer than 3 images)."""
    a = {old.images[i].name: np.asarray(old.images[i].projection_center()) for i in old.reg_image_ids()}
    b = {new.images[i].name: np.asarray(new.images[i].projection_center()) for i in new.reg_image_ids()}
    common = sorted(set(a) & set(b))
    if len(common) < 3:
        return float("inf")
    pa, pb = np.array([a[n] for n in common]), np.array([b[n] for n in common])
    extent = float(np.linalg.norm(np.ptp(pa, axis=0))) or 1.0
    s, r, t = similarity(pb, pa)
    return float(np.median(np.linalg.norm(s * pb @ r.T + t - pa, axis=1)) / extent)


def similarity(source: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """The least-squares similarity ``target ~ s R source + t`` (Umeyama 1991) of point sets ``(N, 3)``:
    ``(s, R (3, 3), t (3,))``."""
    source, target = np.asarray(source, np.float64), np.asarray(target, np.float64)
    mu_s, mu_t = source.mean(0), target.mean(0)
    xs, xt = source - mu_s, target - mu_t
    u, d, vt = np.linalg.svd(xt.T @ xs / len(source))
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2, 2] = -1.0
    rotation = u @ sign @ vt
    s = float(np.trace(np.diag(d) @ sign) / np.mean(np.sum(xs ** 2, axis=1)))
    return s, rotation, mu_t - s * rotation @ mu_s


def join_pieces(database: str, root: str, work: str, names: list[str], pieces: dict, options, num_threads: int):
    """When the largest piece leaves images out, tries what joins them, in order, each followed by mapping
    again: matching each left-out image with its ``JOIN_WINDOW`` neighbours in walk order; with its
    ``JOIN_RETRIEVED`` most similar images of any walk (``pairs.retrieval_pairs``); with every image. A new
    mapping is kept when its largest piece holds more images and moved the images the old one held by less
    than ``JOIN_MAX_DRIFT`` of their extent (:func:`drift`: a mapping that folds the walk onto itself, as
    repeated facades can make it, moves them). Returns ``(pieces, {"tried": [...], "before", "after",
    "seconds"})``."""
    t0 = time.perf_counter()
    best = _pieces_summary(pieces, names)
    record = {"tried": [], "before": {k: best[k] for k in ("pieces", "sizes", "registered")}}
    vectors = {}

    def retrieved(left):
        if not vectors:  # the vocabulary is fitted once, and only when this attempt is reached
            vectors.update(pairs_lib.bag_of_words(pairs_lib.database_descriptors(database)))
        return pairs_lib.retrieval_pairs(vectors, left, JOIN_RETRIEVED)

    attempts = (("their neighbours in walk order", lambda left: pairs_lib.window_pairs(left, names, JOIN_WINDOW)),
                (f"their {JOIN_RETRIEVED} most similar images (bag of visual words)", retrieved),
                (f"all {len(names)} images", lambda left: pairs_lib.cross_pairs(left, names)))
    for k, (what, make_pairs) in enumerate(attempts):
        left = best["left_out"]
        if not left:
            break
        matched = colmap_run.match(database, make_pairs(left), work, num_threads, f"joining: {len(left)} left-out images")
        if not matched["matched"]:
            record["tried"].append(f"matched the {len(left)} images outside the largest piece with {what}: no new pairs")
            continue
        again, _ = colmap_run.map_images(database, root, os.path.join(work, f"sparse_joined_{k}"), options, len(names),
                                         "registering images again")
        after = _pieces_summary(again, names)
        moved = drift(pieces[best["chosen"]], again[after["chosen"]]) if after["chosen"] is not None else float("inf")
        kept = after["registered"] > best["registered"] and moved < JOIN_MAX_DRIFT
        record["tried"].append(
            f"matched the {len(left)} images outside the largest piece with {what} ({matched['matched']} new pairs) and "
            f"mapped again: largest piece {best['registered']} -> {after['registered']} images, the images it held "
            f"moved {100 * moved:.1f} % of their extent: {'kept' if kept else 'not kept'}")
        if kept:
            pieces, best = again, after
    record["after"] = {k: best[k] for k in ("pieces", "sizes", "registered")}
    record["seconds"] = time.perf_counter() - t0
    return pieces, record


def cameras_of(model) -> list[dict]:
    """The report's cameras of a model: id, model, parameters (COLMAP's order and convention), size, focal
    length (px) and its images (count and first name)."""
    members: dict[int, list[str]] = {}
    for image_id in model.reg_image_ids():
        image = model.images[image_id]
        members.setdefault(image.camera_id, []).append(image.name)
    out = []
    for camera_id, names in sorted(members.items()):
        camera = model.cameras[camera_id]
        out.append({"camera_id": int(camera_id), "model": camera.model.name, "params": [float(v) for v in camera.params],
                    "width": int(camera.width), "height": int(camera.height),
                    "focal_px": float(camera.mean_focal_length()), "images": len(names),
                    "first_image": sorted(names, key=labels_lib.natural_key)[0]})
    return out


def write_scene(model, root: str, out_dir: str, camera_model: str, work_dir: str) -> tuple[str, str]:
    """Writes the kept model to ``SCENE_DIR/sparse`` and, for a camera model with distortion, undistorted
    images and model to ``SCENE_DIR/undistorted``; returns ``(images_dir, model_dir)`` relative to
    ``out_dir`` where inside it (the builder reads them)."""
    pycolmap = colmap_model.import_pycolmap()
    sparse = os.path.join(out_dir, scene_dir.MODEL_DIR)
    os.makedirs(sparse)
    model.write(sparse)
    if camera_model in colmap_model.PINHOLE_MODELS:
        return _relative(root, out_dir), scene_dir.MODEL_DIR
    undistorted = os.path.join(out_dir, scene_dir.UNDISTORTED_DIR)
    pycolmap.undistort_images(undistorted, sparse, root)
    return (os.path.join(scene_dir.UNDISTORTED_DIR, colmap_model.IMAGES_DIR),
            os.path.join(scene_dir.UNDISTORTED_DIR, "sparse"))


def _relative(path: str, base: str) -> str:
    path, base = os.path.realpath(path), os.path.realpath(base)
    return os.path.relpath(path, base) if path.startswith(base + os.sep) else path


def _key_of_video(video: str, fps: float) -> str:
    stat = os.stat(video)
    return hashlib.sha256(f"{os.path.realpath(video)}|{stat.st_size}|{stat.st_mtime_ns}|{fps}".encode()).hexdigest()[:16]


def _scan_bar(images_dir: str, skip_unreadable: bool) -> inputs_lib.Inputs:
    names, _ = inputs_lib.list_files(images_dir)
    with colmap_run.stage_bar("checking photos", len(names), "photo") as bar:
        return inputs_lib.scan(images_dir, skip_unreadable=skip_unreadable, min_images=MIN_IMAGES,
                               progress=lambda n: bar.update(n - bar.n))


def _prepare_scene(out_dir: str, claimed: dict, state: dict, keep: set[str]) -> list[str]:
    """Replaces what an earlier run wrote except ``keep`` (saying so), records the state; returns what
    was replaced."""
    legacy_kept = [colmap_model.IMAGES_DIR] if claimed["legacy"] and colmap_model.IMAGES_DIR in claimed["written"] else []
    keep = keep | {scene_dir.STATE_FILE} | set(legacy_kept)
    replaced = scene_dir.replace(out_dir, [e for e in claimed["written"] if e not in keep],
                                 "written by an earlier reconstruct of this scene directory")
    state["legacy_kept"] = sorted(set(state.get("legacy_kept", [])) | set(legacy_kept))
    scene_dir.write_state(out_dir, state)
    return replaced


def reconstruct(images_dir: str | None, out_dir: str, *, video: str | None = None, fps: float = 2.0,
                matcher: str = "auto", camera_model: str = "SIMPLE_RADIAL", camera_mode: str = "auto",
                intrinsics: str | None = None, scale_from: tuple[str, str, float] | None = None,
                scale: float | None = None, max_image_size: int = 1600, num_threads: int = -1,
                min_tri_angle: float = MIN_TRI_ANGLE_DEG, skip_unreadable: bool = False,
                verbose: bool = False) -> dict:
    """Reconstructs ``images_dir`` (or ``video``'s frames, ``fps`` a second) into the scene directory
    ``out_dir`` and returns the report (also ``out_dir/reconstruction_report.json``); see the module
    docstring. ``intrinsics``: ``"fx fy cx cy [k1 k2 p1 p2]"`` (``experiments.own_scene.cameras``).
    ``num_threads``: COLMAP's threads (-1: every core); with 1 the same photos give the same model
    (COLMAP's random numbers are seeded with ``RANDOM_SEED``; several threads make them in another order).

    Raises:
      ValueError: any bad argument or photo, an ``out_dir`` that is not reconstruct's to write (all before
        COLMAP starts); no model, or a model of fewer than ``MIN_IMAGES`` images; a ``scale_from`` image
        left unregistered (the model is then kept in model units).
    """
    t_start = time.perf_counter()
    check_arguments(matcher=matcher, camera_model=camera_model, camera_mode=camera_mode, scale_from=scale_from,
                    scale=scale, fps=fps if video else None, max_image_size=max_image_size)
    known = cameras_lib.parse_intrinsics(intrinsics)
    if bool(images_dir) == bool(video):
        raise ValueError("give exactly one of --images and --video")
    if video:
        video_lib.check_video(video)
    claimed = scene_dir.claim(out_dir, images_dir, video)
    previous = claimed["previous"] or {}
    state = {"tool": "experiments.reconstruct", "version": VERSION, "finished": False,
             "legacy_kept": previous.get("legacy_kept", [])}
    replaced, reused = [], {}
    if video:
        state["video_key"] = _key_of_video(video, fps)
        reused["video_frames"] = previous.get("video_key") == state["video_key"]
        keep = set(claimed["written"]) - {scene_dir.VIDEO_DIR} if not reused["video_frames"] else set(claimed["written"])
        replaced += _prepare_scene(out_dir, claimed, state, keep)
        claimed["written"] = [e for e in claimed["written"] if e not in replaced]
        images_dir = os.path.join(out_dir, scene_dir.VIDEO_DIR)
        video_lib.extract_video_frames(video, fps, images_dir)
    inputs = _scan_bar(images_dir, skip_unreadable)
    check_scale_names(scale_from, inputs.names)
    groups = cameras_lib.camera_groups(inputs.photos, camera_mode, known)
    state["extraction_key"] = extraction_key(inputs, groups, camera_model, known, max_image_size)
    same = previous.get("extraction_key") == state["extraction_key"] and not claimed["legacy"]
    keep = {scene_dir.WORK_DIR, scene_dir.LOG_FILE, inputs_lib.UPRIGHT_DIR} if same else set()
    replaced += _prepare_scene(out_dir, claimed, state, keep | ({scene_dir.VIDEO_DIR} if video else set()))
    logging.info("reconstruct: %d photos of %s, %d cameras, into %s", len(inputs.photos), images_dir, len(groups),
                 out_dir)
    root, names, exif = inputs_lib.stage(inputs, out_dir)
    model_names = [names[n] for n in inputs.names]
    work = os.path.join(out_dir, scene_dir.WORK_DIR)
    os.makedirs(work, exist_ok=True)
    database = os.path.join(work, "database.db")
    used_matcher = choose_matcher(len(model_names), matcher)
    pairs = (pairs_lib.exhaustive_pairs(model_names) if used_matcher == "exhaustive"
             else pairs_lib.sequential_pairs(model_names, SEQUENTIAL_OVERLAP))
    options = mapping_options(num_threads, min_tri_angle, fixed_intrinsics=known is not None)
    seconds = {}
    colmap_model.import_pycolmap().set_random_seed(RANDOM_SEED)
    with colmap_run.quiet_log(os.path.join(out_dir, scene_dir.LOG_FILE), verbose):
        extracted = colmap_run.extract(database, root, groups, names, camera_model=camera_model, intrinsics=known,
                                       max_image_size=max_image_size, num_threads=num_threads)
        matched = colmap_run.match(database, pairs, work, num_threads, f"matching ({used_matcher})")
        pieces, seconds["mapping"] = colmap_run.map_images(database, root, os.path.join(work, "sparse"), options,
                                                           len(model_names))
        pieces, joining = join_pieces(database, root, work, model_names, pieces, options, num_threads)
    seconds.update(extraction=extracted["seconds"], matching=matched["seconds"], joining=joining.get("seconds", 0.0))
    reused.update(features=extracted["reused"], pairs=matched["reused"])
    kept = _pieces_summary(pieces, model_names)
    if kept["registered"] < MIN_IMAGES:
        raise ValueError(f"the largest model holds {kept['registered']} of {len(model_names)} images ({kept['pieces']} "
                         f"pieces, sizes {kept['sizes']}); at least {MIN_IMAGES} are needed: take more photos that "
                         f"overlap (see {os.path.join(out_dir, scene_dir.LOG_FILE)})")
    model = pieces[kept["chosen"]]
    mapped_scale = (names[scale_from[0]], names[scale_from[1]], scale_from[2]) if scale_from else None
    factor = scale_factor(model, mapped_scale, scale)
    if factor is not None:
        pycolmap = colmap_model.import_pycolmap()
        model.transform(pycolmap.Sim3d(factor, pycolmap.Rotation3d(), np.zeros(3)))
    t0 = time.perf_counter()
    undistort = (known.model if known else camera_model) not in colmap_model.PINHOLE_MODELS
    images_rel, model_rel = write_scene(model, root, out_dir, "OPENCV" if undistort else "PINHOLE", work)
    seconds["writing"] = time.perf_counter() - t0
    frames, _, _ = colmap_model.read_model_frames(os.path.join(out_dir, model_rel))
    depths = lam_rule.point_depths(frames)
    units = "metres" if factor is not None else "model units (arbitrary: no --scale_from or --scale given)"
    report = {
        "images": len(model_names), "registered": kept["registered"],
        "unregistered": kept["left_out"], "models": kept["pieces"], "model_sizes": kept["sizes"],
        "mean_reprojection_error_px": float(model.compute_mean_reprojection_error()),
        "points": int(model.num_points3D()), "matcher": used_matcher,
        "camera_model": known.model if known else camera_model, "camera_mode": camera_mode,
        "intrinsics": intrinsics or None, "min_tri_angle_deg": float(min_tri_angle), "undistorted": undistort,
        "units": units, "scale": factor, "scale_from": list(scale_from) if scale_from else None,
        "point_depths": {"median": depths[0], "p90": depths[1]},
        "lambda_analysis": lam_rule.recommended_lam(frames, depths), "image_names": model_names,
        "source_names": {m: n for n, m in names.items() if m != n},
        "images_dir": images_rel, "model_dir": model_rel, "fingerprint": colmap_model.fingerprint(frames),
        "camera_groups": [cameras_lib.describe_group(g) for g in groups], "cameras": cameras_of(model),
        "exif": exif, "unreadable": [{"image": n, "reason": why} for n, why in inputs.unreadable],
        "other_files": list(inputs.other_files), "video": video, "joining": joining, "reused": reused,
        "replaced": replaced, "version": VERSION,
        "seconds": {**seconds, "total": time.perf_counter() - t_start},
    }
    path = os.path.join(out_dir, colmap_model.REPORT_FILE)
    with open(path + ".tmp", "w") as f:
        json.dump(report, f, indent=2)
    os.replace(path + ".tmp", path)
    state.update(finished=True, written=sorted(e for e in scene_dir.OWN_ENTRIES if os.path.exists(os.path.join(out_dir, e))))
    scene_dir.write_state(out_dir, state)
    return report
