"""Host-side rotation conversions (NumPy float64) for the builders, all done by scipy.

Our quaternions are ``(w, x, y, z)``: unit, scalar first, active, so the rotor ``R`` of ``q`` satisfies
``R v R~ == Rotation.from_quat([x, y, z, w]).apply(v)``; they are stored in scipy's canonical sign
(``w >= 0``; where ``w == 0``, the first non-zero of ``x, y, z`` is positive). scipy orders them
``(x, y, z, w)``: :func:`from_wxyz` and :func:`to_wxyz` are the only place that converts between the two
orders. Inputs are one quaternion ``(4,)`` / matrix ``(3, 3)`` or a batch ``(N, 4)`` / ``(N, 3, 3)``
(one batch axis at most: older scipy versions take no more).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def from_wxyz(quaternion: np.ndarray) -> Rotation:
    """The rotation(s) of quaternions ``(w, x, y, z)`` of any non-zero norm (scipy normalises them)."""
    return Rotation.from_quat(np.asarray(quaternion, np.float64)[..., [1, 2, 3, 0]])


def to_wxyz(rotation: Rotation) -> np.ndarray:
    """Float64 unit quaternions ``(w, x, y, z)`` of ``rotation``, in the canonical sign (``w >= 0``)."""
    return rotation.as_quat(canonical=True)[..., [3, 0, 1, 2]]


def quaternion_from_matrix(matrix: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(w, x, y, z)``, ``w >= 0``, of proper rotation matrices (active: ``v' = M v``)."""
    return to_wxyz(Rotation.from_matrix(np.asarray(matrix, np.float64)))

