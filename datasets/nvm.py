"""VisualSFM ``NVM_V3`` reconstructions (Cambridge Landmarks ``reconstruction.nvm``): parsing and cleaning.

Layout (first model only; what follows it is ignored): line 1 ``NVM_V3`` (optionally followed by
calibration tokens, not used), the camera count ``C``, ``C`` lines
``<image name> <focal px> <qw qx qy qz> <cx cy cz> <radial distortion> 0`` (the quaternion is the
world-to-camera rotation, the centre in world metres), the point count ``P``, ``P`` lines
``X Y Z R G B n (<camera index> <feature index> <x> <y>) x n``. Blank lines are skipped.

Cleaning, the policy of the pose labels (``datasets.labels``): a camera pose goes through
``labels.clean_pose`` (camera-to-world = conjugate quaternion; non-unit quaternions normalised and
counted, non-finite or far cameras dropped with their observations); a point with a non-finite coordinate
or ``||X||_2 > max_abs_position`` is dropped, logged (the first few with their line) and counted. A line
that cannot be parsed raises ``ValueError`` naming the file, the line and the expected format.

Image names: the nvm writes ``seq1/frame00001.jpg`` where the release ships ``seq1/frame00001.png``;
:func:`image_key` (path without extension, ``/`` separators) matches the two.
"""

from __future__ import annotations

import dataclasses
import logging
import posixpath

import numpy as np

from datasets import labels as labels_lib

log = logging.getLogger(__name__)

CAMERA_FORMAT = "<image name> <focal> <qw qx qy qz> <cx cy cz> <radial distortion> 0"
POINT_FORMAT = "X Y Z R G B <n> followed by n x (<camera index> <feature index> <x> <y>)"
_LOGGED_POINT_DROPS = 20  # point drops logged one by one (and kept in the metadata); the rest counted


@dataclasses.dataclass(frozen=True)
class NvmCamera:
    """One camera of the model: ``name`` as written, ``focal`` (px of the full-size image), camera-to-world
    ``position`` float64 (3,) metres and unit ``orientation`` (w, x, y, z) (``w >= 0``), ``line`` in the file."""

    name: str
    focal: float
    position: np.ndarray
    orientation: np.ndarray
    line: int


@dataclasses.dataclass(frozen=True)
class NvmModel:
    """A cleaned reconstruction.

    Attributes:
      cameras: the kept cameras, keyed by their index in the file.
      points: float64 ``(N, 3)`` world metres, the kept points in file order.
      colors: uint8 ``(N, 3)`` RGB of the kept points.
      observed: ``{camera index: int64 (n,) sorted indices into points}`` of the kept points each kept
        camera observes.
      cleaning: ``{"num_points", "num_points_dropped", "points_dropped" (the first few: line, reason),
        "num_cameras", "cameras" (the camera ``labels.DropLog.to_dict()``)}``.
    """

    cameras: dict[int, NvmCamera]
    points: np.ndarray
    colors: np.ndarray
    observed: dict[int, np.ndarray]
    cleaning: dict

    def by_image(self) -> dict[str, tuple[NvmCamera, np.ndarray]]:
        """``{image_key(name): (camera, observed point indices)}`` of the kept cameras.

        Raises:
          ValueError: two cameras name the same image.
        """
        out = {}
        for index, camera in self.cameras.items():
            key = image_key(camera.name)
            if key in out:
                raise ValueError(f"nvm line {camera.line}: image {camera.name!r} has two cameras")
            out[key] = (camera, self.observed.get(index, np.zeros(0, np.int64)))
        return out


def image_key(name: str) -> str:
    """``"seq1\\frame00001.jpg" -> "seq1/frame00001"``: an image path without extension, ``/`` separators."""
    return posixpath.splitext(name.strip().replace("\\", "/"))[0]


class _Lines:
    """The non-blank lines of a file with their 1-based numbers."""

    def __init__(self, text: str, file: str):
        self.items = [(n, line.split()) for n, line in enumerate(text.splitlines(), 1) if line.strip()]
        self.file = file
        self.pos = 0

    def next(self, what: str) -> tuple[int, list[str]]:
        if self.pos >= len(self.items):
            raise ValueError(f"{self.file}: ended before {what}")
        self.pos += 1
        return self.items[self.pos - 1]

    def count(self, what: str) -> int:
        line, tokens = self.next(what)
        if len(tokens) != 1 or not tokens[0].isdigit():
            raise ValueError(f"{self.file} line {line}: expected {what} (one integer >= 0), got {' '.join(tokens)!r}")
        return int(tokens[0])


def _floats(tokens: list[str], where: str, expected: str) -> np.ndarray:
    try:
        return np.array([float(t) for t in tokens], np.float64)
    except ValueError:
        raise ValueError(f"{where}: cannot parse numbers {tokens!r}; expected {expected}") from None


def _read_camera(lines: _Lines, what: str, drops: labels_lib.DropLog, max_abs_position: float,
                 unit_tolerance: float) -> NvmCamera | None:
    """The next camera line, cleaned (``labels.clean_pose`` on the conjugate of its world-to-camera
    quaternion), or ``None`` after recording its drop (also for a focal length that is not positive).

    Raises:
      ValueError: the line is not a camera line (:data:`CAMERA_FORMAT`).
    """
    line, tokens = lines.next(what)
    where = f"{lines.file} line {line}"
    if len(tokens) < 10:
        raise ValueError(f"{where}: expected a camera line '{CAMERA_FORMAT}', got {' '.join(tokens)!r}")
    values = _floats(tokens[1:10], where, CAMERA_FORMAT)
    cleaned = labels_lib.clean_pose(
        values[5:8], labels_lib.conjugate(values[1:5]), file=lines.file, line=line, image_path=tokens[0],
        drops=drops, max_abs_position=max_abs_position, unit_tolerance=unit_tolerance,
    )
    if cleaned is not None and not (np.isfinite(values[0]) and values[0] > 0):
        drops.drop(lines.file, line, tokens[0], f"focal length {values[0]} is not a positive number")
        return None
    return None if cleaned is None else NvmCamera(tokens[0], float(values[0]), cleaned[0], cleaned[1], line)


def _read_point(lines: _Lines, what: str, num_cameras: int) -> tuple[int, np.ndarray, np.ndarray, set[int]]:
    """``(line, xyz float64 (3,), rgb float64 (3,), indices of the cameras that measure it)`` of the next
    point line.

    Raises:
      ValueError: the line is not a point line (:data:`POINT_FORMAT`) or names a camera that is not there.
    """
    line, tokens = lines.next(what)
    where = f"{lines.file} line {line}"
    if len(tokens) < 7 or not tokens[6].isdigit() or len(tokens) != 7 + 4 * int(tokens[6]):
        raise ValueError(f"{where}: expected a point line '{POINT_FORMAT}', got {len(tokens)} fields")
    xyz = _floats(tokens[:3], where, POINT_FORMAT)
    rgb = _floats(tokens[3:6], where, POINT_FORMAT)
    measurement_cameras = tokens[7::4]
    if not all(c.isdigit() and int(c) < num_cameras for c in measurement_cameras):
        raise ValueError(f"{where}: expected camera indices in 0..{num_cameras - 1}, got {measurement_cameras}")
    return line, xyz, rgb, {int(c) for c in measurement_cameras}


def _point_drop_reason(xyz: np.ndarray, max_abs_position: float) -> str | None:
    """Why a point is dropped (a non-finite coordinate, farther than ``max_abs_position`` metres), or None."""
    if not np.all(np.isfinite(xyz)):
        return f"non-finite point {xyz.tolist()}"
    distance = float(np.linalg.norm(xyz))
    return f"|X| = {distance:.6g} m > {max_abs_position:g} m" if distance > max_abs_position else None


def _read_points(lines: _Lines, num_cameras: int, cameras: dict[int, NvmCamera],
                 max_abs_position: float) -> tuple[np.ndarray, np.ndarray, dict[int, np.ndarray], dict]:
    """The point section, cleaned: ``(points float64 (N, 3), colors uint8 (N, 3), {kept camera: sorted
    int64 indices of the kept points it observes}, {"num_points", "num_points_dropped", "points_dropped"})``;
    the first ``_LOGGED_POINT_DROPS`` drops are logged and listed, the rest counted."""
    num_points = lines.count("the point count")
    points, colors, observers = [], [], {index: [] for index in cameras}
    dropped, num_dropped = [], 0
    for index in range(num_points):
        line, xyz, rgb, seen_by = _read_point(lines, f"point {index} of {num_points}", num_cameras)
        reason = _point_drop_reason(xyz, max_abs_position)
        if reason is not None:
            num_dropped += 1
            if len(dropped) < _LOGGED_POINT_DROPS:
                log.warning("Dropping point of %s line %s: %s", lines.file, line, reason)
                dropped.append({"file": lines.file, "line": int(line), "reason": reason})
            continue
        for camera in seen_by & observers.keys():
            observers[camera].append(len(points))
        points.append(xyz)
        colors.append(np.clip(np.nan_to_num(rgb), 0, 255))
    if num_dropped > len(dropped):
        log.warning("%s: %d points dropped in all (the first %d logged)", lines.file, num_dropped, len(dropped))
    return (np.array(points, np.float64).reshape(-1, 3),
            np.array(colors, np.float64).reshape(-1, 3).round().astype(np.uint8),
            {c: np.array(sorted(v), np.int64) for c, v in observers.items()},
            {"num_points": int(num_points), "num_points_dropped": int(num_dropped), "points_dropped": dropped})


def parse_nvm(text: str, *, file: str, max_abs_position: float = 1e4, unit_tolerance: float = 1e-3) -> NvmModel:
    """Parses and cleans the first model of an ``NVM_V3`` file (see the module docstring).

    Args:
      text: the file's content; file: its name in messages.
      max_abs_position: cameras and points farther than this from the origin (metres) are dropped.
      unit_tolerance: camera quaternions with ``| |q| - 1 |`` above this are counted as renormalised.
    """
    lines = _Lines(text, file)
    line, tokens = lines.next("the NVM_V3 header")
    if not tokens[0].startswith("NVM_V3"):
        raise ValueError(f"{file} line {line}: expected the header 'NVM_V3', got {' '.join(tokens)!r}")
    camera_drops = labels_lib.DropLog()
    num_cameras = lines.count("the camera count")
    read = [_read_camera(lines, f"camera {index} of {num_cameras}", camera_drops, max_abs_position, unit_tolerance)
            for index in range(num_cameras)]
    cameras = {index: camera for index, camera in enumerate(read) if camera is not None}
    points, colors, observed, point_cleaning = _read_points(lines, num_cameras, cameras, max_abs_position)
    cleaning = {**point_cleaning, "num_cameras": int(num_cameras), "cameras": camera_drops.to_dict()}
    return NvmModel(cameras=cameras, points=points, colors=colors, observed=observed, cleaning=cleaning)
