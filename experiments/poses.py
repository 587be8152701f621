"""Raw poses on the host: Cambridge label files read directly, and the mean-pose baseline.

``read_cambridge_labels`` lets analyses run on the official labels without building the TFDS dataset
(prepared datasets are read through ``datasets.pipeline.load_poses``).
"""

from __future__ import annotations

import os

import numpy as np

# Cleaning thresholds, as the Cambridge builder uses them (metres; | |q| - 1 |).
MAX_ABS_POSITION_M = 1e4
UNIT_QUATERNION_TOLERANCE = 1e-3


def read_cambridge_labels(path: str) -> dict[str, np.ndarray]:
    """Reads a Cambridge Landmarks ``dataset_{train,test}.txt`` with the builders' parser and cleaning.

    Returns ``position`` (N, 3) camera centres (world, metres), ``orientation`` (N, 4) unit camera-to-world
    quaternions ``w x y z`` (the conjugate of the file's world-to-camera WPQR) and ``image_path`` (N,).
    Poses the builder would drop (non-finite, |t| > ``MAX_ABS_POSITION_M``) are dropped and logged.

    Raises:
      ValueError: from the parser, naming the file and line of a malformed row.
    """
    from datasets import labels

    with open(path) as f:
        text = f.read()
    drops = labels.DropLog()
    records = labels.parse_cambridge_labels(
        text,
        file=os.fspath(path),
        drops=drops,
        max_abs_position=MAX_ABS_POSITION_M,
        unit_tolerance=UNIT_QUATERNION_TOLERANCE,
    )
    return {
        "position": np.asarray([r.position for r in records], np.float64).reshape(-1, 3),
        "orientation": np.asarray([r.orientation for r in records], np.float64).reshape(-1, 4),
        "image_path": np.asarray([r.image_path for r in records], dtype=object),
    }


def mean_pose(position: np.ndarray, orientation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mean-pose baseline's constant prediction from training poses.

    Position: arithmetic mean (3,). Rotation: the chordal L2 mean of unit quaternions, i.e. the
    eigenvector of sum q q^T with the largest eigenvalue (sign-invariant, Markley et al. 2007), returned
    with ``w >= 0``.
    """
    position = np.asarray(position, np.float64)
    q = np.asarray(orientation, np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    _, vecs = np.linalg.eigh(q.T @ q)
    q_mean = vecs[:, -1]
    if q_mean[0] < 0:
        q_mean = -q_mean
    return position.mean(axis=0), q_mean
