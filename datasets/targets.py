"""What the network regresses: positions in a normalised frame, and their motor labels for a given lam.

The datasets store raw camera-to-world poses (metres); a run encodes them as ``(t - mean) / scale``
(:class:`PositionNormalization`, statistics of its training frames, ``config.position_normalization``)
and builds the motor ``M = T_t R`` of the encoded position with ``config.lam`` (:func:`motor_labels`).
Everything here runs in the main process; grain workers only look the rows up.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any, Mapping

import numpy as np

NORMALIZATION_MODES = ("none", "center", "center_scale")


@dataclasses.dataclass(frozen=True)
class PositionNormalization:
    """Affine map of camera centres into the space the network regresses: ``(t - mean) / scale``.

    Attributes:
      mean: float64 ``(3,)``, metres, world frame.
      scale: positive float, metres per unit of the normalised space.
    """

    mean: np.ndarray
    scale: float

    def __post_init__(self):
        mean = np.asarray(self.mean, np.float64).reshape(3)
        if not (np.all(np.isfinite(mean)) and np.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"PositionNormalization: expected finite mean (3,) and scale > 0, got {mean}, {self.scale}")
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "scale", float(self.scale))

    @classmethod
    def identity(cls) -> "PositionNormalization":
        """``mean = 0``, ``scale = 1``."""
        return cls(np.zeros(3), 1.0)

    @classmethod
    def from_positions(cls, positions: np.ndarray, mode: str) -> "PositionNormalization":
        """Statistics of ``positions`` ``(N, 3)`` (metres) for ``mode``.

        ``"none"``: identity. ``"center"``: ``mean`` = centroid, ``scale = 1``. ``"center_scale"``: centroid
        and ``scale`` = RMS distance to it, so normalised positions have unit RMS norm.
        """
        if mode not in NORMALIZATION_MODES:
            raise ValueError(f"config.position_normalization: expected one of {NORMALIZATION_MODES}, got {mode!r}")
        positions = np.asarray(positions, np.float64).reshape(-1, 3)
        if mode == "none":
            return cls.identity()
        if len(positions) == 0:
            raise ValueError(f"position normalisation {mode!r} needs at least one training position, got none")
        mean = positions.mean(axis=0)
        if mode == "center":
            return cls(mean, 1.0)
        rms = float(np.sqrt(np.mean(np.sum((positions - mean) ** 2, axis=-1))))
        return cls(mean, rms if rms > 0 else 1.0)

    def encode(self, position):
        """World position(s) ``(..., 3)`` in metres -> normalised; works on NumPy and JAX arrays."""
        return (position - self.mean.astype(getattr(position, "dtype", np.float64))) / self.scale

    def decode(self, position):
        """Normalised position(s) ``(..., 3)`` -> world frame, metres; works on NumPy and JAX arrays."""
        return position * self.scale + self.mean.astype(getattr(position, "dtype", np.float64))

    def to_dict(self) -> dict:
        """JSON-serialisable ``{"mean": [x, y, z], "scale": s}``."""
        return {"mean": [float(v) for v in self.mean], "scale": float(self.scale)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | str) -> "PositionNormalization":
        """Inverse of :meth:`to_dict` (also accepts the JSON string)."""
        if isinstance(data, str):
            data = json.loads(data)
        return cls(np.asarray(data["mean"], np.float64), float(data["scale"]))

    def matches(self, other: "PositionNormalization") -> bool:
        """The same map up to float round-off (``allclose`` means, ``isclose`` scales)."""
        return bool(np.allclose(self.mean, other.mean) and np.isclose(self.scale, other.scale))


class FrameLabels(dict):
    """``{name: per-row array}`` (what :func:`motor_labels` returns), plus the ``normalization`` they were
    made with, so that a frame reader can put the frames' 3D points in the same space (:func:`encode_points`)."""

    def __init__(self, arrays: Mapping[str, np.ndarray], normalization: PositionNormalization):
        super().__init__(arrays)
        self.normalization = normalization


def encode_points(points: np.ndarray, normalization: PositionNormalization) -> np.ndarray:
    """World points ``(..., 3)`` metres -> float32 in the target space, ``(p - mean) / scale``: the map of the
    camera centres, under which pinhole projections are unchanged (a uniform scale and shift of both)."""
    return normalization.encode(np.asarray(points, np.float64)).astype(np.float32)


def motor_labels(position: np.ndarray, orientation: np.ndarray, lam: float,
                 normalization: PositionNormalization) -> FrameLabels:
    """Per-frame labels, all float32: ``motor`` (N, 8), ``target_position`` (N, 3), ``position`` (N, 3),
    ``orientation`` (N, 4); a :class:`FrameLabels` carrying ``normalization``.

    ``position`` (N, 3) metres and ``orientation`` (N, 4) ``(w, x, y, z)`` are raw camera-to-world poses;
    ``target_position = normalization.encode(position)`` and
    ``motor = cga.motor_from_pose(target_position, orientation, lam).coeffs``, computed once, vectorised.
    """
    import cga  # here, not at the top: grain workers unpickle the streams and never need JAX

    target = normalization.encode(np.asarray(position, np.float64)).astype(np.float32)
    orientation = np.asarray(orientation).astype(np.float32)
    if len(target):
        motor = np.asarray(cga.motor_from_pose(target, orientation, float(lam)).coeffs, np.float32)
    else:
        motor = np.zeros((0, 8), np.float32)
    if not np.all(np.isfinite(motor)):
        raise ValueError(f"non-finite motor labels for lam={lam} (lam must be > 0)")
    return FrameLabels({
        "motor": motor,
        "target_position": target,
        "position": np.asarray(position).astype(np.float32),
        "orientation": orientation,
    }, normalization)
