"""3D points of the scenes, as the builders store them: per-frame samples, intrinsics, the scene cloud.

Plain NumPy (rotations through scipy), shared by every builder (``features.pose_features`` declares the
per-frame ``points`` / ``points_valid`` / ``intrinsics``). Conventions:

- points are world coordinates in metres; camera coordinates are ``p_cam = R^T (p_world - t)`` for the
  camera-to-world label pose ``(t, R)``; the camera is a pinhole, x right, y down, z forward;
- pixel ``(u, v) = (column, row)``, the centre of the top-left pixel at ``(0, 0)``, so an image resized
  from width ``W`` to ``W'`` maps ``u`` to ``(u + 0.5) W' / W - 0.5`` (:func:`scale_intrinsics`);
- a frame's sample is deterministic: at most ``k`` rows evenly spaced over its candidates in their given
  order (:func:`sample_rows`), zero padding (``valid`` False) when it has fewer, never duplicates; pixels
  of an image are sampled spread over the image (:func:`sample_pixels`): raster order with a step of
  whole rows would take every point from one column, and such points leave the pose unconstrained.
"""

from __future__ import annotations

import io
import os

from etils import epath
import numpy as np
from PIL import Image

from datasets import features as features_lib
from datasets import rotations

#: ``info.metadata["points"]`` of a dataset built without 3D points (elsewhere: where its points come from).
NO_POINTS = "none"
#: 7-Scenes depth maps: millimetres; 0 and 65535 mark pixels without a measurement.
DEPTH_INVALID = (0, 65535)
#: 7-Scenes depth camera (Kinect v1): focal 585 px, principal point at the centre, for 640x480 maps.
SEVEN_SCENES_DEPTH_INTRINSICS = (585.0, 585.0, 320.0, 240.0)
SEVEN_SCENES_DEPTH_SIZE = (640, 480)


def sample_rows(count: int, k: int) -> np.ndarray:
    """``min(count, k)`` distinct indices evenly spaced over ``range(count)`` (all of them if ``count <= k``)."""
    if count <= k:
        return np.arange(count)
    return np.floor(np.arange(k) * (count / k)).astype(np.int64)


def sample_pixels(rows: np.ndarray, cols: np.ndarray, height: int, width: int, k: int) -> np.ndarray:
    """Indices of at most ``k`` of the candidate pixels ``(rows[i], cols[i])`` spread over an ``height x
    width`` image: the image is cut into a grid of about ``k`` cells of its aspect, each non-empty cell
    gives the candidate nearest its centre (cells in raster order, evenly thinned when more than ``k``),
    and remaining places are filled by the other candidates evenly spaced in their given order.
    Deterministic; no index twice; all of them when there are at most ``k`` candidates."""
    rows, cols = np.asarray(rows, np.int64), np.asarray(cols, np.int64)
    count = len(rows)
    if count <= k:
        return np.arange(count)
    gx = max(1, int(round(np.sqrt(k * width / height))))
    gy = max(1, int(np.ceil(k / gx)))
    cell_r, cell_c = rows * gy // height, cols * gx // width
    centre_r, centre_c = (cell_r + 0.5) * height / gy, (cell_c + 0.5) * width / gx
    distance = (rows + 0.5 - centre_r) ** 2 + (cols + 0.5 - centre_c) ** 2
    cell = cell_r * gx + cell_c
    order = np.lexsort((np.arange(count), distance, cell))  # by cell, then nearest the centre
    firsts = order[np.r_[True, cell[order][1:] != cell[order][:-1]]]
    chosen = firsts[sample_rows(len(firsts), k)]
    if len(chosen) < k:
        rest = np.setdiff1d(np.arange(count), chosen)
        chosen = np.concatenate([chosen, rest[sample_rows(len(rest), k - len(chosen))]])
    return np.sort(chosen)


def pad_points(points: np.ndarray, k: int = features_lib.POINTS_PER_FRAME) -> tuple[np.ndarray, np.ndarray]:
    """An evenly spaced sample of ``points`` ``(n, 3)`` as ``(float32 (k, 3), bool (k,))``, zero-padded.

    Raises:
      ValueError: ``points`` is not ``(n, 3)``.
    """
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"pad_points: expected points of shape (n, 3), got {points.shape}")
    chosen = points[sample_rows(len(points), k)]
    out = np.zeros((k, 3), np.float32)
    out[: len(chosen)] = chosen
    valid = np.zeros(k, bool)
    valid[: len(chosen)] = True
    return out, valid


def scale_intrinsics(intrinsics, source_size: tuple[int, int], target_size: tuple[int, int]) -> np.ndarray:
    """``(fx, fy, cx, cy)`` of an image of ``source_size`` ``(W, H)`` for the same view resized to
    ``target_size`` ``(W', H')``: float32 ``(4,)`` (pixel centres at integers, see the module docstring)."""
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    sx, sy = target_size[0] / source_size[0], target_size[1] / source_size[1]
    return np.array([fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5], np.float32)


def centred_intrinsics(focal: float, size: tuple[int, int]) -> tuple[float, float, float, float]:
    """Square pixels of focal ``focal`` px, principal point at the centre of a ``size`` ``(W, H)`` image."""
    return (float(focal), float(focal), (size[0] - 1) / 2.0, (size[1] - 1) / 2.0)


def image_size(data: bytes, *, where: str) -> tuple[int, int]:
    """``(W, H)`` of an encoded image, read from its header (EXIF rotation ignored: the datasets have none)."""
    try:
        return Image.open(io.BytesIO(data)).size
    except Exception as err:  # PIL raises several types for corrupt files.
        raise ValueError(f"{where}: not a readable image ({type(err).__name__}: {err})") from None


def read_depth_png(data: bytes, *, where: str) -> np.ndarray:
    """A 16-bit single-channel depth PNG as uint16 ``(H, W)`` (millimetres for 7-Scenes).

    Raises:
      ValueError: naming ``where``, when the file is not a readable 16-bit (or 32-bit integer) grey image.
    """
    try:
        image = Image.open(io.BytesIO(data))
        image.load()
    except Exception as err:
        raise ValueError(f"{where}: not a readable depth PNG ({type(err).__name__}: {err})") from None
    if image.mode not in ("I;16", "I;16B", "I;16L", "I"):
        raise ValueError(f"{where}: expected a 16-bit single-channel depth PNG (millimetres), got mode {image.mode!r}")
    depth = np.asarray(image)
    if depth.min(initial=0) < 0 or depth.max(initial=0) > 65535:
        raise ValueError(f"{where}: depth values outside 0..65535")
    return depth.astype(np.uint16)


def backproject_depth(depth_mm: np.ndarray, intrinsics, position: np.ndarray, orientation: np.ndarray,
                      k: int = features_lib.POINTS_PER_FRAME) -> tuple[np.ndarray, np.ndarray]:
    """A sample of the world points a depth map measures, as :func:`pad_points` returns it.

    Args:
      depth_mm: uint16 ``(H, W)`` depth along the optical axis (camera ``z``) in millimetres; pixels equal
        to 0 or 65535 (``DEPTH_INVALID``) are skipped.
      intrinsics: ``(fx, fy, cx, cy)`` of the depth map's own pixels.
      position: ``(3,)`` camera centre, world metres; orientation: ``(4,)`` camera-to-world ``(w, x, y, z)``.
      k: rows of the result.

    The sample is ``k`` valid pixels spread over the map (:func:`sample_pixels`), each back-projected to
    ``p_cam = (z (u - cx) / fx, z (v - cy) / fy, z)`` and mapped to the world by ``R p_cam + t``.
    """
    depth_mm = np.asarray(depth_mm)
    if depth_mm.ndim != 2:
        raise ValueError(f"backproject_depth: expected a (H, W) depth map, got shape {depth_mm.shape}")
    rows, cols = np.nonzero(~np.isin(depth_mm, DEPTH_INVALID))
    chosen = sample_pixels(rows, cols, depth_mm.shape[0], depth_mm.shape[1], k)
    v, u = rows[chosen].astype(np.float64), cols[chosen].astype(np.float64)
    z = depth_mm[rows[chosen], cols[chosen]].astype(np.float64) / 1000.0
    fx, fy, cx, cy = (float(a) for a in intrinsics)
    camera = np.stack([z * (u - cx) / fx, z * (v - cy) / fy, z], axis=-1)
    world = rotations.from_wxyz(np.asarray(orientation, np.float64)).apply(camera) + np.asarray(position, np.float64)
    return pad_points(world.reshape(-1, 3), k)


def write_scene_points(data_path: epath.PathLike, points: np.ndarray, colors: np.ndarray | None = None) -> None:
    """Writes the scene cloud ``points`` float64 ``(N, 3)`` metres (and ``colors`` uint8 ``(N, 3)``) as
    ``<data_path>/SCENE_POINTS_FILE`` (call it while the builder's data dir is the one being prepared)."""
    arrays = {"points": np.asarray(points, np.float64).reshape(-1, 3)}
    if colors is not None:
        arrays["colors"] = np.asarray(colors, np.uint8).reshape(-1, 3)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    path = epath.Path(data_path)
    path.mkdir(parents=True, exist_ok=True)
    (path / features_lib.SCENE_POINTS_FILE).write_bytes(buffer.getvalue())


def read_scene_points(data_path: epath.PathLike) -> dict[str, np.ndarray]:
    """The arrays :func:`write_scene_points` wrote under ``data_path`` (``points``, maybe ``colors``).

    Raises:
      FileNotFoundError: the prepared dataset holds no scene cloud (prepared by an older builder version).
    """
    path = epath.Path(data_path) / features_lib.SCENE_POINTS_FILE
    if not path.exists():
        raise FileNotFoundError(f"{os.fspath(path)}: no scene point cloud (prepared by a builder version without one?)")
    with np.load(io.BytesIO(path.read_bytes())) as data:
        return {name: data[name] for name in data.files}


def require_points(info, purpose: str) -> None:
    """Refuses a prepared dataset without 3D points (``info.metadata["points"] == NO_POINTS``) for ``purpose``.

    Args:
      info: the prepared builder's ``tfds.core.DatasetInfo``.
      purpose: what needs the points, for the message (``"config.loss = 'reprojection'"``).

    Raises:
      ValueError: naming the dataset, its metadata, what to add (``metadata["points_missing"]``, the
        builder's words) and how to rebuild.
    """
    metadata = info.metadata or {}
    if metadata.get("points") != NO_POINTS:
        return
    name = f"{info.name}/{info.config_name}" if info.config_name else info.name
    missing = metadata.get("points_missing", "the builder found no source of 3D points: give it one")
    raise ValueError(
        f"{name}: {purpose} needs the scene's 3D points, but its metadata says points {NO_POINTS!r}: {missing}; "
        f"then rebuild the dataset (delete {info.data_dir} and prepare it again)."
    )


def load_scene_points(builder) -> np.ndarray:
    """The whole cleaned point cloud of a prepared builder's scene: float64 ``(N, 3)``, world metres.

    Read from ``features.SCENE_POINTS_FILE`` next to the prepared data: Cambridge, the cleaned
    ``reconstruction.nvm`` points (their colours: :func:`read_scene_points`); 7-Scenes and the synthetic
    scenes, the union of the frames' stored samples; colmap_scene, the model's points.

    Raises:
      ValueError: the dataset has no 3D points (:func:`require_points`).
      FileNotFoundError: the dataset was prepared by a builder version that stored no cloud.
    """
    require_points(builder.info, "the scene's point cloud")
    return np.asarray(read_scene_points(builder.data_path)["points"], np.float64)
