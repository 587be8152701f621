"""A small, deterministic JAX ray caster for scenes made of axis-aligned boxes with procedural textures.

A scene (``SceneArrays``) is an *enclosure* box seen from the inside (the room's floor, walls and ceiling;
or, for the courtyard, the ground plane plus a far-away sky) and ``N`` solid boxes seen from the outside
(buildings, furniture). Every face carries one material row (``MATERIAL_SIZE`` floats, see
``Material``): a base colour with linear colour ramps, a filtered window-grid or checker pattern with a
per-cell tone, a horizontal band and two emblems (disc, diamond, square or ring). Patterns are box
filtered over the pixel footprint, so images change smoothly with the pose and do not shimmer.

Frames and units: see ``camera``. One primary ray per pixel through the pixel centre; no shadows.
Face ids: ``6 * k + 2 * axis + side`` for ``k = 0`` the enclosure and ``k = 1..N`` the boxes;
``side`` 0 is the face at the box's low coordinate on ``axis``, 1 the face at its high coordinate.
Face texture coordinates ``(u, v)`` are metres from the face's low corner along the two other axes:
axis x -> (y, z), axis y -> (x, z), axis z -> (x, y).

Everything runs in float32 under ``jax.jit`` on the CPU; for a given jax/XLA version and machine the
output bytes are a pure function of the inputs (no randomness, no atomics, no reductions in float), and
each frame's pixels depend only on its own pose (batch padding and frustum culling do not change them).

Speed notes (XLA:CPU, measured): the ray cast and the shading are separate programs; per-face material
columns are gathered and materialised before the arithmetic (a gather inside a fused loop keeps it
scalar); colours stay three separate (P,) channels that leave the program unstacked (stacking inside
would evaluate everything once per channel); ``pow`` is avoided. About 10 + 18 ms per 455 x 256 frame
for the courtyard on one core.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from datasets.synthetic_scene.camera import Intrinsics

RENDERER_VERSION = "1.0.0"

# Material row layout (indices into the last axis of the material table).
_BASE, _PATTERN, _BAND = slice(0, 3), slice(3, 6), slice(6, 9)
_KIND, _PERIOD, _FILL, _OFFSET, _BAND_V, _TONE = 9, slice(10, 12), slice(12, 14), slice(14, 16), slice(16, 18), 18
_RAMP_U, _RAMP_V, _RAMP_LEN, _SKY = slice(19, 22), slice(22, 25), 25, 26
_EMBLEM0, _EMBLEM_SIZE = 27, 7  # kind, cu, cv, radius, r, g, b
MATERIAL_SIZE = _EMBLEM0 + 2 * _EMBLEM_SIZE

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


def _pulse_integral(x, period, fill):
    """Integral over [0, x] of the pulse train that is 1 on [k p, (k + fill) p)."""
    c = jnp.floor(x / period)
    return c * fill * period + jnp.minimum(x - c * period, fill * period)


def _filtered_pulse(x, period, fill, width):
    """Box-filtered (over ``width`` m) pulse train of ``fill`` fraction, pulses centred in their cells."""
    period = jnp.maximum(period, 1e-3)
    xs = x - 0.5 * (1.0 - fill) * period
    w = jnp.maximum(width, 1e-4)
    value = (_pulse_integral(xs + 0.5 * w, period, fill) - _pulse_integral(xs - 0.5 * w, period, fill)) / w
    return jnp.where(fill >= 1.0, 1.0, jnp.clip(value, 0.0, 1.0))


def _cell_hash(i, j):
    """Deterministic integer hash of cell indices -> float32 in [0, 1)."""
    h = i.astype(jnp.int32).astype(jnp.uint32) * jnp.uint32(0x8DA6B343) ^ j.astype(jnp.int32).astype(jnp.uint32) * jnp.uint32(0xD8163841)
    h = h ^ (h >> 13)
    h = h * jnp.uint32(0x85EBCA6B)
    h = h ^ (h >> 16)
    return (h & jnp.uint32(0xFFFF)).astype(jnp.float32) / 65536.0


def _smooth_inside(d, w):
    """Coverage of a shape whose signed distance (m, negative inside) is ``d`` by a pixel of width ``w``."""
    return jnp.clip(0.5 - d / jnp.maximum(w, 1e-4), 0.0, 1.0)


def _lerp(a, b, x):
    """Per-channel ``a (1 - x) + b x`` on colour tuples ``a``, ``b`` of (P,) arrays (or floats)."""
    return tuple(ac * (1.0 - x) + bc * x for ac, bc in zip(a, b))


def _rgb(mat, start):
    return (mat[start], mat[start + 1], mat[start + 2])


def _emblem(mat, k, u, v, w):
    base = _EMBLEM0 + k * _EMBLEM_SIZE
    kind = mat[base]
    du, dv = u - mat[base + 1], v - mat[base + 2]
    r = mat[base + 3]
    radial = jnp.sqrt(du * du + dv * dv)
    d = jnp.where(
        kind == EMBLEM_DISC, radial - r,
        jnp.where(kind == EMBLEM_DIAMOND, (jnp.abs(du) + jnp.abs(dv) - r) * 0.70710678,
                  jnp.where(kind == EMBLEM_SQUARE, jnp.maximum(jnp.abs(du), jnp.abs(dv)) - r,
                            jnp.abs(radial - 0.75 * r) - 0.25 * r)))
    alpha = jnp.where(kind == EMBLEM_NONE, 0.0, _smooth_inside(d, w))
    return alpha, _rgb(mat, base + 4)


def _shade_texture(mat, u, v, face_w, face_h, w):
    """Texture colour, a tuple of three (P,) channels, from material columns ``mat[j]`` (P,), face
    coordinates (P,) and footprint width (P,) (m).

    Colours are kept as separate channels of per-pixel arrays and every intermediate is used once:
    XLA:CPU fuses the whole chain into one loop, and a (3, P) layout or a reused producer would make it
    re-evaluate the per-pixel pattern terms for each channel or use.
    """
    uc, vc = u - 0.5 * face_w, v - 0.5 * face_h
    ramp_len = jnp.maximum(mat[_RAMP_LEN], 1e-3)
    ru, rv = jnp.clip(uc / ramp_len, -1, 1), jnp.clip(vc / ramp_len, -1, 1)
    pu_, pv_ = u - mat[_OFFSET.start], v - mat[_OFFSET.start + 1]
    period_u, period_v = mat[_PERIOD.start], mat[_PERIOD.start + 1]
    kind = mat[_KIND]
    fu = _filtered_pulse(pu_, period_u, mat[_FILL.start], w)
    fv = _filtered_pulse(pv_, period_v, mat[_FILL.start + 1], w)
    # grid = fu fv; checker = filtered XOR, a checkerboard when both fills are 0.5.
    mask = jnp.where(kind == PATTERN_GRID, fu * fv, jnp.where(kind == PATTERN_CHECKER, fu + fv - 2.0 * fu * fv, 0.0))
    tone = 1.0 - mat[_TONE] * _cell_hash(jnp.floor(pu_ / jnp.maximum(period_u, 1e-3)), jnp.floor(pv_ / jnp.maximum(period_v, 1e-3)))
    band = _smooth_inside(mat[_BAND_V.start] - v, w) * _smooth_inside(v - mat[_BAND_V.start + 1], w)
    band = jnp.where(mat[_BAND_V.start] < mat[_BAND_V.start + 1], band, 0.0)
    alpha0, emblem0 = _emblem(mat, 0, u, v, w)
    alpha1, emblem1 = _emblem(mat, 1, u, v, w)
    # Materialise the per-pixel terms shared by the three channels (fused, they would be recomputed per channel).
    mask, tone, band, alpha0, alpha1, ru, rv = jax.lax.optimization_barrier((mask, tone, band, alpha0, alpha1, ru, rv))
    out = []
    for c in range(3):
        ramp = mat[_RAMP_U.start + c] * ru + mat[_RAMP_V.start + c] * rv
        color = mat[_BASE.start + c] * (1.0 - mask) + mat[_PATTERN.start + c] * tone * mask + ramp
        color = color * (1.0 - band) + mat[_BAND.start + c] * band
        color = color * (1.0 - alpha0) + emblem0[c] * alpha0
        out.append(color * (1.0 - alpha1) + emblem1[c] * alpha1)
    return tuple(out)


def _sky(d, lighting: Lighting):
    """Sky colour, a tuple of three (P,) channels, for unit ray directions ``d`` (three (P,) arrays)."""
    t = jnp.clip(d[2], 0.0, 1.0) ** 0.6
    sun = np.asarray(lighting.sun_dir) / np.linalg.norm(lighting.sun_dir)
    cos_sun = d[0] * float(sun[0]) + d[1] * float(sun[1]) + d[2] * float(sun[2])
    glow = jnp.exp((cos_sun - 1.0) * 300.0) * 0.6 + jnp.exp((cos_sun - 1.0) * 8.0) * 0.15
    cover = None  # cloud opacity, combined as 1 - prod(1 - a_k)
    for dx, dy, dz, size, opacity in lighting.clouds:
        c = np.asarray([dx, dy, dz]) / np.linalg.norm([dx, dy, dz])
        ang2 = 2.0 * (1.0 - (d[0] * float(c[0]) + d[1] * float(c[1]) + d[2] * float(c[2])))  # ~ angle^2
        clear = 1.0 - opacity * jnp.exp(-ang2 / (size * size))
        cover = clear if cover is None else cover * clear
    if cover is None:
        cover = jnp.ones_like(t)
    t, glow, cover = jax.lax.optimization_barrier((t, glow, cover))
    out = []
    for ch in range(3):
        h, z = lighting.sky_horizon[ch], lighting.sky_zenith[ch]
        color = h + t * (z - h) + glow
        color = color * cover + (0.97 if ch < 2 else 0.98) * (1.0 - cover)
        out.append(color)
    return tuple(out)


def cast(scene: SceneArrays, origins, directions, visible=None):
    """Nearest intersection of rays with the scene.

    Args:
      scene: the scene.
      origins: (P, 3) float32 ray origins (world, m), inside the enclosure and outside every box.
      directions: (P, 3) float32 unit ray directions (world).
      visible: optional (N,) bool; boxes marked False are skipped (``lax.cond``), which must only be done
        for boxes no ray can hit (see ``frustum_visible``), so the result is the same with or without it.

    Returns:
      ``(t, face)``: (P,) float32 distance (m) to the hit and (P,) int32 face id.
    """
    o = [origins[:, a] for a in range(3)]
    d = [directions[:, a] for a in range(3)]
    inv = [1.0 / jnp.where(jnp.abs(x) < 1e-12, jnp.where(x < 0, -1e-12, 1e-12), x) for x in d]
    # Enclosure, seen from the inside: the exit distance along each axis.
    lo_e, hi_e = scene.enclosure
    t_axes = [jnp.where(d[a] > 0, float(hi_e[a]) - o[a], float(lo_e[a]) - o[a]) * inv[a] for a in range(3)]
    best_t = jnp.minimum(jnp.minimum(t_axes[0], t_axes[1]), t_axes[2])
    exit_axis = jnp.where(t_axes[0] == best_t, 0, jnp.where(t_axes[1] == best_t, 1, 2))
    d_exit = jnp.where(exit_axis == 0, d[0], jnp.where(exit_axis == 1, d[1], d[2]))
    enclosure_face = 2 * exit_axis + (d_exit > 0).astype(jnp.int32)
    # Solid boxes: slab test, keep the nearest box index (0 = none).
    best_k = jnp.zeros(best_t.shape, jnp.int32)
    for k in range(scene.boxes.shape[0]):
        lo, hi = scene.boxes[k]
        t_near, t_far = None, None
        for a in range(3):
            t1 = (float(lo[a]) - o[a]) * inv[a]
            t2 = (float(hi[a]) - o[a]) * inv[a]
            near, far = jnp.minimum(t1, t2), jnp.maximum(t1, t2)
            t_near = near if t_near is None else jnp.maximum(t_near, near)
            t_far = far if t_far is None else jnp.minimum(t_far, far)
        hit = (t_near <= t_far) & (t_near > 0.0) & (t_near < best_t)
        new_t, new_k = jnp.where(hit, t_near, best_t), jnp.where(hit, k + 1, best_k)
        if visible is None:
            best_t, best_k = new_t, new_k
        else:
            best_t, best_k = jax.lax.cond(visible[k], lambda a, b: a, lambda a, b: b, (new_t, new_k), (best_t, best_k))
    # Which face of the nearest box: the axis whose entry distance equals t. (Materialised first: a gather
    # in the same fused loop as the slab tests would keep XLA:CPU from vectorising them.)
    best_t, best_k = jax.lax.optimization_barrier((best_t, best_k))
    boxes = jnp.asarray(np.concatenate([scene.enclosure[None], scene.boxes]))  # (N + 1, 2, 3)
    lo_k, hi_k = boxes[best_k, 0], boxes[best_k, 1]
    entry = [jnp.minimum((lo_k[:, a] - o[a]) * inv[a], (hi_k[:, a] - o[a]) * inv[a]) for a in range(3)]
    entry_max = jnp.maximum(jnp.maximum(entry[0], entry[1]), entry[2])
    axis = jnp.where(entry[0] == entry_max, 0, jnp.where(entry[1] == entry_max, 1, 2))
    d_axis = jnp.where(axis == 0, d[0], jnp.where(axis == 1, d[1], d[2]))
    box_face = 6 * best_k + 2 * axis + (d_axis < 0).astype(jnp.int32)
    return best_t, jnp.where(best_k > 0, box_face, enclosure_face).astype(jnp.int32)


def frustum_visible(scene: SceneArrays, intrinsics: Intrinsics, positions, rotations, margin_px: float = 2.0):
    """Whether each box may be seen by any of the cameras: (N,) bool.

    Conservative test: a box is invisible when all 8 corners lie strictly outside one side plane of a
    camera's viewing frustum (the image widened by ``margin_px`` pixels), for every camera.

    Args:
      positions: (B, 3) camera centres (world, m); rotations: (B, 3, 3) camera-to-world.
    """
    lo, hi = scene.boxes[:, 0], scene.boxes[:, 1]
    corners = np.stack([np.stack([(hi if (c >> a) & 1 else lo)[:, a] for a in range(3)], -1) for c in range(8)], 1)  # (N, 8, 3)
    pc = jnp.einsum("bji,bnkj->bnki", rotations, jnp.asarray(corners)[None] - positions[:, None, None, :])  # (B, N, 8, 3)
    x, y, z = pc[..., 0], pc[..., 1], pc[..., 2]
    xl = (-0.5 - margin_px - intrinsics.cx) / intrinsics.fx
    xr = (intrinsics.width - 0.5 + margin_px - intrinsics.cx) / intrinsics.fx
    yt = (-0.5 - margin_px - intrinsics.cy) / intrinsics.fy
    yb = (intrinsics.height - 0.5 + margin_px - intrinsics.cy) / intrinsics.fy
    eps = 1e-3
    outside = (jnp.all(x - xl * z < -eps, axis=-1) | jnp.all(xr * z - x < -eps, axis=-1)
               | jnp.all(y - yt * z < -eps, axis=-1) | jnp.all(yb * z - y < -eps, axis=-1))  # (B, N)
    return jnp.any(~outside, axis=0)


def _face_geometry(scene: SceneArrays):
    """Per face id: outward-from-surface unit normal (F, 3), low corner (F, 3), u/v axis ids (F, 2), size (F, 2)."""
    rows_n, rows_lo, rows_uv, rows_size = [], [], [], []
    all_boxes = [scene.enclosure] + list(scene.boxes)
    for k, (lo, hi) in enumerate(all_boxes):
        for axis in range(3):
            uv = [a for a in range(3) if a != axis]
            for side in range(2):
                n = np.zeros(3)
                outward = 1.0 if side == 1 else -1.0
                n[axis] = -outward if k == 0 else outward  # the enclosure is seen from the inside
                rows_n.append(n)
                rows_lo.append(lo)
                rows_uv.append(uv)
                rows_size.append([hi[uv[0]] - lo[uv[0]], hi[uv[1]] - lo[uv[1]]])
    return (np.asarray(rows_n, np.float32), np.asarray(rows_lo, np.float32), np.asarray(rows_uv, np.int32),
            np.asarray(rows_size, np.float32))


def camera_rays(intrinsics: Intrinsics, rotation):
    """World-frame unit ray directions (B, H, W, 3) through the pixel centres for rotations (B, 3, 3)."""
    u = jnp.arange(intrinsics.width, dtype=jnp.float32)
    v = jnp.arange(intrinsics.height, dtype=jnp.float32)
    x = (u - intrinsics.cx) / intrinsics.fx
    y = (v - intrinsics.cy) / intrinsics.fy
    xx, yy = jnp.meshgrid(x, y)  # (H, W)
    dc = jnp.stack([xx, yy, jnp.ones_like(xx)], axis=-1)
    dc = dc / jnp.linalg.norm(dc, axis=-1, keepdims=True)
    return jnp.einsum("bij,hwj->bhwi", rotation, dc)


class _FaceTable:
    """Per-pixel view of a per-face table (F, C): ``table[j]`` is column ``j`` looked up at each pixel's
    face, a (P,) array (or a Python float where the column is constant)."""

    def __init__(self, table: np.ndarray, face):
        table = np.asarray(table)
        # Columns that are the same for every face become constants; the others are gathered once and
        # materialised behind an optimization barrier, so that the arithmetic consuming them is a
        # gather-free fused loop that XLA:CPU vectorises (a gather inside a loop fusion keeps it scalar).
        varying = [j for j in range(table.shape[1]) if np.any(table[:, j] != table[0, j])]
        gathered = jax.lax.optimization_barrier(tuple(jnp.take(jnp.asarray(table[:, j]), face, mode="clip") for j in varying))
        self._cols = [float(table[0, j]) for j in range(table.shape[1])]
        for j, col in zip(varying, gathered):
            self._cols[j] = col

    def __getitem__(self, j):
        if isinstance(j, slice):
            return jnp.stack([self[i] for i in range(*j.indices(len(self._cols)))])
        return self._cols[j]


def shade(scene: SceneArrays, origins, directions, t, face, pixel_angle):
    """Linear rgb in [0, 1], a tuple of three (P,) channels, of the hits (t (P,), face (P,)) of rays
    (origins, directions (P, 3)).

    ``pixel_angle`` (radians) is the angular pixel size, for the texture filter footprint.
    """
    normals, lows, uv_axes, sizes = _face_geometry(scene)
    lighting = scene.lighting
    mat = _FaceTable(scene.materials, face)
    geo = _FaceTable(np.concatenate([normals, lows, uv_axes.astype(np.float32), sizes], axis=1), face)
    o = [origins[:, a] for a in range(3)]
    d = [directions[:, a] for a in range(3)]
    p = [o[a] + t * d[a] for a in range(3)]
    n = [geo[a] for a in range(3)]
    local = [p[a] - geo[3 + a] for a in range(3)]
    ua, va = geo[6], geo[7]
    u = jnp.where(ua == 0, local[0], jnp.where(ua == 1, local[1], local[2]))
    v = jnp.where(va == 0, local[0], jnp.where(va == 1, local[1], local[2]))
    cos_incidence = jnp.maximum(jnp.abs(d[0] * n[0] + d[1] * n[1] + d[2] * n[2]), 0.2)
    width = t * pixel_angle / cos_incidence
    color = _shade_texture(mat, u, v, geo[8], geo[9], width)
    light = np.asarray(lighting.light_dir) / np.linalg.norm(lighting.light_dir)
    lambert = jnp.maximum(n[0] * float(light[0]) + n[1] * float(light[1]) + n[2] * float(light[2]), 0.0)
    factor = lighting.ambient + lighting.diffuse * lambert
    contact = 1.0 - lighting.contact_shadow * jnp.clip(1.0 - p[2] / lighting.contact_height, 0.0, 1.0)
    factor = factor * jnp.where(jnp.abs(n[2]) < 0.5, contact, 1.0)  # vertical faces only
    fog = 1.0 - jnp.exp(-t / lighting.fog_distance) if np.isfinite(lighting.fog_distance) else None
    has_sky = bool(np.any(scene.materials[:, _SKY] > 0.5))
    sky = _sky(d, lighting) if has_sky else None
    is_sky = mat[_SKY] > 0.5
    factor, fog, is_sky = jax.lax.optimization_barrier((factor, fog, is_sky))
    out = []
    for c in range(3):
        x = color[c] * factor
        if fog is not None:
            x = x * (1.0 - fog) + lighting.sky_horizon[c] * fog
        if sky is not None:
            x = jnp.where(is_sky, sky[c], x)
        out.append(x)
    # Three separate outputs: XLA:CPU then computes them in one multi-output loop that evaluates the
    # shared per-pixel terms once; stacking them here would evaluate everything once per channel.
    return tuple(out)


# The cast and the shading are two separate XLA programs: compiled as one, XLA:CPU fuses them into
# a program more than ten times slower than the two parts.
@functools.partial(jax.jit, static_argnums=(0, 1))
def _cast_jit(scene_key, intrinsics: Intrinsics, positions, rotations):
    scene = _SCENES[scene_key]
    b = positions.shape[0]
    d = camera_rays(intrinsics, rotations).reshape(-1, 3)
    o = jnp.broadcast_to(positions[:, None, :], (b, intrinsics.height * intrinsics.width, 3)).reshape(-1, 3)
    t, face = cast(scene, o, d, frustum_visible(scene, intrinsics, positions, rotations))
    return o, d, t, face


@functools.partial(jax.jit, static_argnums=(0, 1))
def _shade_jit(scene_key, intrinsics: Intrinsics, o, d, t, face):
    scene = _SCENES[scene_key]
    # Display tone curve (close to x ** 0.87, lifts the shadows a little; sqrt is cheap on XLA:CPU where
    # pow is not), then round to 8 bits. Returns the three (P,) uint8 channels separately: stacking them
    # inside the program would double its cost (see ``shade``); the host stacks them.
    out = []
    for x in shade(scene, o, d, t, face, 1.0 / intrinsics.fx):
        x = jnp.clip(x, 0.0, 1.0)
        out.append(jnp.floor((0.74 * x + 0.26 * jnp.sqrt(x)) * 255.0 + 0.5).astype(jnp.uint8))
    return tuple(out)


def _render_batch(scene_key, intrinsics: Intrinsics, positions, rotations):
    """One batch: images (B, H, W, 3) uint8, depth (B, H, W) float32 (m), face ids (B, H, W) int32."""
    o, d, t, face = _cast_jit(scene_key, intrinsics, positions, rotations)
    img = np.stack([np.asarray(c) for c in _shade_jit(scene_key, intrinsics, o, d, t, face)], axis=-1)
    shape = (positions.shape[0], intrinsics.height, intrinsics.width)
    return img.reshape(shape + (3,)), np.asarray(t).reshape(shape), np.asarray(face).reshape(shape)


_SCENES: dict[str, SceneArrays] = {}


def register_scene(key: str, scene: SceneArrays) -> None:
    """Makes ``scene`` renderable under ``key`` (scenes are static arguments of the jitted renderer)."""
    if key in _SCENES and _SCENES[key] is not scene:
        raise ValueError(f"register_scene: a different scene is already registered as {key!r}")
    _SCENES[key] = scene


def render(scene_key: str, intrinsics: Intrinsics, positions: np.ndarray, rotations: np.ndarray, batch_size: int = 4):
    """Renders frames.

    Args:
      scene_key: key of a scene given to ``register_scene``.
      intrinsics: the pinhole camera.
      positions: (B, 3) camera centres (world, m).
      rotations: (B, 3, 3) camera-to-world rotations (OpenCV camera frame).
      batch_size: frames per jitted call (the last call is padded; the padding is discarded).

    Returns:
      ``(images, depth, face)``: (B, H, W, 3) uint8 sRGB-ish images, (B, H, W) float32 ray length to the
      hit (m) and (B, H, W) int32 face ids.
    """
    positions = np.asarray(positions, np.float32).reshape(-1, 3)
    rotations = np.asarray(rotations, np.float32).reshape(-1, 3, 3)
    n = positions.shape[0]
    out_img, out_t, out_face = [], [], []
    for start in range(0, n, batch_size):
        p = positions[start:start + batch_size]
        r = rotations[start:start + batch_size]
        m = p.shape[0]
        if m < batch_size:
            p = np.concatenate([p, np.repeat(p[-1:], batch_size - m, 0)])
            r = np.concatenate([r, np.repeat(r[-1:], batch_size - m, 0)])
        img, t, face = _render_batch(scene_key, intrinsics, jnp.asarray(p), jnp.asarray(r))
        out_img.append(np.asarray(img)[:m])
        out_t.append(np.asarray(t)[:m])
        out_face.append(np.asarray(face)[:m])
    return np.concatenate(out_img), np.concatenate(out_t), np.concatenate(out_face)
