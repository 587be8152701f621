"""An independent reference for motor labels: ``M = T_t R`` multiplied out by the ``clifford`` package."""

from __future__ import annotations

import clifford
import numpy as np

_LAYOUT, _BLADES = clifford.Cl(4)
_MOTOR_INDICES = [0, 5, 6, 7, 8, 9, 10, 15]  # [1, e12, e13, e14, e23, e24, e34, e1234] in clifford's order


def motor(position, quaternion, lam: float) -> np.ndarray:
    """Motor coefficients ``(8,)`` of one camera-to-world pose: ``T_t = (lam + t e4)/sqrt(lam^2 + |t|^2)``,
    rotor ``w - x e23 + y e13 - z e12`` of the unit quaternion ``(w, x, y, z)``."""
    e = [_BLADES[f"e{i}"] for i in range(1, 5)]
    t = np.asarray(position, np.float64)
    w, x, y, z = np.asarray(quaternion, np.float64) / np.linalg.norm(quaternion)
    rotor = w - x * (e[1] * e[2]) + y * (e[0] * e[2]) - z * (e[0] * e[1])
    translator = (lam + t[0] * (e[0] * e[3]) + t[1] * (e[1] * e[3]) + t[2] * (e[2] * e[3])) / np.sqrt(
        lam**2 + t @ t)
    return np.asarray((translator * rotor).value)[_MOTOR_INDICES]
