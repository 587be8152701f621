"""Reading a COLMAP reconstruction directory (``experiments.reconstruct``'s output, or any COLMAP model).

A scene directory holds ``images/`` (the photos, named as the model names them) and the sparse model in
``sparse/`` or ``sparse/0/`` (COLMAP text or binary, read with ``pycolmap``). Conventions converted here:

- COLMAP's ``cam_from_world`` is world-to-camera; the label is its inverse: the camera centre
  (``projection_center``) and the camera-to-world quaternion ``(w, x, y, z)``, ``w >= 0``;
- COLMAP puts the centre of the top-left pixel at ``(0.5, 0.5)``, ours at ``(0, 0)``: the principal point
  is moved by half a pixel;
- only pinhole cameras are accepted (``PINHOLE``, ``SIMPLE_PINHOLE``); others must be undistorted first.
"""

from __future__ import annotations

import dataclasses
import hashlib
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


def read_frames(scene_dir: str) -> tuple[list[Frame], np.ndarray, np.ndarray]:
    """The registered frames of the scene's model (sorted by name), its points ``(N, 3)`` and their
    colours ``(N, 3)`` uint8."""
    pycolmap = import_pycolmap()
    path = find_model(scene_dir)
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


def fingerprint(frames: list[Frame]) -> str:
    """A short hash of the model's registered image names and poses (1e-6 resolution): two scenes, or two
    reconstructions of one scene, differ in it."""
    digest = hashlib.sha256()
    for frame in frames:
        digest.update(frame.name.encode())
        digest.update(np.round(np.concatenate([frame.position, frame.orientation]), 6).tobytes())
    return digest.hexdigest()[:16]
