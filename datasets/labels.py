"""Parsing and cleaning of the official pose label files (Cambridge Landmarks, 7-Scenes).

Everything here is plain NumPy (rotations through scipy, ``datasets.rotations``) and works on text already
read from disk or from a zip, so the builders and the tests share one implementation and every error can
name the file and line it comes from. No jax or cga: the input pipeline imports this module (for
:func:`natural_key`) in its grain worker processes.

Conventions of the values returned (the same as ``datasets.features.pose_features``):

- ``position``: float64 ``(3,)``, camera centre in world coordinates, metres.
- ``orientation``: float64 ``(4,)``, unit quaternion ``(w, x, y, z)``, scalar first, of the
  camera-to-world rotation, scipy's canonical sign ``w >= 0`` (``q`` and ``-q`` are the same rotation; one
  sign keeps the motor labels continuous).

Cleaning policy: a non-unit quaternion is normalised (and counted); a pose with a non-finite value, a
zero quaternion or ``|position| > max_abs_position`` is dropped, logged with file and line and recorded in
a :class:`DropLog` that the builders store in the dataset metadata. A line that cannot be parsed raises
``ValueError`` naming the file, the line and the expected format. Nothing is dropped silently.
"""

from __future__ import annotations

import dataclasses
import logging
import re

import numpy as np

from datasets import rotations

log = logging.getLogger(__name__)

# The three header lines of every Cambridge Landmarks label file.
CAMBRIDGE_HEADER = ("Visual Landmark Dataset V1", "ImageFile, Camera Position [X Y Z W P Q R]", "")
CAMBRIDGE_LINE_FORMAT = "<dir>/<name><digits>.png X Y Z W P Q R (an image path and 7 numbers)"

_CAMBRIDGE_PATH = re.compile(r"^(?P<sequence>[^/\\\s]+)/(?P<stem>[^/\\\s]*?)(?P<frame>\d+)\.png$")
_SPLIT_LINE = re.compile(r"^sequence(?P<number>\d+)$", re.IGNORECASE)


@dataclasses.dataclass(frozen=True)
class PoseRecord:
    """One labelled frame.

    Attributes:
      image_path: path of the image relative to the scene root, as written in the official files
        (``seq1/frame00001.png``, ``img_east/frame00003.png``, ``seq-01/frame-000000.color.png``).
      sequence: sequence folder name (``seq1``, ``img_east``, ``seq-01``).
      frame: frame number inside the sequence.
      position: float64 ``(3,)`` camera centre, world frame, metres.
      orientation: float64 ``(4,)`` unit quaternion ``(w, x, y, z)``, camera-to-world, ``w >= 0``.
      source: ``"<file>:<line>"`` (or the pose file) the label comes from, for messages.
    """

    image_path: str
    sequence: str
    frame: int
    position: np.ndarray
    orientation: np.ndarray
    source: str


@dataclasses.dataclass
class DropLog:
    """Counts of what cleaning did to one split, JSON-serialisable via :meth:`to_dict`.

    Attributes:
      dropped: one dict per dropped pose: ``file``, ``line`` (0 where a whole file is one pose),
        ``image_path`` and ``reason``.
      renormalised: number of quaternions whose norm differed from 1 by more than the tolerance
        (all quaternions are normalised; this counts the ones for which it mattered).
      max_quaternion_norm_error: largest ``| |q| - 1 |`` seen among kept poses.
    """

    dropped: list[dict] = dataclasses.field(default_factory=list)
    renormalised: int = 0
    max_quaternion_norm_error: float = 0.0

    def drop(self, file: str, line: int, image_path: str, reason: str) -> None:
        """Records (and logs at WARNING) one dropped pose."""
        where = f"{file} line {line}" if line else file
        log.warning("Dropping pose of %s (%s): %s", image_path, where, reason)
        self.dropped.append({"file": file, "line": int(line), "image_path": image_path, "reason": reason})

    def to_dict(self) -> dict:
        """Returns ``{"num_dropped", "dropped", "num_renormalised_quaternions", "max_quaternion_norm_error"}``."""
        return {
            "num_dropped": len(self.dropped),
            "dropped": list(self.dropped),
            "num_renormalised_quaternions": int(self.renormalised),
            "max_quaternion_norm_error": float(self.max_quaternion_norm_error),
        }


def clean_pose(
    position: np.ndarray,
    quaternion: np.ndarray,
    *,
    file: str,
    line: int,
    image_path: str,
    drops: DropLog,
    max_abs_position: float,
    unit_tolerance: float,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Validates one camera-to-world pose; returns it cleaned, or ``None`` after recording a drop.

    Args:
      position: ``(3,)`` camera centre, world frame, metres.
      quaternion: ``(4,)`` ``(w, x, y, z)`` camera-to-world rotation, any non-zero norm.
      file, line, image_path: where the pose comes from (for the log and the metadata).
      drops: the split's :class:`DropLog`, updated in place.
      max_abs_position: poses with ``||position||_2`` above this (metres) are dropped.
      unit_tolerance: ``| |q| - 1 |`` above this counts as a renormalised quaternion.

    Returns:
      ``(position float64 (3,), orientation float64 (4,) unit, canonical sign w >= 0)`` or ``None`` if
      dropped.
    """
    position = np.asarray(position, np.float64)
    quaternion = np.asarray(quaternion, np.float64)
    if not (np.all(np.isfinite(position)) and np.all(np.isfinite(quaternion))):
        drops.drop(file, line, image_path, f"non-finite pose values {position.tolist() + quaternion.tolist()}")
        return None
    distance = float(np.linalg.norm(position))
    if distance > max_abs_position:
        drops.drop(file, line, image_path, f"|position| = {distance:.6g} m > {max_abs_position:g} m")
        return None
    norm = float(np.linalg.norm(quaternion))
    if norm < 1e-12:
        drops.drop(file, line, image_path, "zero quaternion (no rotation can be recovered)")
        return None
    error = abs(norm - 1.0)
    if error > unit_tolerance:
        drops.renormalised += 1
    drops.max_quaternion_norm_error = max(drops.max_quaternion_norm_error, error)
    return position, rotations.to_wxyz(rotations.from_wxyz(quaternion))


def conjugate(quaternion: np.ndarray) -> np.ndarray:
    """Conjugate ``(w, -x, -y, -z)`` of a ``(4,)`` quaternion ``(w, x, y, z)``: the inverse rotation.

    Exact (a sign flip) and defined for any values, so it applies to a file's raw numbers before
    :func:`clean_pose` validates them (scipy's ``Rotation.inv`` would need a valid rotation first).
    """
    return np.asarray(quaternion, np.float64) * np.array([1.0, -1.0, -1.0, -1.0])


def _parse_floats(tokens: list[str], *, where: str, expected: str) -> np.ndarray:
    try:
        return np.array([float(token) for token in tokens], np.float64)
    except ValueError as err:
        raise ValueError(f"{where}: cannot parse numbers {tokens!r} ({err}); expected {expected}") from None


def _check_cambridge_header(lines: list[str], file: str) -> None:
    """Raises ``ValueError`` unless ``lines`` start with the three :data:`CAMBRIDGE_HEADER` lines."""
    if len(lines) < 3 or [line.strip() for line in lines[:3]] != list(CAMBRIDGE_HEADER):
        got = [line.strip() for line in lines[:3]]
        raise ValueError(
            f"{file}: expected the 3 header lines {list(CAMBRIDGE_HEADER)!r} of a Cambridge Landmarks "
            f"label file, got {got!r}"
        )


def _cambridge_line(line: str, where: str) -> tuple[str, re.Match, np.ndarray]:
    """``(image path, its match of the path pattern, float64 (7,) X Y Z W P Q R)`` of one label line.

    Raises:
      ValueError: naming ``where``, when the line is not an image path and 7 numbers.
    """
    tokens = line.split()
    if len(tokens) != 8:
        raise ValueError(f"{where}: expected {CAMBRIDGE_LINE_FORMAT}, got {len(tokens)} fields: {line!r}")
    image_path = tokens[0]
    match = _CAMBRIDGE_PATH.match(image_path)
    if match is None:
        raise ValueError(f"{where}: expected an image path like seq1/frame00001.png, got {image_path!r}")
    return image_path, match, _parse_floats(tokens[1:], where=where, expected=CAMBRIDGE_LINE_FORMAT)


def parse_cambridge_labels(
    text: str,
    *,
    file: str,
    drops: DropLog,
    max_abs_position: float,
    unit_tolerance: float,
) -> list[PoseRecord]:
    """Parses one Cambridge Landmarks ``dataset_{train,test}.txt``.

    The file has three header lines (``Visual Landmark Dataset V1``, ``ImageFile, Camera Position
    [X Y Z W P Q R]``, a blank line), then one line per frame: ``seqN/frameNNNNN.png X Y Z W P Q R``.
    ``X Y Z`` is the camera centre in world coordinates (metres) and ``W P Q R`` the quaternion of the
    world-to-camera rotation; the returned orientation is its conjugate (camera-to-world), normalised.

    Args:
      text: the whole file.
      file: name used in messages (e.g. ``KingsCollege/dataset_train.txt``).
      drops: :class:`DropLog` of the split, updated in place.
      max_abs_position, unit_tolerance: see :func:`clean_pose`.

    Returns:
      The kept frames, in file order.

    Raises:
      ValueError: a malformed header or line (naming file, line and expected format), or a duplicated
        image path.
    """
    lines = text.splitlines()
    _check_cambridge_header(lines, file)
    records = []
    seen: dict[str, int] = {}
    for number, raw in enumerate(lines[3:], start=4):
        line = raw.strip()
        if not line:
            continue
        where = f"{file} line {number}"
        image_path, match, values = _cambridge_line(line, where)
        if image_path in seen:
            raise ValueError(f"{where}: image {image_path!r} is already labelled on line {seen[image_path]}")
        seen[image_path] = number
        cleaned = clean_pose(values[:3], conjugate(values[3:]), file=file, line=number, image_path=image_path,
                             drops=drops, max_abs_position=max_abs_position, unit_tolerance=unit_tolerance)
        if cleaned is not None:
            records.append(PoseRecord(image_path=image_path, sequence=match["sequence"], frame=int(match["frame"]),
                                      position=cleaned[0], orientation=cleaned[1], source=f"{file}:{number}"))
    return records


def parse_split_file(text: str, *, file: str) -> dict[int, int]:
    """Parses a 7-Scenes ``TrainSplit.txt`` / ``TestSplit.txt``: one ``sequenceN`` per line.

    The whole number is read (``sequence12`` is 12; the authors' notebook read only one digit).

    Returns:
      ``{sequence number: line number}`` in file order.

    Raises:
      ValueError: a line that is not ``sequence<N>``, a repeated sequence or an empty file.
    """
    numbers: dict[int, int] = {}
    for line_number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        match = _SPLIT_LINE.match(line)
        if match is None:
            raise ValueError(f"{file} line {line_number}: expected 'sequence<N>' (e.g. sequence12), got {line!r}")
        number = int(match["number"])
        if number in numbers:
            raise ValueError(
                f"{file} line {line_number}: sequence {number} is listed twice (first on line {numbers[number]})"
            )
        numbers[number] = line_number
    if not numbers:
        raise ValueError(f"{file}: expected at least one 'sequence<N>' line, the file is empty")
    return numbers


def _pose_matrix(text: str, file: str) -> np.ndarray:
    """The float64 ``(4, 4)`` matrix of a 7-Scenes pose file (4 lines of 4 numbers, row-major).

    Raises:
      ValueError: not 4 rows of 4 numbers, or a finite matrix whose last row is not ``0 0 0 1``.
    """
    rows = [line.split() for line in text.splitlines() if line.strip()]
    if len(rows) != 4 or any(len(row) != 4 for row in rows):
        shape = [len(row) for row in rows]
        raise ValueError(
            f"{file}: expected a 4x4 camera-to-world matrix (4 lines of 4 numbers), got rows of {shape} numbers"
        )
    matrix = np.stack(
        [_parse_floats(row, where=f"{file} line {i + 1}", expected="4 numbers per line") for i, row in enumerate(rows)]
    )
    if np.all(np.isfinite(matrix)) and not np.allclose(matrix[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise ValueError(f"{file} line 4: expected '0 0 0 1' (a rigid transform), got {matrix[3].tolist()}")
    return matrix


def _nearest_rotation(rotation: np.ndarray, *, file: str, image_path: str, drops: DropLog,
                      orthogonality_tolerance: float) -> np.ndarray | None:
    """Unit quaternion ``(w, x, y, z)`` of the rotation nearest (SVD) a finite ``(3, 3)`` block, or ``None``
    after recording a drop when the block is farther than ``orthogonality_tolerance`` from a rotation."""
    deviation = float(np.max(np.abs(rotation.T @ rotation - np.eye(3))))
    if deviation > orthogonality_tolerance or np.linalg.det(rotation) <= 0:
        drops.drop(file, 0, image_path, f"rotation block is not a rotation (max |R^T R - I| = {deviation:.3g})")
        return None
    u, _, vt = np.linalg.svd(rotation)
    return rotations.quaternion_from_matrix(u @ vt)


def parse_seven_scenes_pose(
    text: str,
    *,
    file: str,
    image_path: str,
    drops: DropLog,
    max_abs_position: float,
    orthogonality_tolerance: float,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Parses one 7-Scenes ``frame-XXXXXX.pose.txt``: a 4x4 camera-to-world matrix, row-major.

    Numbers are whitespace separated and may use exponent notation (``9.9935108e-001``). The rotation
    block is projected onto the nearest rotation (SVD) before conversion, since the files hold
    KinectFusion estimates that are orthonormal only to ~1e-6.

    Args:
      text: file content.
      file: name for messages.
      image_path: the colour image this pose labels (for the drop log).
      drops: :class:`DropLog` of the split, updated in place.
      max_abs_position: see :func:`clean_pose`.
      orthogonality_tolerance: largest ``max |R^T R - I|`` accepted; above it the pose is dropped.

    Returns:
      ``(position (3,) metres, orientation (4,) unit wxyz camera-to-world, w >= 0)`` or ``None`` when
      the pose was dropped (non-finite, far away, not a rotation).

    Raises:
      ValueError: not 4 rows of 4 numbers, or a last row other than ``0 0 0 1``.
    """
    matrix = _pose_matrix(text, file)
    if np.all(np.isfinite(matrix)):
        quaternion = _nearest_rotation(matrix[:3, :3], file=file, image_path=image_path, drops=drops,
                                       orthogonality_tolerance=orthogonality_tolerance)
        if quaternion is None:
            return None
    else:
        quaternion = np.full(4, np.nan)  # clean_pose drops the pose, naming its values
    return clean_pose(matrix[:3, 3], quaternion, file=file, line=0, image_path=image_path, drops=drops,
                      max_abs_position=max_abs_position, unit_tolerance=np.inf)


def natural_key(name: str) -> tuple:
    """Sort key that orders embedded numbers numerically: ``seq2 < seq10``, ``seq-02 < seq-10``."""
    return tuple(int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name))
