"""Your own scene: photos (or a video) -> a COLMAP model the ``colmap_scene`` builder reads.

``reconstruct(images_dir, out_dir, ...)`` runs COLMAP through ``pycolmap``: SIFT extraction with one shared
camera, matching (exhaustive up to ``EXHAUSTIVE_MAX`` images, else sequential with ``SEQUENTIAL_OVERLAP``
neighbours and loop closure by quadratic overlap: measured, see ``docs/own_scene.md``), incremental
mapping with triangulation angles down to ``MIN_TRI_ANGLE_DEG`` (a walk that turns keeps little parallax). The largest piece is kept; a camera model other than pinhole is undistorted, so the scene
directory always holds pinhole images: ``out_dir/images/`` (named as given), ``out_dir/sparse/`` and
``out_dir/reconstruction_report.json``. Scale: an SfM model's units are arbitrary; ``scale_from=(a, b,
metres)`` (two images whose camera centres are that far apart) or ``scale`` rescales the model to metres.
The report also carries the ``lam`` that ``experiments.lambda_analysis``' rule recommends for the
registered poses (``configs/own_scene.py`` reads it).
"""

from __future__ import annotations

import json
import os
import shutil
import time

import numpy as np
from absl import logging

from datasets import labels as labels_lib
from datasets.colmap_scene import colmap_model

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")
MIN_IMAGES = 10  # fewer cannot make a model worth training on
EXHAUSTIVE_MAX = 60  # matcher "auto": exhaustive up to this many images (all pairs), sequential above:
#                      150 frames of one walk folded onto themselves with exhaustive matching (docs/own_scene.md)
SEQUENTIAL_OVERLAP = 20  # sequential matching: each image against this many following ones
MIN_TRI_ANGLE_DEG = 0.5  # the smallest triangulation angle a 3D point is made (and kept) with; COLMAP's 1.5
#                          split a walk that turns into pieces where turning leaves little parallax
INIT_MIN_TRI_ANGLE_DEG = 8.0  # the initial pair's smallest triangulation angle (COLMAP's 16)
MATCHERS = ("auto", "exhaustive", "sequential")
CAMERA_MODELS = ("PINHOLE", "SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV")


def list_images(images_dir: str) -> list[str]:
    """The image files under ``images_dir`` (recursively; sub-folders are sequences), as relative names in
    natural order.

    Raises:
      ValueError: the folder does not exist or holds fewer than ``MIN_IMAGES`` images (names the count).
    """
    if not os.path.isdir(images_dir):
        raise ValueError(f"--images={images_dir}: not a folder")
    names = []
    for root, _, files in os.walk(images_dir):
        for name in files:
            if name.lower().endswith(IMAGE_EXTENSIONS):
                names.append(os.path.relpath(os.path.join(root, name), images_dir).replace(os.sep, "/"))
    names.sort(key=labels_lib.natural_key)
    if len(names) < MIN_IMAGES:
        raise ValueError(f"--images={images_dir}: {len(names)} images ({', '.join(IMAGE_EXTENSIONS)}), at least "
                         f"{MIN_IMAGES} are needed for a reconstruction (photograph the place from many overlapping "
                         "viewpoints)")
    return names


def check_readable(images_dir: str, names: list[str]) -> None:
    """Raises ValueError naming every file that is not a readable image."""
    from PIL import Image

    bad = []
    for name in names:
        try:
            with Image.open(os.path.join(images_dir, name)) as image:
                image.verify()
        except Exception as err:  # PIL raises several types for corrupt files
            bad.append(f"{name} ({type(err).__name__})")
    if bad:
        raise ValueError(f"--images={images_dir}: {len(bad)} files are not readable images: {', '.join(bad[:10])}")


def extract_video_frames(video: str, fps: float, out_dir: str) -> list[str]:
    """Decodes ``video`` with PyAV and writes about ``fps`` frames a second as ``out_dir/frame_00000.jpg``...;
    returns their names."""
    try:
        import av
    except ImportError as err:
        raise ImportError("PyAV is not installed: pip install -e '.[colmap]'") from err
    if fps <= 0:
        raise ValueError(f"--fps={fps}: expected a positive number of frames a second")
    os.makedirs(out_dir, exist_ok=True)
    names, next_time = [], 0.0
    try:
        container = av.open(video)
    except Exception as err:
        raise ValueError(f"--video={video}: not a readable video ({type(err).__name__}: {err})") from None
    with container:
        if not container.streams.video:
            raise ValueError(f"--video={video}: the file has no video stream")
        for frame in container.decode(video=0):
            if frame.time is None or frame.time + 1e-6 < next_time:
                continue
            name = f"frame_{len(names):05d}.jpg"
            frame.to_image().save(os.path.join(out_dir, name), quality=95)
            names.append(name)
            next_time += 1.0 / fps
    if not names:
        raise ValueError(f"--video={video}: no frames could be decoded")
    logging.info("reconstruct: %d frames from %s at %g a second into %s", len(names), video, fps, out_dir)
    return names


def choose_matcher(count: int, matcher: str = "auto") -> str:
    """``matcher``, or for ``"auto"`` exhaustive up to ``EXHAUSTIVE_MAX`` images and sequential above."""
    if matcher not in MATCHERS:
        raise ValueError(f"--matcher={matcher}: expected one of {MATCHERS}")
    if matcher != "auto":
        return matcher
    return "exhaustive" if count <= EXHAUSTIVE_MAX else "sequential"


def mapping_options(num_threads: int, min_tri_angle: float = MIN_TRI_ANGLE_DEG,
                    init_min_tri_angle: float = INIT_MIN_TRI_ANGLE_DEG):
    """``pycolmap.IncrementalPipelineOptions`` with the triangulation angles (degrees) ``min_tri_angle``
    (making a point and filtering it) and ``init_min_tri_angle`` (the initial pair)."""
    pycolmap = colmap_model.import_pycolmap()
    options = pycolmap.IncrementalPipelineOptions()
    options.num_threads = int(num_threads)
    options.triangulation.min_angle = float(min_tri_angle)
    options.mapper.filter_min_tri_angle = float(min_tri_angle)
    options.mapper.init_min_tri_angle = float(init_min_tri_angle)
    return options


def run_colmap(images_dir: str, work_dir: str, names: list[str], matcher: str, camera_model: str,
               max_image_size: int, num_threads: int, min_tri_angle: float = MIN_TRI_ANGLE_DEG) -> tuple[dict, dict]:
    """Extraction, matching and incremental mapping (:func:`mapping_options`) in ``work_dir``: ``(pieces
    {index: Reconstruction}, seconds {"extraction", "matching", "mapping"})``."""
    pycolmap = colmap_model.import_pycolmap()
    os.makedirs(work_dir, exist_ok=True)
    database = os.path.join(work_dir, "database.db")
    if os.path.exists(database):
        os.remove(database)
    seconds = {}
    t0 = time.perf_counter()
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = camera_model
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.max_image_size = int(max_image_size)
    extraction.num_threads = int(num_threads)
    pycolmap.extract_features(database, images_dir, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader, extraction_options=extraction, device=pycolmap.Device.cpu)
    seconds["extraction"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = int(num_threads)
    if matcher == "exhaustive":
        pycolmap.match_exhaustive(database, matching_options=matching, device=pycolmap.Device.cpu)
    else:
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = SEQUENTIAL_OVERLAP
        pairing.quadratic_overlap = True
        pycolmap.match_sequential(database, matching_options=matching, pairing_options=pairing,
                                  device=pycolmap.Device.cpu)
    seconds["matching"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    options = mapping_options(num_threads, min_tri_angle)
    pieces = pycolmap.incremental_mapping(database, images_dir, os.path.join(work_dir, "sparse"), options=options)
    seconds["mapping"] = time.perf_counter() - t0
    return dict(pieces), seconds


def scale_factor(model, names: list[str], scale_from: tuple[str, str, float] | None, scale: float | None) -> float | None:
    """The factor that makes the model metric: ``scale``, or ``metres / |c_a - c_b|`` for ``scale_from``;
    None when neither is given.

    Raises:
      ValueError: both given, an image that is not in ``--images`` or not registered, coincident centres.
    """
    if scale_from and scale:
        raise ValueError("give --scale_from or --scale, not both")
    if scale is not None:
        if not scale > 0:
            raise ValueError(f"--scale={scale}: expected a positive factor")
        return float(scale)
    if not scale_from:
        return None
    a, b, metres = scale_from
    for name in (a, b):
        if name not in names:
            raise ValueError(f"--scale_from: {name!r} is not an image of --images (names as in the folder, e.g. "
                             f"{names[0]!r})")
    centres = {}
    for name in (a, b):
        image = model.find_image_with_name(name)
        if image is None or not image.has_pose:
            raise ValueError(f"--scale_from: {name!r} was not registered by the reconstruction; choose two registered images")
        centres[name] = np.asarray(image.projection_center(), np.float64)
    distance = float(np.linalg.norm(centres[a] - centres[b]))
    if distance < 1e-9:
        raise ValueError(f"--scale_from: {a!r} and {b!r} have the same camera centre in the model")
    return float(metres) / distance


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


def umeyama(source: np.ndarray, target: np.ndarray, with_scale: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
    """The similarity ``target ~ s R source + t`` of least squares (Umeyama 1991): ``(s, R (3, 3), t (3,))``
    for point sets ``(N, 3)``."""
    source, target = np.asarray(source, np.float64), np.asarray(target, np.float64)
    mu_s, mu_t = source.mean(0), target.mean(0)
    xs, xt = source - mu_s, target - mu_t
    u, d, vt = np.linalg.svd(xt.T @ xs / len(source))
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2, 2] = -1.0
    rotation = u @ sign @ vt
    s = float(np.trace(np.diag(d) @ sign) / np.mean(np.sum(xs ** 2, axis=1))) if with_scale else 1.0
    return s, rotation, mu_t - s * rotation @ mu_s


def recommended_lam(frames, depths: tuple[float, float]) -> dict:
    """``experiments.lambda_analysis``' rule on the registered poses (centred positions, the default grid and
    tolerance), with the distortion depths ``depths`` (model units)."""
    from configs import default
    from datasets import targets
    from experiments import lambda_analysis

    cfg = default.get_config().lambda_analysis
    position = np.array([f.position for f in frames])
    orientation = np.array([f.orientation for f in frames])
    norm = targets.PositionNormalization.from_positions(position, "center")
    result = lambda_analysis.distortion_and_coefficients(norm.encode(position), orientation, cfg.lams, depths,
                                                         cfg.forward_axis)
    return lambda_analysis.recommend(result, cfg.tolerance)


def point_depths(frames) -> tuple[float, float]:
    """The median and 90th-percentile depth of the points the frames observe (model units)."""
    from scipy.spatial.transform import Rotation

    depths = []
    for f in frames:
        if len(f.points):
            r = Rotation.from_quat(np.r_[f.orientation[1:], f.orientation[:1]]).as_matrix()
            depths.append(((f.points - f.position) @ r)[:, 2])
    values = np.concatenate(depths) if depths else np.array([1.0])
    values = values[values > 0]
    return float(np.median(values)), float(np.percentile(values, 90))


def _write_scene(model, images_dir: str, out_dir: str, names: list[str], camera_model: str, work_dir: str) -> None:
    """``out_dir/images`` and ``out_dir/sparse`` from the chosen piece: copied as they are for a pinhole
    camera, undistorted (pycolmap) otherwise."""
    pycolmap = colmap_model.import_pycolmap()
    for sub in ("images", "sparse"):
        shutil.rmtree(os.path.join(out_dir, sub), ignore_errors=True)
    if camera_model in colmap_model.PINHOLE_MODELS:
        for name in names:
            target = os.path.join(out_dir, colmap_model.IMAGES_DIR, name)
            os.makedirs(os.path.dirname(target), exist_ok=True)
            shutil.copyfile(os.path.join(images_dir, name), target)
        os.makedirs(os.path.join(out_dir, "sparse"))
        model.write(os.path.join(out_dir, "sparse"))
        return
    distorted = os.path.join(work_dir, "chosen")
    shutil.rmtree(distorted, ignore_errors=True)
    os.makedirs(distorted)
    model.write(distorted)
    undistorted = os.path.join(work_dir, "undistorted")
    shutil.rmtree(undistorted, ignore_errors=True)
    pycolmap.undistort_images(undistorted, distorted, images_dir)
    shutil.move(os.path.join(undistorted, "images"), os.path.join(out_dir, colmap_model.IMAGES_DIR))
    shutil.move(os.path.join(undistorted, "sparse"), os.path.join(out_dir, "sparse"))


def reconstruct(images_dir: str, out_dir: str, *, matcher: str = "auto", camera_model: str = "SIMPLE_RADIAL",
                scale_from: tuple[str, str, float] | None = None, scale: float | None = None,
                max_image_size: int = 1600, num_threads: int = -1, image_names: list[str] | None = None,
                min_tri_angle: float = MIN_TRI_ANGLE_DEG) -> dict:
    """Reconstructs ``images_dir`` into the scene directory ``out_dir`` and returns the report (also
    ``out_dir/reconstruction_report.json``); see the module docstring.

    Raises:
      ValueError: too few or unreadable images, an unknown matcher or camera model, a bad scale, or no
        model at all (COLMAP registered nothing).
    """
    if camera_model not in CAMERA_MODELS:
        raise ValueError(f"--camera_model={camera_model}: expected one of {CAMERA_MODELS}")
    t_start = time.perf_counter()
    names = image_names or list_images(images_dir)
    check_readable(images_dir, names)
    used_matcher = choose_matcher(len(names), matcher)
    os.makedirs(out_dir, exist_ok=True)
    work_dir = os.path.join(out_dir, "colmap")
    logging.info("reconstruct: %d images of %s, %s matching, camera %s, into %s", len(names), images_dir,
                 used_matcher, camera_model, out_dir)
    pieces, seconds = run_colmap(images_dir, work_dir, names, used_matcher, camera_model, max_image_size, num_threads,
                                 min_tri_angle)
    if not pieces:
        raise ValueError(f"--images={images_dir}: COLMAP registered no images ({len(names)} given, {used_matcher} "
                         "matching): the photos may overlap too little or lack texture")
    sizes = {k: rec.num_reg_images() for k, rec in pieces.items()}
    chosen = max(sizes, key=lambda k: (sizes[k], -k))
    model = pieces[chosen]
    registered = sorted({model.images[i].name for i in model.reg_image_ids()}, key=labels_lib.natural_key)
    factor = scale_factor(model, names, scale_from, scale)
    if factor is not None:
        import pycolmap

        model.transform(pycolmap.Sim3d(factor, pycolmap.Rotation3d(), np.zeros(3)))
    t0 = time.perf_counter()
    _write_scene(model, images_dir, out_dir, names, camera_model, work_dir)
    seconds["writing"] = time.perf_counter() - t0
    frames, _, _ = colmap_model.read_frames(out_dir)
    depths = point_depths(frames)
    units = "metres" if factor is not None else "model units (arbitrary: no --scale_from or --scale given)"
    report = {
        "images": len(names), "registered": len(registered),
        "unregistered": [n for n in names if n not in set(registered)],
        "models": len(pieces), "model_sizes": sorted(sizes.values(), reverse=True),
        "mean_reprojection_error_px": float(model.compute_mean_reprojection_error()),
        "points": int(model.num_points3D()), "matcher": used_matcher, "camera_model": camera_model,
        "min_tri_angle_deg": float(min_tri_angle),
        "undistorted": camera_model not in colmap_model.PINHOLE_MODELS,
        "units": units, "scale": factor, "scale_from": list(scale_from) if scale_from else None,
        "point_depths": {"median": depths[0], "p90": depths[1]},
        "lambda_analysis": recommended_lam(frames, depths), "image_names": names,
        "seconds": {**seconds, "total": time.perf_counter() - t_start},
    }
    with open(os.path.join(out_dir, colmap_model.REPORT_FILE), "w") as f:
        json.dump(report, f, indent=2)
    return report


def describe(report: dict, out_dir: str) -> str:
    """The report in words, for the terminal."""
    lines = [f"reconstruction of {report['images']} images ({report['matcher']} matching, "
             f"{report['camera_model']} camera{', undistorted' if report['undistorted'] else ''}): "
             f"{report['registered']} registered in the largest of {report['models']} piece(s) "
             f"(sizes {report['model_sizes']}), {report['points']} points, mean reprojection error "
             f"{report['mean_reprojection_error_px']:.2f} px, {report['seconds']['total']:.0f} s"]
    if report["unregistered"]:
        shown = ", ".join(report["unregistered"][:10]) + (" ..." if len(report["unregistered"]) > 10 else "")
        lines.append(f"WARNING: {len(report['unregistered'])} images are not in the model and will not be used: {shown}")
    if report["models"] > 1 and report["registered"] == report["images"]:
        lines.append(f"note: COLMAP also made {report['models'] - 1} smaller piece(s), of images the model used "
                     "already holds: nothing is left out")
    elif report["models"] > 1:
        lines.append(f"WARNING: the images fell into {report['models']} separate pieces; only the largest is used "
                     "(take more photos joining the places, turning slowly; --matcher=exhaustive joins more but "
                     "can fold repeated facades onto each other: docs/own_scene.md)")
    if report["scale"] is None:
        lines.append("WARNING: the units are ARBITRARY (no --scale_from or --scale): every error reported later is "
                     "in model units, not metres")
    else:
        lines.append(f"units: metres (scale factor {report['scale']:.6g})")
    lam = report["lambda_analysis"]["lam"]
    lines.append(f"recommended lam {lam} (experiments.lambda_analysis' rule at depth "
                 f"{report['point_depths']['p90']:.3g}); scene directory: {out_dir}")
    lines.append(f"next: python -m experiments.train --config=configs/own_scene.py:{out_dir} --workdir=runs/own")
    return "\n".join(lines)
