"""What a synthetic scene is made of, as arrays the renderer takes: boxes, per-face materials, lighting.

A scene (:class:`SceneArrays`) is an *enclosure* box seen from the inside (the room's floor, walls and
ceiling; or, for the courtyard, the ground plane plus a far-away sky) and ``N`` solid boxes seen from the
outside (buildings, furniture). Every face carries one row of the material table (``MATERIAL_SIZE``
float32 columns, laid out below and written by :meth:`Material.to_array`): a base colour with linear
colour ramps, a window-grid or checker pattern with a per-cell tone, a horizontal band and two emblems
(disc, diamond, square or ring). Lengths are metres in the face's ``(u, v)`` coordinates, colours linear
rgb in [0, 1].

Face ids: ``6 * k + 2 * axis + side`` for ``k = 0`` the enclosure and ``k = 1..N`` the boxes; ``side`` 0
is the face at the box's low coordinate on ``axis``, 1 the face at its high coordinate. Face coordinates
``(u, v)`` are metres from the face's low corner along the two other axes: axis x -> (y, z), axis y ->
(x, z), axis z -> (x, y).
"""

from __future__ import annotations

import dataclasses

import numpy as np

# Material row layout (indices into the last axis of the material table).
BASE, PATTERN, BAND = slice(0, 3), slice(3, 6), slice(6, 9)
KIND, PERIOD, FILL, OFFSET, BAND_V, TONE = 9, slice(10, 12), slice(12, 14), slice(14, 16), slice(16, 18), 18
RAMP_U, RAMP_V, RAMP_LEN, SKY = slice(19, 22), slice(22, 25), 25, 26
EMBLEM0, EMBLEM_SIZE = 27, 7  # kind, cu, cv, radius, r, g, b
MATERIAL_SIZE = EMBLEM0 + 2 * EMBLEM_SIZE

PATTERN_NONE, PATTERN_GRID, PATTERN_CHECKER = 0, 1, 2
EMBLEM_NONE, EMBLEM_DISC, EMBLEM_DIAMOND, EMBLEM_SQUARE, EMBLEM_RING = 0, 1, 2, 3, 4


@dataclasses.dataclass(frozen=True)
class Emblem:
    """A flat landmark painted on a face: ``kind`` (EMBLEM_*), centre ``(u, v)`` (m), radius (m), rgb in [0, 1]."""

    kind: int
    center: tuple[float, float]
    radius: float
    color: tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class Material:
    """Procedural texture of one face; lengths in metres in the face's ``(u, v)`` coordinates, colours rgb in [0, 1].

    Attributes:
      base: base colour.
      pattern: colour of the pattern cells (windows, tiles).
      kind: PATTERN_NONE, PATTERN_GRID (rectangular cells of ``fill`` fraction of each ``period``,
        centred in the cell; ``fill = 1`` on an axis gives stripes) or PATTERN_CHECKER (the XOR of the
        two pulse trains: a checkerboard of ``period`` squares for ``fill = (0.5, 0.5)``, the default).
      period, fill, offset: per-axis ``(u, v)`` cell size (m), filled fraction, pattern origin (m).
      tone: per-cell brightness variation of the pattern colour, 0 (none) to 1.
      band, band_v: colour and ``(v0, v1)`` extent (m) of a full-width horizontal band (none if v0 >= v1).
      ramp_u, ramp_v, ramp_len: colour added (to base and pattern) at ``ramp_len`` metres right of / above
        the face centre (linear, clamped to +-1), which gives large faces a position-dependent colour.
      sky: 1.0 to draw the sky instead of the face (courtyard enclosure walls and top).
      emblems: up to two ``Emblem`` drawn on top.
    """

    base: tuple[float, float, float]
    pattern: tuple[float, float, float] = (0.0, 0.0, 0.0)
    kind: int = PATTERN_NONE
    period: tuple[float, float] = (1.0, 1.0)
    fill: tuple[float, float] = (1.0, 1.0)
    offset: tuple[float, float] = (0.0, 0.0)
    tone: float = 0.0
    band: tuple[float, float, float] = (0.0, 0.0, 0.0)
    band_v: tuple[float, float] = (0.0, 0.0)
    ramp_u: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ramp_v: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ramp_len: float = 1.0
    sky: float = 0.0
    emblems: tuple[Emblem, ...] = ()

    def to_array(self) -> np.ndarray:
        """The (MATERIAL_SIZE,) float32 row of the material table."""
        if len(self.emblems) > 2:
            raise ValueError(f"Material: at most 2 emblems per face, got {len(self.emblems)}")
        row = [*self.base, *self.pattern, *self.band, self.kind, *self.period, *self.fill, *self.offset, *self.band_v,
               self.tone, *self.ramp_u, *self.ramp_v, self.ramp_len, self.sky]
        for i in range(2):
            if i < len(self.emblems):
                e = self.emblems[i]
                row += [e.kind, *e.center, e.radius, *e.color]
            else:
                row += [EMBLEM_NONE, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        out = np.asarray(row, np.float32)
        assert out.shape == (MATERIAL_SIZE,), out.shape
        return out


@dataclasses.dataclass(frozen=True)
class Lighting:
    """Global shading: directional light ``light_dir`` (world, towards the light), ambient and diffuse
    weights, sky colours (courtyard), fog distance (m, ``inf`` for none), a sun direction for the sky's glow
    and cloud blobs (unit directions (K, 3), angular sizes (K,) in radians, opacities (K,)).
    ``contact_shadow`` darkens vertical faces over their lowest ``contact_height`` metres."""

    light_dir: tuple[float, float, float]
    ambient: float
    diffuse: float
    sky_horizon: tuple[float, float, float] = (0.8, 0.85, 0.9)
    sky_zenith: tuple[float, float, float] = (0.3, 0.5, 0.85)
    fog_distance: float = float("inf")
    sun_dir: tuple[float, float, float] = (0.0, 0.0, 1.0)
    clouds: tuple[tuple[float, float, float, float, float], ...] = ()  # (dx, dy, dz, size, opacity)
    contact_shadow: float = 0.0
    contact_height: float = 1.0


@dataclasses.dataclass(frozen=True)
class SceneArrays:
    """Renderable scene: enclosure ``(2, 3)`` [lo, hi], boxes ``(N, 2, 3)`` [lo, hi] (m, world),
    materials ``(6 * (N + 1), MATERIAL_SIZE)`` float32 indexed by face id, and the lighting."""

    enclosure: np.ndarray
    boxes: np.ndarray
    materials: np.ndarray
    lighting: Lighting

    def __post_init__(self):
        n = self.boxes.shape[0]
        if self.enclosure.shape != (2, 3) or self.boxes.shape != (n, 2, 3):
            raise ValueError(f"SceneArrays: enclosure must be (2, 3), boxes (N, 2, 3); got {self.enclosure.shape}, {self.boxes.shape}")
        if self.materials.shape != (6 * (n + 1), MATERIAL_SIZE):
            raise ValueError(f"SceneArrays: materials must be ({6 * (n + 1)}, {MATERIAL_SIZE}), got {self.materials.shape}")
        if np.any(self.boxes[:, 0] >= self.boxes[:, 1]) or np.any(self.enclosure[0] >= self.enclosure[1]):
            raise ValueError("SceneArrays: every box needs lo < hi on all axes")
