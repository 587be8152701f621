"""Winograd F(2x2, 3x3): a stride-1 3x3 convolution with 16 products per 2x2 output tile instead of 36.

Lavin & Gray, *Fast Algorithms for Convolutional Neural Networks* (2016), for the cross-correlation that
deep-learning "convolutions" compute (the transforms: :func:`conv3x3`). Over channels the elementwise
product becomes 16 matrix products ``(tiles, C_in) @ (C_in, C_out)``, one per position of the 4x4
transformed tile: 2.25x fewer multiply-adds than the direct form, for two transforms that only add and
subtract. The kernel transform is done once on the host (:func:`transform_kernel_3x3`); F(2, 7) along
one axis serves the 1x7 and 7x1 convolutions (:func:`conv1d_same`). Float32 only: the transforms
enlarge the rounding error by a few units, harmless in float32 but not with bfloat16 operands. Layout
NHWC, kernel HWIO.

Each 4x4 transformed tile holds 16 values for 4 outputs, so the products read and write 4x as many
values as the input and output hold: it pays where the products dominate (``C_in >= 64`` in Inception
v3 at 224x224), not on the stem's 32-channel layers (docs/2026-12-cpu-performance.md).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

# F(2, 7) along one axis (the 1x7 and 7x1 convolutions): 8 products for 2 outputs instead of 14.
POINTS_2_7 = (0.0, 1.0, -1.0, 2.0, -2.0, 0.5, -0.5)  # and infinity

G = np.array([[1.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0.0, 0.0, 1.0]])


def transform_kernel_3x3(kernel) -> np.ndarray:
    """``(3, 3, C_in, C_out)`` -> ``G g G^T`` per channel pair, as ``(16, C_in, C_out)`` float32 (host)."""
    kernel = np.asarray(kernel, np.float64)
    if kernel.shape[:2] != (3, 3):
        raise ValueError(f"transform_kernel_3x3: expected a (3, 3, C_in, C_out) kernel, got {kernel.shape}")
    u = np.einsum("ai,bj,ijco->abco", G, G, kernel)
    return u.reshape((16,) + kernel.shape[2:]).astype(np.float32)


def _input_rows(d: list[jnp.ndarray]) -> list[jnp.ndarray]:
    """``B^T`` applied to four rows (or columns) of tiles."""
    return [d[0] - d[2], d[1] + d[2], d[2] - d[1], d[1] - d[3]]


def _output_rows(m: list[jnp.ndarray]) -> list[jnp.ndarray]:
    """``A^T`` applied to four rows (or columns) of transformed products."""
    return [m[0] + m[1] + m[2], m[1] - m[2] - m[3]]


def conv3x3(x: jnp.ndarray, u: jnp.ndarray, padding: str = "SAME") -> jnp.ndarray:
    """3x3 stride-1 convolution of ``x`` ``(B, H, W, C_in)`` with a transformed kernel ``u``
    ``(16, C_in, C_out)`` from :func:`transform_kernel_3x3`; bias-free, float32 ``(B, H', W', C_out)``
    (``H' = H`` for ``"SAME"``, one pixel each side, ``H - 2`` for ``"VALID"``). Same values as
    ``lax.conv_general_dilated(x, kernel, (1, 1), padding)`` up to float rounding.

    Each 2x2 output tile is ``A^T [(G g G^T) * (B^T d B)] A`` with ``d`` the 4x4 input tile around it
    (overlapping by 2) and ``g`` the 3x3 kernel, where::

        B^T = [[1, 0, -1, 0], [0, 1, 1, 0], [0, -1, 1, 0], [0, 1, 0, -1]]
        G   = [[1, 0, 0], [1/2, 1/2, 1/2], [1/2, -1/2, 1/2], [0, 0, 1]]
        A^T = [[1, 1, 1, 0], [0, 1, -1, -1]].
    """
    if x.ndim != 4 or u.ndim != 3 or u.shape[0] != 16 or u.shape[1] != x.shape[-1]:
        raise ValueError(f"conv3x3: expected x (B, H, W, C) and u (16, C, O), got {x.shape}, {u.shape}")
    if padding not in ("SAME", "VALID"):
        raise ValueError(f"conv3x3: padding must be 'SAME' or 'VALID', got {padding!r}")
    b, _, _, c = x.shape
    before = 1 if padding == "SAME" else 0
    h, w = x.shape[1] + 2 * before - 2, x.shape[2] + 2 * before - 2  # output size
    if h < 1 or w < 1:
        raise ValueError(f"conv3x3: input {x.shape[1:3]} is smaller than the 3x3 kernel")
    nh, nw = -(-h // 2), -(-w // 2)  # output tiles per axis
    pad_h, pad_w = (before, 2 * nh + 2 - x.shape[1] - before), (before, 2 * nw + 2 - x.shape[2] - before)
    x = jnp.pad(x.astype(jnp.float32), ((0, 0), pad_h, pad_w, (0, 0)))
    rows = _input_rows([x[:, k : k + 2 * nh : 2] for k in range(4)])  # 4 x (B, nh, Wp, C)
    tiles = [t for r in rows for t in _input_rows([r[:, :, k : k + 2 * nw : 2] for k in range(4)])]
    v = jnp.stack(tiles).reshape(16, b * nh * nw, c)
    m = jax.lax.dot_general(v, u.astype(jnp.float32), (((2,), (1,)), ((0,), (0,))),
                            preferred_element_type=jnp.float32)  # (16, tiles, O)
    m = m.reshape(4, 4, b, nh, nw, -1)
    cols = _output_rows([m[a] for a in range(4)])  # 2 x (4, B, nh, nw, O): A^T over the tile rows
    y = [_output_rows([c_[k] for k in range(4)]) for c_ in cols]  # y[i][j]: output pixel (2t+i, 2s+j)
    out = jnp.stack([jnp.stack(y[i], axis=3) for i in range(2)], axis=2)  # (B, nh, 2, nw, 2, O)
    return out.reshape(b, 2 * nh, 2 * nw, -1)[:, :h, :w]


def toom_cook(m: int, r: int, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A^T (m, n), G (n, r), B^T (n, n))`` of the 1-D Winograd F(m, r), ``n = m + r - 1``, from the
    ``n - 1`` finite interpolation ``points`` and infinity (Toom-Cook): ``A^T`` evaluates the points'
    powers, ``G`` holds them over the Lagrange denominators, and ``B^T`` is solved for so that
    ``A^T [(G g) * (B^T d)]`` is the cross-correlation ``y_k = sum_j g_j d_{k+j}`` (checked; float64)."""
    n = m + r - 1
    a = np.asarray(points, np.float64)
    if a.shape != (n - 1,) or len(set(a.tolist())) != n - 1:
        raise ValueError(f"toom_cook: F({m}, {r}) needs {n - 1} distinct finite points, got {points}")
    a_t = np.zeros((m, n))
    a_t[:, : n - 1] = a[None, :] ** np.arange(m)[:, None]
    a_t[m - 1, n - 1] = 1.0
    g = np.zeros((n, r))
    for i in range(n - 1):
        g[i] = a[i] ** np.arange(r) / np.prod([a[i] - a[j] for j in range(n - 1) if j != i])
    g[n - 1, r - 1] = 1.0
    system = np.einsum("ki,ij->kji", a_t, g).reshape(m * r, n)  # rows (k, j), unknowns B^T[:, l]
    target = np.array([[1.0 if l == k + j else 0.0 for l in range(n)] for k in range(m) for j in range(r)])
    b_t = np.linalg.lstsq(system, target, rcond=None)[0]
    if not np.allclose(system @ b_t, target, atol=1e-9):
        raise ValueError(f"toom_cook: no input transform for F({m}, {r}) at {points}")
    return a_t, g, b_t


F_2_7 = toom_cook(2, 7, POINTS_2_7)


def transform_kernel_1d(kernel, matrices=F_2_7) -> np.ndarray:
    """A ``(1, r, C_in, C_out)`` or ``(r, 1, C_in, C_out)`` kernel -> ``G g``, ``(n, C_in, C_out)`` float32."""
    kernel = np.asarray(kernel, np.float64)
    g_mat = matrices[1]
    if kernel.ndim != 4 or 1 not in kernel.shape[:2] or max(kernel.shape[:2]) != g_mat.shape[1]:
        raise ValueError(f"transform_kernel_1d: expected a (1, {g_mat.shape[1]}) or ({g_mat.shape[1]}, 1) "
                         f"kernel (kh, kw, C_in, C_out), got {kernel.shape}")
    return np.einsum("ij,jco->ico", g_mat, kernel.reshape((-1,) + kernel.shape[2:])).astype(np.float32)


def _combine(coeffs: np.ndarray, xs: list[jnp.ndarray]) -> jnp.ndarray:
    """``sum_l coeffs[l] * xs[l]``, skipping zero coefficients and multiplying only where needed."""
    out = None
    for c, x in zip(coeffs.tolist(), xs):
        if c == 0.0:
            continue
        term = x if c == 1.0 else (-x if c == -1.0 else x * np.float32(c))
        out = term if out is None else out + term
    return out


def conv1d_same(x: jnp.ndarray, u: jnp.ndarray, axis: int, matrices=F_2_7) -> jnp.ndarray:
    """Stride-1 "same" convolution of ``x`` ``(B, H, W, C_in)`` along ``axis`` (1: an ``r x 1`` kernel,
    2: ``1 x r``) with ``u`` ``(n, C_in, C_out)`` from :func:`transform_kernel_1d`, by the 1-D Winograd
    F(m, r) of ``matrices`` (:func:`toom_cook`); bias-free, float32 ``(B, H, W, C_out)``."""
    a_t, g_mat, b_t = matrices
    m, r = a_t.shape[0], g_mat.shape[1]
    n = m + r - 1
    if axis not in (1, 2) or x.ndim != 4 or u.shape[:2] != (n, x.shape[-1]):
        raise ValueError(f"conv1d_same: expected axis 1 or 2, x (B, H, W, C) and u ({n}, C, O), got axis "
                         f"{axis}, {x.shape}, {u.shape}")
    size = x.shape[axis]
    tiles = -(-size // m)
    pads = [(0, 0)] * 4
    pads[axis] = ((r - 1) // 2, m * tiles + r - 1 - size - (r - 1) // 2)
    x = jnp.pad(x.astype(jnp.float32), pads)
    taps = [jax.lax.slice_in_dim(x, l, l + m * (tiles - 1) + 1, m, axis) for l in range(n)]
    v = jnp.stack([_combine(b_t[i], taps) for i in range(n)])
    shape = v.shape
    prod = jax.lax.dot_general(v.reshape(n, -1, shape[-1]), u.astype(jnp.float32),
                               (((2,), (1,)), ((0,), (0,))), preferred_element_type=jnp.float32)
    prod = prod.reshape(shape[:-1] + (-1,))  # (n, B, ..., tiles, ..., O)
    y = jnp.stack([_combine(a_t[k], [prod[i] for i in range(n)]) for k in range(m)], axis=axis + 1)
    out_shape = list(y.shape)
    out_shape[axis : axis + 2] = [m * tiles]
    return jax.lax.slice_in_dim(y.reshape(out_shape), 0, size, axis=axis)
