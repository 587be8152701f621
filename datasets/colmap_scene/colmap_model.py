"""Reading a COLMAP reconstruction directory (``experiments.reconstruct``'s output, or any COLMAP model).

A scene directory holds the photos, named as the model names them, and the sparse model (COLMAP text or
binary, read with ``pycolmap``): where its ``reconstruction_report.json`` says (``images_dir``,
``model_dir``: what ``experiments.reconstruct`` writes since 2026-12-23), else in ``images/`` and
``sparse/`` or ``sparse/0/`` (COLMAP's own layout, a model made elsewhere) (:func:`scene_paths`).
Conventions converted here:

- COLMAP's ``cam_from_world`` is world-to-camera; the label is its inverse: the camera centre
  (``projection_center``) and the camera-to-world quaternion ``(w, x, y, z)``, ``w >= 0``;
- COLMAP puts the centre of the top-left pixel at ``(0.5, 0.5)``, ours at ``(0, 0)``: the principal point
  is moved by half a pixel;
- only pinhole cameras are accepted (``PINHOLE``, ``SIMPLE_PINHOLE``); others must be undistorted first.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os

import numpy as np

from datasets import rotations

IMAGES_DIR = "images"
SPARSE_DIRS = ("sparse/0", "sparse", ".")
REPORT_FILE = "reconstruction_report.json"
PINHOLE_MODELS = ("PINHOLE", "SIMPLE_PINHOLE")


def import_pycolmap():
    """``pycolmap``, or an ImportError that says which extra installs it."""
    try:
        import pycolmap
    except ImportError as err:
        raise ImportError("pycolmap is not installed: pip install -e '.[colmap]' (COLMAP for your own scene)") from err
    return pycolmap


def find_model(scene_dir: str) -> str:
    """The directory of the scene's sparse model (``sparse/0``, ``sparse`` or the scene directory itself).

    Raises:
      FileNotFoundError: none of them holds ``cameras.bin`` / ``cameras.txt`` (names what was looked at).
    """
    for sub in SPARSE_DIRS:
        path = os.path.normpath(os.path.join(scene_dir, sub))
        if any(os.path.exists(os.path.join(path, f"cameras.{ext}")) for ext in ("bin", "txt")):
            return path
    looked = ", ".join(os.path.join(scene_dir, s) for s in SPARSE_DIRS)
    raise FileNotFoundError(f"{scene_dir}: no COLMAP model (cameras/images/points3D .bin or .txt) in {looked}; "
                            "make one with python -m experiments.reconstruct --images=DIR --out=SCENE_DIR")


@dataclasses.dataclass(frozen=True)
class Frame:
    """One registered image: ``name`` (relative to ``images/``), ``position`` (3,) camera centre,
    ``orientation`` (4,) camera-to-world ``(w, x, y, z)``, ``intrinsics`` ``(fx, fy, cx, cy)`` in pixels of
    the model's image (centre of the top-left pixel at 0), ``size`` ``(W, H)``, ``points`` ``(n, 3)`` the
    3D points it observes and ``pixels`` ``(n, 2)`` ``(u, v)`` where it observes them."""

    name: str
    position: np.ndarray
    orientation: np.ndarray
    intrinsics: tuple[float, float, float, float]
    size: tuple[int, int]
    points: np.ndarray
    pixels: np.ndarray


def pinhole(camera, where: str) -> tuple[float, float, float, float]:
    """``(fx, fy, cx, cy)`` of a pycolmap camera, principal point in our pixel convention.

    Raises:
      ValueError: not a pinhole model (names the camera, its model and the fix).
    """
    model, p = camera.model.name, [float(v) for v in camera.params]
    if model == "PINHOLE":
        fx, fy, cx, cy = p
    elif model == "SIMPLE_PINHOLE":
        fx, cx, cy = p
        fy = fx
    else:
        raise ValueError(f"{where}: camera {camera.camera_id} is {model}, expected one of {PINHOLE_MODELS}: "
                         "undistort the model first (python -m experiments.reconstruct undistorts any other "
                         "camera model it estimates; or pycolmap.undistort_images)")
    return fx, fy, cx - 0.5, cy - 0.5


def read_report(scene_dir: str) -> dict:
    """The scene's ``reconstruction_report.json``, or ``{}`` for a model made elsewhere."""
    path = os.path.join(scene_dir, REPORT_FILE)
    if not os.path.exists(path):
        return {}
    with open(path) as f:
        return json.load(f)


def scene_paths(scene_dir: str) -> tuple[str, str]:
    """``(images folder, model folder)`` of a scene directory: those its report records (relative to the
    scene directory, or absolute), else ``images/`` and :func:`find_model`'s."""
    report = read_report(scene_dir)
    if report.get("model_dir") and report.get("images_dir"):
        return (os.path.join(scene_dir, report["images_dir"]), os.path.join(scene_dir, report["model_dir"]))
    return os.path.join(scene_dir, IMAGES_DIR), find_model(scene_dir)


def read_model_frames(path: str) -> tuple[list[Frame], np.ndarray, np.ndarray]:
    """The registered frames of the model in folder ``path`` (sorted by name), its points ``(N, 3)`` and
    their colours ``(N, 3)`` uint8."""
    pycolmap = import_pycolmap()
    model = pycolmap.Reconstruction(path)
    xyz = {pid: np.asarray(p.xyz, np.float64) for pid, p in model.points3D.items()}
    frames = []
    for image in sorted(model.images.values(), key=lambda im: im.name):
        if not image.has_pose:
            continue
        camera = model.cameras[image.camera_id]
        world_from_cam = image.cam_from_world().inverse() if callable(image.cam_from_world) else image.cam_from_world.inverse()
        observed = [(p.xy, p.point3D_id) for p in image.points2D if p.has_point3D() and p.point3D_id in xyz]
        pixels = np.array([np.asarray(xy, np.float64) - 0.5 for xy, _ in observed]).reshape(-1, 2)
        points = np.array([xyz[pid] for _, pid in observed]).reshape(-1, 3)
        matrix = np.asarray(world_from_cam.rotation.matrix(), np.float64)
        frames.append(Frame(name=image.name, position=np.asarray(image.projection_center(), np.float64),
                            orientation=rotations.quaternion_from_matrix(matrix[None])[0],
                            intrinsics=pinhole(camera, f"{path}: image {image.name}"),
                            size=(int(camera.width), int(camera.height)), points=points, pixels=pixels))
    cloud = np.array(list(xyz.values()), np.float64).reshape(-1, 3)
    colors = np.array([np.asarray(p.color, np.uint8) for p in model.points3D.values()], np.uint8).reshape(-1, 3)
    return frames, cloud, colors


def read_frames(scene_dir: str) -> tuple[list[Frame], np.ndarray, np.ndarray]:
    """:func:`read_model_frames` of the scene directory's model (:func:`scene_paths`)."""
    return read_model_frames(scene_paths(scene_dir)[1])


def fingerprint(frames: list[Frame]) -> str:
    """A short hash of the model's registered image names and poses (1e-6 resolution): two scenes, or two
    reconstructions of one scene, differ in it."""
    digest = hashlib.sha256()
    for frame in frames:
        digest.update(frame.name.encode())
        digest.update(np.round(np.concatenate([frame.position, frame.orientation]), 6).tobytes())
    return digest.hexdigest()[:16]


def photo_undistorter(scene_dir: str):
    """For a scene whose photos were undistorted (its report's ``undistorted``), a function that undistorts a
    new photo of the scene the same way: ``(H, W, 3)`` uint8 upright RGB -> the undistorted ``(H', W', 3)``,
    with the scene's camera of the photo's size (the one of most images, when several have it; a photo of
    no camera's size is returned as it is, with a warning). None for a pinhole scene."""
    report = read_report(scene_dir)
    if not report.get("undistorted"):
        return None
    pycolmap = import_pycolmap()
    cameras = sorted(report.get("cameras", []), key=lambda c: -c["images"])
    warned = set()

    def undistort(image: np.ndarray) -> np.ndarray:
        height, width = image.shape[:2]
        camera = next((c for c in cameras if (c["width"], c["height"]) == (width, height)), None)
        if camera is None:
            if (width, height) not in warned:
                warned.add((width, height))
                sizes = ", ".join(f"{c['width']}x{c['height']}" for c in cameras)
                logging.getLogger(__name__).warning(
                    "%s: a %dx%d photo matches none of the scene's cameras (%s): used without undistortion",
                    scene_dir, width, height, sizes)
            return image
        distorted = pycolmap.Camera.create_from_model_name(1, camera["model"], 1.0, width, height)
        distorted.params = np.asarray(camera["params"], np.float64)
        bitmap = pycolmap.Bitmap.from_array(np.ascontiguousarray(image, np.uint8))
        out, _ = pycolmap.undistort_image(pycolmap.UndistortCameraOptions(), bitmap, distorted)
        return np.asarray(out.to_array(), np.uint8)

    return undistort
