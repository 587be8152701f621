"""Convolutions on XLA:CPU: the ``conv_impl`` policy and 2-D convolution as matrix products.

On XLA:CPU ``lax.conv`` is several times slower than a matrix product of the same size on Inception v3's
stem and on most filter-gradient convolutions, and it upcasts bfloat16; on GPU/TPU ``lax.conv`` is the
fast path. Measurements: docs/2026-12-cpu-performance.md.

- :func:`resolve_conv_impl` turns ``config.model.conv_impl`` (``"xla"``, ``"matmul"``, ``"auto"``) into
  the implementation to use (:func:`posenet.compute.make_compute` asks it);
- :func:`conv2d_as_matmul` computes a bias-free convolution ``(B, H, W, C_in)`` x ``(kh, kw, C_in, C_out)``
  -> float32 ``(B, H', W', C_out)`` as im2col matrix products, forward and backward (a custom VJP), in
  the im2col or the row-shift form (:func:`conv_geometry` picks);
- :class:`MatmulConv` is its Flax layer, ``conv_impl="matmul"``.

Padding follows TensorFlow: ``"VALID"``, or ``"SAME"`` for stride 1 (``k - 1`` pixels in total, the
extra one after), which is all Inception v3 uses. Layout NHWC, kernel HWIO.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple, Optional

import flax.linen as nn
import jax
import jax.numpy as jnp

CONV_IMPLS = ("xla", "matmul", "auto")
AUTO_MATMUL_MIN_WIDTH = 0.5  # "auto" on CPU: matrix products in float32 from this width multiplier up


def resolve_conv_impl(
    conv_impl: str, width: float = 1.0, backend: Optional[str] = None, dtype: Any = "float32"
) -> str:
    """The convolution implementation to run: ``"xla"`` (``lax.conv``) or ``"matmul"`` (:class:`MatmulConv`).

    ``"xla"`` and ``"matmul"`` are returned unchanged. ``"auto"`` gives ``"matmul"`` on the CPU backend
    for bfloat16 compute at any width and for float32 networks of ``width >= AUTO_MATMUL_MIN_WIDTH``,
    and ``"xla"`` otherwise (always off the CPU): on XLA:CPU the matrix products are faster from width
    0.5 up and in bfloat16 (``lax.conv`` upcasts bfloat16 there), while for narrower float32 networks
    the im2col copies cost more than they save (docs/2026-12-cpu-performance.md). ``backend`` defaults
    to ``jax.default_backend()``; ``dtype``: the compute dtype (``"float32"``/``"bfloat16"`` or a dtype).
    """
    if conv_impl not in CONV_IMPLS:
        raise ValueError(f"conv_impl must be one of {CONV_IMPLS}, got {conv_impl!r}")
    if conv_impl != "auto":
        return conv_impl
    if (backend or jax.default_backend()) != "cpu":
        return "xla"
    if jnp.dtype(dtype) == jnp.bfloat16:
        return "matmul"
    return "matmul" if width >= AUTO_MATMUL_MIN_WIDTH else "xla"


class ConvGeometry(NamedTuple):
    """Static description of one convolution (hashable: it is a non-differentiable argument)."""

    kh: int
    kw: int
    sh: int
    sw: int
    pad_h: tuple[int, int]
    pad_w: tuple[int, int]
    operand_dtype: Any
    in_h: int  # input height and width (before padding)
    in_w: int
    shift_rows: bool = False  # the kernel's rows as output shifts (see :func:`conv2d_as_matmul`)


def same_padding(k: int) -> tuple[int, int]:
    """TensorFlow's "SAME" padding for stride 1: ``k - 1`` in total, the extra one after."""
    return (k - 1) // 2, k // 2


MAX_ROW_SHIFT_OVERHEAD = 0.2  # automatic ``shift_rows``: at most this share of extra products


def conv_geometry(
    input_hw, kernel_size, strides, padding: str, operand_dtype=jnp.float32, shift_rows: Optional[bool] = None
) -> ConvGeometry:
    """Validate a convolution's settings (``input_hw``: the input's ``(H, W)``) and return its
    :class:`ConvGeometry`.

    ``shift_rows`` (stride 1 only) selects the row-shift form of :func:`conv2d_as_matmul`. ``None``
    chooses it for stride-1 kernels with ``kh, kw > 1`` whose extra products, ``(kh - 1) / H'`` of the
    total (the rows computed and then shifted out), are at most ``MAX_ROW_SHIFT_OVERHEAD``: in Inception
    v3 at 224x224 the stem's and the 35x35-grid blocks' 3x3 and 5x5 convolutions, not those on the 5x5
    grid of mixed9/10 (40 % extra). Same values either way (up to float rounding)."""
    kh, kw = (int(k) for k in kernel_size)
    sh, sw = (int(s) for s in strides)
    if padding == "SAME":
        if (sh, sw) != (1, 1):
            raise ValueError("conv2d_as_matmul supports SAME padding with stride 1 only (as Inception v3 uses)")
        pad_h, pad_w = same_padding(kh), same_padding(kw)
    elif padding == "VALID":
        pad_h, pad_w = (0, 0), (0, 0)
    else:
        raise ValueError(f"padding must be 'SAME' or 'VALID', got {padding!r}")
    in_h, in_w = (int(n) for n in input_hw)
    if in_h + sum(pad_h) < kh or in_w + sum(pad_w) < kw:
        raise ValueError(f"input {in_h}x{in_w} is smaller than the {kh}x{kw} kernel")
    if shift_rows is None:
        h_out = _output_size(in_h + sum(pad_h), kh, sh)
        shift_rows = (sh, sw) == (1, 1) and kh > 1 and kw > 1 and (kh - 1) / h_out <= MAX_ROW_SHIFT_OVERHEAD
    elif shift_rows and (sh, sw) != (1, 1):
        raise ValueError(f"shift_rows needs stride 1, got strides {(sh, sw)}")
    return ConvGeometry(kh, kw, sh, sw, pad_h, pad_w, jnp.dtype(operand_dtype), in_h, in_w, bool(shift_rows))


def _output_size(padded: int, k: int, s: int) -> int:
    return (padded - k) // s + 1


def _patches(x: jnp.ndarray, geom: ConvGeometry) -> jnp.ndarray:
    """``(B, H, W, C)`` -> ``(B, H', W', kh*kw*C)`` im2col patches in ``operand_dtype`` (tap-major).

    With bfloat16 operands the input is rounded to bfloat16 once and the slices are gathered as their
    ``uint16`` bit patterns: XLA:CPU computes a bfloat16 (or float32) concatenate through float32, with
    converts around it, while a ``uint16`` concatenate only moves the bits. Values are the same."""
    if jnp.dtype(geom.operand_dtype) == jnp.bfloat16 and (geom.kh, geom.kw) != (1, 1):
        bits = jax.lax.bitcast_convert_type(x.astype(jnp.bfloat16), jnp.uint16)
        bits = _patches(bits, geom._replace(operand_dtype=jnp.dtype(jnp.uint16)))
        return jax.lax.bitcast_convert_type(bits, jnp.bfloat16)
    if geom.pad_h != (0, 0) or geom.pad_w != (0, 0):
        x = jnp.pad(x, ((0, 0), geom.pad_h, geom.pad_w, (0, 0)))
    if (geom.kh, geom.kw, geom.sh, geom.sw) == (1, 1, 1, 1):
        return x.astype(geom.operand_dtype)
    h_out = _output_size(x.shape[1], geom.kh, geom.sh)
    w_out = _output_size(x.shape[2], geom.kw, geom.sw)
    taps = [
        x[:, i : i + geom.sh * (h_out - 1) + 1 : geom.sh, j : j + geom.sw * (w_out - 1) + 1 : geom.sw, :]
        for i in range(geom.kh)
        for j in range(geom.kw)
    ]
    return (taps[0] if len(taps) == 1 else jnp.concatenate(taps, axis=-1)).astype(geom.operand_dtype)


def _matmul(a: jnp.ndarray, b: jnp.ndarray, contract_a, contract_b) -> jnp.ndarray:
    return jax.lax.dot_general(a, b, ((contract_a, contract_b), ((), ())), preferred_element_type=jnp.float32)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def conv2d_as_matmul(x: jnp.ndarray, kernel: jnp.ndarray, geom: ConvGeometry) -> jnp.ndarray:
    """Bias-free convolution of ``x`` ``(B, H, W, C_in)`` with ``kernel`` ``(kh, kw, C_in, C_out)``.

    Same values as ``lax.conv_general_dilated`` with TensorFlow padding (up to float rounding and, with
    bfloat16 operands, their rounding). Returns float32 ``(B, H', W', C_out)``; ``geom``: from
    :func:`conv_geometry`. Differentiable in ``x`` and ``kernel``, by matrix products:

    - forward: ``patches (B, H', W', kh*kw*C_in) @ kernel (kh*kw*C_in, C_out)``, the patches gathered by
      ``kh*kw`` shifted (strided) slices of the padded input (im2col); a 1x1 stride-1 convolution is the
      input itself times the kernel;
    - backward, by a custom VJP with three matrix products and no convolution: ``d kernel = patches^T @ g``
      (see :func:`_filter_gradient`) and ``d patches = g @ kernel^T``, scattered back onto the input by
      ``kh*kw`` interior-padded adds (col2im).

    The **row-shift form** (``geom.shift_rows``, stride 1) gathers only the ``kw`` column taps, on every
    row of the H-padded input: ``patches (B, Hp, W', kw*C_in)``, a third of the 3x3 im2col. One product
    with the kernel arranged as ``(kw*C_in, kh*C_out)`` gives, per row ``i`` of the kernel, that row's
    contribution ``z_i`` at every padded row; the output is ``sum_i z_i`` shifted up by ``i`` rows, a sum
    of slices that XLA fuses into its consumer. It computes ``(kh - 1) / H'`` more products (rows that
    are shifted out) and moves far less data. Its backward pass: the cotangent of the shifted sum is
    ``g`` moved down by ``i`` rows in column block ``i`` (a concatenate of ``kh`` padded copies), then
    the same two products and a ``kw``-tap col2im.

    ``geom.operand_dtype`` is the dtype of the three products' operands; they accumulate and return
    float32 (with bfloat16, XLA:CPU runs them with the AVX512-BF16 dot instructions, and without a float32
    result type it would instead upcast the whole product to float32). The input gradient has the
    input's dtype.
    """
    return _forward(x, kernel, geom)[0]


def _column_geometry(geom: ConvGeometry) -> ConvGeometry:
    """The ``1 x kw`` convolution over the rows of the H-padded input that ``shift_rows`` gathers."""
    return geom._replace(kh=1, pad_h=(0, 0), in_h=geom.in_h + sum(geom.pad_h), shift_rows=False)


def _row_shifted_kernel(kernel: jnp.ndarray, geom: ConvGeometry) -> jnp.ndarray:
    """``(kh, kw, C, O)`` -> ``(kw*C, kh*O)``: column taps on the rows, kernel rows on the columns."""
    kh, kw, c_in, c_out = kernel.shape
    return jnp.transpose(kernel, (1, 2, 0, 3)).reshape(kw * c_in, kh * c_out).astype(geom.operand_dtype)


def _forward(x, kernel, geom):
    if x.shape[1:3] != (geom.in_h, geom.in_w):
        raise ValueError(f"input spatial size {x.shape[1:3]} differs from the geometry's {(geom.in_h, geom.in_w)}")
    markers = (jnp.zeros((0,), x.dtype), jnp.zeros((0,), kernel.dtype))
    if geom.shift_rows:
        cols = _column_geometry(geom)
        patches = _patches(jnp.pad(x, ((0, 0), geom.pad_h, (0, 0), (0, 0))), cols)  # (B, Hp, W', kw*C)
        w = _row_shifted_kernel(kernel, geom)
        z = _matmul(patches, w, (3,), (0,))  # (B, Hp, W', kh*O): row i's contribution, not yet shifted
        h_out, c_out = patches.shape[1] - geom.kh + 1, kernel.shape[-1]
        out = None
        for i in range(geom.kh):
            part = z[:, i : i + h_out, :, i * c_out : (i + 1) * c_out]
            out = part if out is None else out + part
        return out, (patches, w) + markers
    patches = _patches(x, geom)
    w = kernel.reshape(-1, kernel.shape[-1]).astype(geom.operand_dtype)
    return _matmul(patches, w, (3,), (0,)), (patches, w) + markers


def _filter_gradient(patches: jnp.ndarray, g: jnp.ndarray) -> jnp.ndarray:
    """``patches^T g``: ``(B, H', W', K)``, ``(B, H', W', C_out)`` -> ``(K, C_out)`` float32.

    The product contracts over the batch and the pixels, the major axes of both operands, so XLA:CPU
    transposes one operand into a copy. With bfloat16 operands and ``C_out < K`` (in Inception v3 every
    convolution larger than 1x1 but the first, and the 1x1 ones that reduce channels) the smaller one, ``g``,
    is transposed and the product is written as ``(g^T patches)^T``, which is faster there; in float32 and
    for ``C_out >= K`` the plain ``patches^T g`` is (docs/2026-12-cpu-performance.md). The optimisation
    barriers change no value: they keep XLA from folding both transposes into the product, which XLA:CPU
    would then hand to a fallback kernel without bfloat16 support (compilation succeeds, the run fails)."""
    if jnp.dtype(g.dtype) == jnp.bfloat16 and g.shape[-1] < patches.shape[-1]:
        g_t = jax.lax.optimization_barrier(jnp.transpose(g, (3, 0, 1, 2)))  # (C_out, B, H', W')
        return jax.lax.optimization_barrier(_matmul(g_t, patches, (1, 2, 3), (0, 1, 2))).T
    return _matmul(patches, g, (0, 1, 2), (0, 1, 2))


def _col2im(d_patches: jnp.ndarray, geom: ConvGeometry) -> jnp.ndarray:
    """The transpose of :func:`_patches`: ``(B, H', W', kh*kw*C)`` float32 -> ``(B, H, W, C)``, each tap
    added back where it was sliced from (interior padding undoes the stride), the padding cropped."""
    h, wd = geom.in_h, geom.in_w
    c_in = d_patches.shape[-1] // (geom.kh * geom.kw)
    hp, wp = h + sum(geom.pad_h), wd + sum(geom.pad_w)
    h_out, w_out = d_patches.shape[1], d_patches.shape[2]
    zero = jnp.zeros((), d_patches.dtype)
    dx_padded = None
    for t, (i, j) in enumerate((i, j) for i in range(geom.kh) for j in range(geom.kw)):
        tap = d_patches[..., t * c_in : (t + 1) * c_in]
        span_h, span_w = geom.sh * (h_out - 1) + 1, geom.sw * (w_out - 1) + 1
        pads = [(0, 0, 0), (i, hp - i - span_h, geom.sh - 1), (j, wp - j - span_w, geom.sw - 1), (0, 0, 0)]
        tap = jax.lax.pad(tap, zero, pads)
        dx_padded = tap if dx_padded is None else dx_padded + tap
    return dx_padded[:, geom.pad_h[0] : geom.pad_h[0] + h, geom.pad_w[0] : geom.pad_w[0] + wd, :]


def _row_shift_cotangent(g: jnp.ndarray, geom: ConvGeometry, rows: int) -> jnp.ndarray:
    """The transpose of the forward's shifted sum: ``(B, H', W', O)`` -> ``(B, rows, W', kh*O)`` in
    ``operand_dtype``, block ``i`` holding ``g`` moved down by ``i`` rows (zeros elsewhere). With
    bfloat16 the blocks are padded and concatenated as ``uint16`` bits, as in :func:`_patches`."""
    g = g.astype(geom.operand_dtype)
    bf16 = jnp.dtype(geom.operand_dtype) == jnp.bfloat16
    if bf16:
        g = jax.lax.bitcast_convert_type(g, jnp.uint16)
    h_out = g.shape[1]
    blocks = [jnp.pad(g, ((0, 0), (i, rows - h_out - i), (0, 0), (0, 0))) for i in range(geom.kh)]
    dz = jnp.concatenate(blocks, axis=-1)
    return jax.lax.bitcast_convert_type(dz, jnp.bfloat16) if bf16 else dz


def _backward(geom, residuals, g):
    patches, w, x_dtype_marker, kernel_dtype_marker = residuals
    if geom.shift_rows:
        cols = _column_geometry(geom)
        dz = _row_shift_cotangent(g, geom, patches.shape[1])  # (B, Hp, W', kh*O)
        d_w = _filter_gradient(patches, dz)  # (kw*C, kh*O)
        d_x = _col2im(_matmul(dz, w, (3,), (1,)), cols)  # (B, Hp, W, C)
        d_x = d_x[:, geom.pad_h[0] : geom.pad_h[0] + geom.in_h]
        c_in, c_out = w.shape[0] // geom.kw, w.shape[1] // geom.kh
        d_kernel = jnp.transpose(d_w.reshape(geom.kw, c_in, geom.kh, c_out), (2, 0, 1, 3))
    else:
        g = g.astype(geom.operand_dtype)
        d_kernel = _filter_gradient(patches, g)  # (K, C_out)
        d_x = _col2im(_matmul(g, w, (3,), (1,)), geom)  # d patches (B, H', W', K) scattered back
        d_kernel = d_kernel.reshape(geom.kh, geom.kw, -1, d_kernel.shape[-1])
    return d_x.astype(x_dtype_marker.dtype), d_kernel.astype(kernel_dtype_marker.dtype)


conv2d_as_matmul.defvjp(_forward, _backward)


class MatmulConv(nn.Module):
    """A bias-free 2-D convolution computed by :func:`conv2d_as_matmul` (``conv_impl="matmul"``).

    Same parameter (``kernel`` ``(kh, kw, c_in, c_out)``, float32) and same result as
    ``nn.Conv(use_bias=False)`` with TensorFlow padding semantics, with the forward pass and both
    gradients as matrix products. ``dtype`` is the products' operand dtype; they accumulate in float32
    and the output ``(B, H', W', filters)`` is float32. Input ``(B, H, W, c_in)``.
    """

    filters: int
    kernel_size: tuple[int, int]
    strides: tuple[int, int] = (1, 1)
    padding: str = "SAME"
    dtype: Any = jnp.float32
    kernel_init: Callable = nn.initializers.glorot_uniform()  # Keras' default, posenet.compute.KERNEL_INIT

    @nn.compact
    def __call__(self, x: jnp.ndarray) -> jnp.ndarray:
        kh, kw = self.kernel_size
        kernel = self.param("kernel", self.kernel_init, (kh, kw, x.shape[-1], self.filters), jnp.float32)
        geom = conv_geometry(x.shape[1:3], self.kernel_size, self.strides, self.padding, self.dtype)
        return conv2d_as_matmul(x, kernel, geom)
