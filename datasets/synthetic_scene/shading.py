"""Shading of ray hits: procedural textures box-filtered over the pixel footprint, light, fog and sky.

Textures (see ``materials``) are filtered over the width a pixel covers on the face, so images change
smoothly with the pose and do not shimmer. Light: ambient plus Lambert from one direction, a contact
darkening at the foot of vertical faces, fog towards the horizon colour, and for faces marked ``sky`` a
sky with a sun glow and clouds. No shadows.

Everything is float32 JAX traced inside the renderer's jitted shading program. Written for XLA:CPU:
per-face material columns are gathered and materialised before the arithmetic (a gather inside a fused
loop keeps it scalar); colours stay three separate ``(P,)`` channels (a ``(3, P)`` layout would evaluate
the per-pixel terms once per channel); ``pow`` is avoided.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from datasets.synthetic_scene.materials import (
    BAND,
    BAND_V,
    BASE,
    EMBLEM0,
    EMBLEM_DIAMOND,
    EMBLEM_DISC,
    EMBLEM_NONE,
    EMBLEM_SIZE,
    EMBLEM_SQUARE,
    FILL,
    KIND,
    OFFSET,
    PATTERN,
    PATTERN_CHECKER,
    PATTERN_GRID,
    PERIOD,
    RAMP_LEN,
    RAMP_U,
    RAMP_V,
    SKY,
    TONE,
    Lighting,
    SceneArrays,
)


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


def _rgb(mat, start):
    return (mat[start], mat[start + 1], mat[start + 2])


def _emblem(mat, k, u, v, w):
    base = EMBLEM0 + k * EMBLEM_SIZE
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
    ramp_len = jnp.maximum(mat[RAMP_LEN], 1e-3)
    ru, rv = jnp.clip(uc / ramp_len, -1, 1), jnp.clip(vc / ramp_len, -1, 1)
    pu_, pv_ = u - mat[OFFSET.start], v - mat[OFFSET.start + 1]
    period_u, period_v = mat[PERIOD.start], mat[PERIOD.start + 1]
    kind = mat[KIND]
    fu = _filtered_pulse(pu_, period_u, mat[FILL.start], w)
    fv = _filtered_pulse(pv_, period_v, mat[FILL.start + 1], w)
    # grid = fu fv; checker = filtered XOR, a checkerboard when both fills are 0.5.
    mask = jnp.where(kind == PATTERN_GRID, fu * fv, jnp.where(kind == PATTERN_CHECKER, fu + fv - 2.0 * fu * fv, 0.0))
    tone = 1.0 - mat[TONE] * _cell_hash(jnp.floor(pu_ / jnp.maximum(period_u, 1e-3)), jnp.floor(pv_ / jnp.maximum(period_v, 1e-3)))
    band = _smooth_inside(mat[BAND_V.start] - v, w) * _smooth_inside(v - mat[BAND_V.start + 1], w)
    band = jnp.where(mat[BAND_V.start] < mat[BAND_V.start + 1], band, 0.0)
    alpha0, emblem0 = _emblem(mat, 0, u, v, w)
    alpha1, emblem1 = _emblem(mat, 1, u, v, w)
    # Materialise the per-pixel terms shared by the three channels (fused, they would be recomputed per channel).
    mask, tone, band, alpha0, alpha1, ru, rv = jax.lax.optimization_barrier((mask, tone, band, alpha0, alpha1, ru, rv))
    out = []
    for c in range(3):
        ramp = mat[RAMP_U.start + c] * ru + mat[RAMP_V.start + c] * rv
        color = mat[BASE.start + c] * (1.0 - mask) + mat[PATTERN.start + c] * tone * mask + ramp
        color = color * (1.0 - band) + mat[BAND.start + c] * band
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

    def __getitem__(self, j: int):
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
    has_sky = bool(np.any(scene.materials[:, SKY] > 0.5))
    sky = _sky(d, lighting) if has_sky else None
    is_sky = mat[SKY] > 0.5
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
