"""Raw poses on the host: Cambridge label files read directly, and the mean-pose baseline.

``read_cambridge_labels`` lets analyses run on the official labels without building the TFDS dataset
(prepared datasets are read through ``datasets.frames.load_poses``).
"""

from __future__ import annotations

import os

import numpy as np

from datasets import labels, rotations
from datasets.cambridge_landmarks import cambridge_landmarks_dataset_builder as cambridge


def read_cambridge_labels(path: str) -> dict[str, np.ndarray]:
    """Reads a Cambridge Landmarks ``dataset_{train,test}.txt`` with the builders' parser and cleaning.

    Returns ``position`` (N, 3) camera centres (world, metres), ``orientation`` (N, 4) unit camera-to-world
    quaternions ``w x y z`` (the conjugate of the file's world-to-camera WPQR) and ``image_path`` (N,).
    Poses the builder would drop (non-finite, farther than its ``max_abs_position``) are dropped and logged.

    Raises:
      ValueError: from the parser, naming the file and line of a malformed row.
    """
    with open(path) as f:
        text = f.read()
    drops = labels.DropLog()
    records = labels.parse_cambridge_labels(
        text,
        file=os.fspath(path),
        drops=drops,
        max_abs_position=cambridge.CambridgeConfig.max_abs_position,
        unit_tolerance=cambridge.CambridgeConfig.unit_tolerance,
    )
    return {
        "position": np.asarray([r.position for r in records], np.float64).reshape(-1, 3),
        "orientation": np.asarray([r.orientation for r in records], np.float64).reshape(-1, 4),
        "image_path": np.asarray([r.image_path for r in records], dtype=object),
    }


def mean_pose(position: np.ndarray, orientation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mean-pose baseline's constant prediction from training poses ``(N, 3)`` m, ``(N, 4)`` wxyz.

    Position: the arithmetic mean ``(3,)``. Rotation: the chordal L2 mean of the rotations (scipy's
    ``Rotation.mean``: the eigenvector of ``sum q q^T`` with the largest eigenvalue, sign-invariant,
    Markley et al. 2007), as ``(w, x, y, z)`` with ``w >= 0``.
    """
    mean_rotation = rotations.from_wxyz(np.asarray(orientation, np.float64).reshape(-1, 4)).mean()
    return np.asarray(position, np.float64).mean(axis=0), rotations.to_wxyz(mean_rotation)
