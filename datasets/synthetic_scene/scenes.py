"""The two procedural scenes, ``courtyard`` and ``room``, as axis-aligned boxes with procedural textures.

World frame: right-handed, metres, ``z`` up, ground/floor at ``z = 0``; for the courtyard ``+x`` is
"east" and ``+y`` "north". Every facade or wall has its own colour, pattern and emblems (discs, rings,
diamonds, squares of distinct colours), the ground and floor carry large colour ramps, and landmarks
(a tower, a monument, trees, a kiosk; furniture in the room) sit asymmetrically, so no two viewpoints on
the trajectories see the same picture.

``emblem_landmarks(scene)`` lists the emblem centres as known 3D points (for projection checks).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from datasets.synthetic_scene.materials import (
    EMBLEM0,
    EMBLEM_DIAMOND,
    EMBLEM_DISC,
    EMBLEM_NONE,
    EMBLEM_RING,
    EMBLEM_SIZE,
    EMBLEM_SQUARE,
    PATTERN_CHECKER,
    PATTERN_GRID,
    Emblem,
    Lighting,
    Material,
    SceneArrays,
)

FACES = {"-x": 0, "+x": 1, "-y": 2, "+y": 3, "-z": 4, "+z": 5}


@dataclasses.dataclass(frozen=True)
class Landmark:
    """A known 3D point: an emblem centre ``point`` (3,) (world, m) on face ``face`` with rgb ``color``."""

    name: str
    point: tuple[float, float, float]
    face: int
    color: tuple[float, float, float]


class _SceneBuilder:
    """Accumulates boxes and per-face materials. Emblem centres, pattern offsets and ramps are given in
    world coordinates along the face's (u, v) axes and converted to face coordinates here."""

    def __init__(self, enclosure_lo, enclosure_hi, default: Material, faces: dict[str, Material] | None = None):
        self.enclosure = np.asarray([enclosure_lo, enclosure_hi], np.float32)
        self.boxes: list[np.ndarray] = []
        self.materials: list[np.ndarray] = self._face_rows(self.enclosure, default, faces or {})

    @staticmethod
    def _face_rows(box, default, faces):
        for key in faces:
            if key not in FACES:
                raise ValueError(f"_SceneBuilder: unknown face {key!r}, expected one of {list(FACES)}")
        rows = []
        for axis in range(3):
            uv = [a for a in range(3) if a != axis]
            for side, sign in enumerate("-+"):
                mat = faces.get(sign + "xyz"[axis], default)
                lo_u, lo_v = float(box[0, uv[0]]), float(box[0, uv[1]])
                mat = dataclasses.replace(
                    mat,
                    offset=(mat.offset[0] - lo_u, mat.offset[1] - lo_v),
                    band_v=(mat.band_v[0] - lo_v, mat.band_v[1] - lo_v) if mat.band_v[0] < mat.band_v[1] else mat.band_v,
                    emblems=tuple(dataclasses.replace(e, center=(e.center[0] - lo_u, e.center[1] - lo_v)) for e in mat.emblems),
                )
                rows.append(mat.to_array())
        return rows

    def box(self, lo, hi, default: Material, **faces: Material):
        """Adds a solid box; ``faces`` maps names like ``mx``/``px``/``my``/``py``/``mz``/``pz`` to materials."""
        names = {k.replace("m", "-", 1).replace("p", "+", 1): v for k, v in faces.items()}
        b = np.asarray([lo, hi], np.float32)
        self.boxes.append(b)
        self.materials.extend(self._face_rows(b, default, names))

    def build(self, lighting: Lighting) -> SceneArrays:
        return SceneArrays(
            enclosure=self.enclosure,
            boxes=np.asarray(self.boxes, np.float32).reshape(-1, 2, 3),
            materials=np.asarray(self.materials, np.float32),
            lighting=lighting,
        )


def _dim(c, f=0.75):
    return tuple(float(x) * f for x in c)


def _facade(base, windows, period, fill, *, tone=0.3, band=None, band_v=(0.0, 0.0), emblems=(), offset=(0.0, 0.0),
            kind=PATTERN_GRID, ramp=(0.0, 0.0, 0.0), ramp_len=10.0):
    """A facade material; ``ramp`` is the colour shift from the facade's centre to ``ramp_len`` m along it
    (opposite at the other end), so each end of a long facade looks different."""
    return Material(base=base, pattern=windows, kind=kind, period=period, fill=fill, offset=offset, tone=tone,
                    ramp_u=ramp, ramp_len=ramp_len,
                    band=band or base, band_v=band_v, emblems=tuple(emblems))


def courtyard() -> SceneArrays:
    """An open square (40 x 30 m between facades at x = +-20 m, y = +-15 m) ringed by nine distinct
    buildings, a street opening to the south with a far block, a tower beyond the west range, a central
    monument, three trees and a kiosk. Ground: paving tiles with east-west and north-south colour ramps."""
    sky = Material(base=(0.0, 0.0, 0.0), sky=1.0)
    ground = Material(
        base=(0.36, 0.35, 0.33), pattern=(0.66, 0.63, 0.58), kind=PATTERN_GRID, period=(1.5, 1.5), fill=(0.93, 0.93),
        tone=0.18, ramp_u=(0.15, -0.02, -0.12), ramp_v=(-0.10, 0.02, 0.14), ramp_len=14.0,
        emblems=(Emblem(EMBLEM_RING, (0.0, 0.0), 6.0, (0.55, 0.22, 0.18)),
                 Emblem(EMBLEM_DIAMOND, (-11.0, -8.5), 2.5, (0.20, 0.35, 0.70))),
    )
    s = _SceneBuilder((-400.0, -400.0, 0.0), (400.0, 400.0, 300.0), sky, {"-z": ground})
    roof = Material(base=(0.30, 0.28, 0.27))

    # North range (facades face -y).
    ochre = (0.82, 0.62, 0.33)
    s.box((-24, 15, 0), (-6, 27, 11), _facade(_dim(ochre), (0.2, 0.2, 0.25), (2.0, 3.0), (0.45, 0.5)), pz=roof,
          my=_facade(ochre, (0.93, 0.93, 0.88), (2.0, 3.0), (0.45, 0.5), ramp=(0.0, 0.10, 0.12), band=(0.55, 0.35, 0.2), band_v=(3.2, 3.7),
                     emblems=[Emblem(EMBLEM_DISC, (-14.0, 8.2), 1.3, (0.10, 0.25, 0.80))]))
    stone = (0.86, 0.83, 0.74)
    s.box((-6, 16.5, 0), (7, 35, 20), _facade(_dim(stone), (0.3, 0.3, 0.4), (2.6, 20.0), (0.4, 0.6)), pz=roof,
          my=_facade(stone, (0.20, 0.28, 0.45), (2.6, 20.0), (0.4, 0.55), offset=(0.0, 1.0), tone=0.0, ramp=(-0.10, 0.0, 0.10),
                     emblems=[Emblem(EMBLEM_RING, (0.5, 15.5), 3.0, (0.80, 0.10, 0.12)),
                              Emblem(EMBLEM_SQUARE, (0.5, 1.8), 1.4, (0.35, 0.20, 0.10))]))
    brick = (0.62, 0.24, 0.18)
    s.box((7, 15, 0), (24, 27, 8), _facade(_dim(brick), (0.2, 0.2, 0.2), (1.6, 2.6), (0.5, 0.5)), pz=roof,
          my=_facade(brick, (0.85, 0.85, 0.80), (1.6, 2.6), (0.5, 0.5), ramp=(0.12, 0.10, 0.0), band=(0.9, 0.9, 0.85), band_v=(5.4, 5.8),
                     emblems=[Emblem(EMBLEM_DIAMOND, (15.0, 3.4), 1.6, (0.95, 0.80, 0.10))]))
    # East range (facades face -x).
    teal = (0.22, 0.55, 0.52)
    s.box((20, -25, 0), (32, 1, 13), _facade(_dim(teal), (0.7, 0.85, 0.8), (3.0, 2.2), (1.0, 0.35)), pz=roof,
          mx=_facade(teal, (0.72, 0.88, 0.84), (3.0, 2.2), (1.0, 0.35), kind=PATTERN_GRID, tone=0.0, ramp=(0.10, -0.08, 0.06),
                     emblems=[Emblem(EMBLEM_SQUARE, (-14.0, 6.0), 1.5, (0.97, 0.97, 0.95)),
                              Emblem(EMBLEM_DISC, (-5.0, 9.0), 1.4, (0.95, 0.45, 0.05))]))
    lavender = (0.56, 0.45, 0.72)
    s.box((21.5, 1, 0), (32, 27, 7), _facade(_dim(lavender), (0.25, 0.2, 0.3), (2.3, 7.0), (0.6, 0.45)), pz=roof,
          mx=_facade(lavender, (0.18, 0.14, 0.22), (2.3, 7.0), (0.6, 0.45), offset=(0.0, -1.6), tone=0.1, ramp=(-0.08, 0.10, -0.06),
                     band=(0.92, 0.9, 0.95), band_v=(4.6, 5.0),
                     emblems=[Emblem(EMBLEM_DIAMOND, (8.0, 5.9), 0.9, (0.10, 0.70, 0.25))]))
    # South range (facades face +y), with a street opening for x in [-3, 2].
    blue = (0.36, 0.46, 0.68)
    s.box((-24, -27, 0), (-3, -15, 10), _facade(_dim(blue), (0.9, 0.9, 0.92), (2.2, 2.8), (0.5, 0.55)), pz=roof,
          py=_facade(blue, (0.92, 0.92, 0.95), (2.2, 2.8), (0.5, 0.55), ramp=(0.12, 0.05, -0.10),
                     emblems=[Emblem(EMBLEM_DISC, (-10.0, 7.0), 1.5, (0.98, 0.88, 0.15))]))
    cream = (0.92, 0.82, 0.50)
    s.box((2, -27, 0), (24, -15.5, 14), _facade(_dim(cream), (0.3, 0.25, 0.2), (1.8, 3.5), (0.35, 0.6)), pz=roof,
          py=_facade(cream, (0.25, 0.22, 0.20), (1.8, 3.5), (0.35, 0.6), tone=0.4, ramp=(-0.10, -0.06, 0.10), band=(0.55, 0.45, 0.3), band_v=(0.0, 1.2),
                     emblems=[Emblem(EMBLEM_RING, (12.0, 9.5), 2.0, (0.85, 0.10, 0.65))]))
    pink = (0.86, 0.55, 0.60)
    s.box((-12, -75, 0), (12, -60, 26), _facade(_dim(pink), (0.9, 0.8, 0.8), (2.0, 3.0), (0.5, 0.5)), pz=roof,
          py=_facade(pink, (0.95, 0.9, 0.9), (2.0, 3.0), (0.5, 0.5), tone=0.1))
    # West range (facades face +x) and a tower beyond it.
    orange = (0.86, 0.46, 0.24)
    s.box((-34, -27, 0), (-20, 27, 9), _facade(_dim(orange), (0.9, 0.9, 0.85), (2.4, 3.0), (0.4, 0.5)), pz=roof,
          px=_facade(orange, (0.95, 0.93, 0.88), (2.4, 3.0), (0.4, 0.5), ramp=(0.0, 0.12, 0.15), ramp_len=15.0, band=(0.97, 0.95, 0.9), band_v=(2.8, 3.3),
                     emblems=[Emblem(EMBLEM_DISC, (-6.0, 6.0), 1.4, (0.05, 0.75, 0.85)),
                              Emblem(EMBLEM_SQUARE, (7.0, 6.0), 1.2, (0.15, 0.20, 0.65))]))
    grey = (0.62, 0.62, 0.60)
    tower = _facade(grey, (0.40, 0.40, 0.42), (1.2, 40.0), (0.5, 1.0), kind=PATTERN_GRID, tone=0.0,
                    band=(0.45, 0.42, 0.38), band_v=(33.0, 34.0),
                    emblems=[Emblem(EMBLEM_DISC, (0.0, 29.0), 1.8, (0.95, 0.78, 0.20))])
    # Each side of the tower has its own clock colour, so the tower does not look the same from every side.
    tower_faces = {}
    for name, axis_coord, color in (("px", 0.0, (0.95, 0.78, 0.20)), ("mx", 0.0, (0.95, 0.95, 0.95)),
                                    ("py", -39.0, (0.20, 0.45, 0.90)), ("my", -39.0, (0.85, 0.20, 0.20))):
        tower_faces[name] = dataclasses.replace(tower, emblems=(Emblem(EMBLEM_DISC, (axis_coord, 29.0), 1.8, color),))
    s.box((-42, -3, 0), (-36, 3, 40), tower, pz=roof, px=tower_faces["px"], mx=tower_faces["mx"],
          py=tower_faces["py"], my=tower_faces["my"])

    # Monument at the centre: plinth, column, crown. Each side of the plinth has its own colour.
    s.box((-1.5, -1.5, 0), (1.5, 1.5, 0.9), Material(base=(0.5, 0.5, 0.52)),
          px=Material(base=(0.85, 0.2, 0.2)), mx=Material(base=(0.2, 0.6, 0.25)),
          py=Material(base=(0.2, 0.3, 0.8)), my=Material(base=(0.9, 0.85, 0.2)))
    s.box((-0.5, -0.5, 0.9), (0.5, 0.5, 6.5), _facade((0.82, 0.80, 0.76), (0.55, 0.50, 0.45), (1.0, 1.2), (1.0, 0.2), tone=0.0))
    s.box((-0.9, -0.9, 6.5), (0.9, 0.9, 7.6), Material(base=(0.90, 0.70, 0.20)))
    # Trees (trunk + canopy) near three corners, a kiosk near the north-east.
    bark = Material(base=(0.35, 0.24, 0.15))
    leaves = Material(base=(0.14, 0.40, 0.12), pattern=(0.30, 0.62, 0.20), kind=PATTERN_CHECKER, period=(0.7, 0.7), tone=0.5)
    for cx, cy, h in ((-17.0, 12.0, 5.5), (16.5, -12.0, 6.2), (-16.5, -11.5, 4.8)):
        s.box((cx - 0.25, cy - 0.25, 0), (cx + 0.25, cy + 0.25, h - 2.6), bark)
        s.box((cx - 1.6, cy - 1.6, h - 2.8), (cx + 1.6, cy + 1.6, h), leaves)
    kiosk = _facade((0.80, 0.12, 0.12), (0.97, 0.95, 0.9), (0.5, 3.0), (0.5, 1.0), tone=0.0)
    s.box((10.0, 12.2, 0), (12.5, 14.0, 2.6), kiosk, pz=Material(base=(0.9, 0.9, 0.9)))

    lighting = Lighting(
        light_dir=(-0.45, -0.65, 0.62), ambient=0.55, diffuse=0.52,
        sky_horizon=(0.80, 0.86, 0.93), sky_zenith=(0.28, 0.50, 0.86), fog_distance=450.0,
        sun_dir=(-0.45, -0.65, 0.62),
        clouds=((1.0, 0.3, 0.35, 0.25, 0.8), (0.2, 1.0, 0.45, 0.3, 0.7), (-1.0, 0.4, 0.25, 0.2, 0.8),
                (-0.3, -1.0, 0.3, 0.22, 0.75), (0.7, -0.7, 0.6, 0.35, 0.5), (-0.6, 0.8, 0.9, 0.3, 0.5)),
        contact_shadow=0.35, contact_height=1.5,
    )
    return s.build(lighting)


def room() -> SceneArrays:
    """A 6.4 x 5.6 x 2.7 m living room: four differently painted walls (wallpaper stripes, posters, a window,
    a door, a TV), wooden floor with a rug and colour ramps, bookshelf, sofa, kitchen counter, wardrobe,
    TV cabinet, plant and a central table with objects on it."""
    x0, x1, y0, y1, h = -3.2, 3.2, -2.8, 2.8, 2.7
    floor = Material(base=(0.30, 0.20, 0.12), pattern=(0.62, 0.44, 0.27), kind=PATTERN_GRID, period=(1.3, 0.2),
                     fill=(0.985, 0.9), tone=0.3, offset=(0.0, 0.0), ramp_u=(0.08, 0.0, -0.06), ramp_v=(-0.05, 0.0, 0.06), ramp_len=3.0,
                     emblems=(Emblem(EMBLEM_RING, (0.0, 0.0), 1.7, (0.62, 0.12, 0.20)),
                              Emblem(EMBLEM_DIAMOND, (2.3, 1.0), 0.35, (0.10, 0.50, 0.60))))
    ceiling = Material(base=(0.93, 0.93, 0.90), emblems=(Emblem(EMBLEM_DISC, (0.0, 0.0), 0.35, (1.0, 0.97, 0.80)),))
    wall_w = Material(base=(0.55, 0.70, 0.86), pattern=(0.45, 0.60, 0.80), kind=PATTERN_GRID, period=(0.6, 1.0),
                      fill=(0.2, 1.0), band=(0.95, 0.95, 0.95), band_v=(2.45, 2.6),
                      emblems=(Emblem(EMBLEM_SQUARE, (1.75, 1.45), 0.4, (0.92, 0.70, 0.12)),
                               Emblem(EMBLEM_RING, (-2.35, 1.5), 0.3, (0.50, 0.20, 0.70))))
    wall_e = Material(base=(0.58, 0.74, 0.48), band=(0.35, 0.5, 0.3), band_v=(0.0, 0.12),
                      emblems=(Emblem(EMBLEM_SQUARE, (-0.1, 1.35), 0.48, (0.07, 0.07, 0.09)),
                               Emblem(EMBLEM_RING, (-1.35, 1.6), 0.3, (0.85, 0.15, 0.15))))
    wall_s = Material(base=(0.90, 0.80, 0.46), pattern=(0.84, 0.70, 0.36), kind=PATTERN_GRID, period=(0.32, 1.0), fill=(0.5, 1.0),
                      emblems=(Emblem(EMBLEM_SQUARE, (1.6, 1.5), 0.4, (0.15, 0.30, 0.80)),
                               Emblem(EMBLEM_DISC, (-2.5, 1.7), 0.3, (0.85, 0.10, 0.55))))
    wall_n = Material(base=(0.86, 0.56, 0.46), band=(0.95, 0.92, 0.88), band_v=(0.0, 0.1),
                      emblems=(Emblem(EMBLEM_DIAMOND, (-1.8, 1.6), 0.35, (0.20, 0.65, 0.30)),))
    s = _SceneBuilder((x0, y0, 0.0), (x1, y1, h), wall_w,
                      {"-z": floor, "+z": ceiling, "-x": wall_w, "+x": wall_e, "-y": wall_s, "+y": wall_n})
    wood = Material(base=(0.50, 0.32, 0.18))
    dark = Material(base=(0.18, 0.16, 0.15))
    # Bookshelf on the west wall: rows of books.
    books = Material(base=(0.30, 0.20, 0.12), pattern=(0.75, 0.22, 0.18), kind=PATTERN_GRID, period=(0.11, 0.42),
                     fill=(0.82, 0.8), tone=0.7, offset=(0.0, 0.05))
    s.box((x0, -1.9, 0), (-2.8, 0.7, 2.1), wood, px=books)
    # Sofa on the south wall.
    sofa = Material(base=(0.16, 0.26, 0.55))
    s.box((-1.7, y0, 0), (0.9, -2.0, 0.45), sofa, pz=Material(base=(0.22, 0.34, 0.66)))
    s.box((-1.7, y0, 0.45), (0.9, -2.5, 0.95), sofa)
    s.box((-2.0, y0, 0), (-1.7, -2.0, 0.65), Material(base=(0.13, 0.2, 0.45)))
    s.box((0.9, y0, 0), (1.2, -2.0, 0.65), Material(base=(0.13, 0.2, 0.45)))
    # Kitchen counter and upper cabinets on the north wall (east part), window to the west of it.
    cabinets = Material(base=(0.95, 0.95, 0.93), pattern=(0.82, 0.84, 0.86), kind=PATTERN_GRID, period=(0.6, 0.9), fill=(0.9, 0.8))
    s.box((1.2, 2.2, 0), (x1, y1, 0.9), cabinets, pz=Material(base=(0.25, 0.25, 0.28)))
    s.box((1.2, 2.45, 1.5), (x1, y1, 2.3), cabinets)
    glass = Material(base=(0.97, 0.97, 0.97), pattern=(0.70, 0.86, 1.0), kind=PATTERN_GRID, period=(0.5, 0.65), fill=(0.88, 0.88),
                     offset=(-1.0, 0.9))
    s.box((-1.0, 2.77, 0.9), (1.0, y1, 2.2), glass)
    # Wardrobe (south-east corner), door and TV cabinet on the east wall, plant (north-west corner).
    s.box((2.3, y0, 0), (x1, -1.8, 2.2), Material(base=(0.62, 0.45, 0.30), band=(0.4, 0.28, 0.18), band_v=(1.0, 1.06)))
    door = Material(base=(0.42, 0.26, 0.14))
    s.box((3.16, 1.0, 0), (x1, 1.9, 2.05), door, mx=dataclasses.replace(door, emblems=(Emblem(EMBLEM_DISC, (1.15, 1.0), 0.05, (0.9, 0.8, 0.3)),)))
    s.box((2.8, -0.9, 0), (x1, 0.7, 0.5), dark, mx=Material(base=(0.25, 0.22, 0.20), pattern=(0.12, 0.1, 0.1), kind=PATTERN_GRID,
                                                            period=(0.8, 0.5), fill=(0.92, 0.8)))
    s.box((-3.05, 2.2, 0), (-2.6, 2.65, 0.42), Material(base=(0.75, 0.38, 0.22)))
    s.box((-3.15, 2.1, 0.42), (-2.5, 2.75, 1.5), Material(base=(0.12, 0.40, 0.14), pattern=(0.25, 0.6, 0.2), kind=PATTERN_CHECKER,
                                                         period=(0.18, 0.18), tone=0.4))
    # Central table with a vase and a stack of books.
    s.box((-0.6, -0.4, 0), (0.6, 0.4, 0.75), wood, pz=Material(base=(0.72, 0.52, 0.32)))
    s.box((-0.35, -0.1, 0.75), (-0.15, 0.1, 1.1), Material(base=(0.95, 0.45, 0.05)))
    s.box((0.15, -0.2, 0.75), (0.45, 0.05, 0.85), Material(base=(0.1, 0.55, 0.45)))

    lighting = Lighting(light_dir=(0.3, 0.8, 0.5), ambient=0.62, diffuse=0.4, contact_shadow=0.25, contact_height=0.5)
    return s.build(lighting)


SCENES = {"courtyard": courtyard, "room": room}


def emblem_landmarks(scene: SceneArrays) -> list[Landmark]:
    """Every emblem centre of ``scene`` that lies on its face's rectangle, as a ``Landmark`` (world point);
    faces resting on the ground (box bottoms) are left out."""
    out = []
    all_boxes = [scene.enclosure] + list(scene.boxes)
    for face in range(scene.materials.shape[0]):
        k, rem = divmod(face, 6)
        axis, side = divmod(rem, 2)
        uv = [a for a in range(3) if a != axis]
        lo, hi = all_boxes[k]
        for e in range(2):
            row = scene.materials[face, EMBLEM0 + e * EMBLEM_SIZE: EMBLEM0 + (e + 1) * EMBLEM_SIZE]
            size = (hi[uv[0]] - lo[uv[0]], hi[uv[1]] - lo[uv[1]])
            on_face = 0.0 <= row[1] <= size[0] and 0.0 <= row[2] <= size[1]
            if row[0] == EMBLEM_NONE or not on_face or (k > 0 and axis == 2 and side == 0):
                continue
            p = np.zeros(3)
            p[axis] = hi[axis] if side == 1 else lo[axis]
            p[uv[0]] = lo[uv[0]] + row[1]
            p[uv[1]] = lo[uv[1]] + row[2]
            out.append(Landmark(name=f"face{face}_emblem{e}", point=tuple(float(x) for x in p), face=face,
                                color=tuple(float(c) for c in row[4:7])))
    return out
