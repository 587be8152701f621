"""Inference kernels: Inception v3 with BatchNorm folded into its convolutions, and the kernels' choice.

Inference BatchNorm is the per-channel affine map ``x * s + (beta - mean * s)``, ``s = 1 / sqrt(var +
eps)``, so each ``ConvBN_{i}`` becomes one convolution with kernel ``kernel * s`` plus a bias, then ReLU
(:func:`fold_batchnorm`, :func:`fold_backbone`, once on the host). :class:`FoldedOps` runs
:func:`posenet.inception.inception_v3_body` on arrays with those weights, with the kernels of a
:class:`Plan` (:func:`make_plan`; the choice: :func:`resolve_convolutions`). :func:`record_layers` lists
the body's convolutions by running it on a recorder. Measurements: docs/2026-12-cpu-performance.md
("Inference").
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from posenet.compute import Compute, make_compute, resolve_dtype
from posenet.cpu import winograd
from posenet.cpu.conv import conv2d_as_matmul, conv_geometry
from posenet.cpu.pooling import avg_pool_3x3_same, max_pool_3x3_s2
from posenet.inception import BN_EPSILON, InceptionV3, inception_v3_body

CONVOLUTIONS = ("auto", "eigen", "winograd", "matmul", "xla")
# XLA:CPU's YNNPACK library kept for the matrix products only, so that the convolutions run on XLA's
# Eigen kernels (option "eigen"; this jaxlib's default also gives YNNPACK the convolutions and reductions).
EIGEN_COMPILER_OPTIONS = (("xla_cpu_experimental_ynn_fusion_type", "LIBRARY_FUSION_TYPE_INDIVIDUAL_DOT"),)
WINOGRAD_MIN_CHANNELS = 64  # Winograd for 3x3 stride-1 convolutions with at least this many inputs


@dataclasses.dataclass(frozen=True)
class Layer:
    """One convolution of :func:`inception_v3_body`, as the body calls it (static)."""

    index: int  # i of ConvBN_{i}
    kh: int
    kw: int
    strides: tuple[int, int]
    padding: str
    pooled: bool
    in_channels: int = 0  # C_in of its kernel (set by :func:`make_plan`)

    @property
    def pointwise(self) -> bool:
        return (self.kh, self.kw, self.strides) == (1, 1, (1, 1))


class _Recorder:
    """:class:`posenet.inception.InceptionOps` on no data (``None``): records the convolutions' settings."""

    def __init__(self):
        self.layers: list[Layer] = []

    def conv(self, x, filters, kh, kw, strides=(1, 1), padding="SAME", pooled=False):
        self.layers.append(Layer(len(self.layers), kh, kw, tuple(strides), padding, pooled))

    def max_pool(self, x):
        return None

    def pooled_conv(self, x, filters):
        return self.conv(x, filters, 1, 1, pooled=True)

    def concat(self, xs):
        return None


def record_layers() -> list[Layer]:
    """Inception v3's convolutions in creation order (``ConvBN_0 .. ConvBN_93``)."""
    recorder = _Recorder()
    inception_v3_body(recorder, None)
    return recorder.layers


def fold_batchnorm(kernel, bias, mean, var, epsilon: float = BN_EPSILON) -> tuple[np.ndarray, np.ndarray]:
    """``conv(x, kernel)`` -> inference BatchNorm (no scale) as one affine layer, in float64 on the host:
    ``(kernel * s, bias - mean * s)`` with ``s = 1 / sqrt(var + epsilon)`` per output channel.
    ``kernel`` ``(kh, kw, C_in, C_out)``; the others ``(C_out,)``. Returns float32 arrays."""
    s = 1.0 / np.sqrt(np.asarray(var, np.float64) + epsilon)
    k = np.asarray(kernel, np.float64) * s
    b = np.asarray(bias, np.float64) - np.asarray(mean, np.float64) * s
    return k.astype(np.float32), b.astype(np.float32)


@dataclasses.dataclass(frozen=True)
class Plan:
    """Static settings of the folded backbone (hashable, closed over by the jitted function).

    ``compute``: the dtypes (:func:`posenet.compute.make_compute` of the kernels' ``conv_impl``):
    ``compute.dtype`` the convolutions' operands, ``compute.act_dtype`` the activations between layers.
    """

    layers: tuple[Layer, ...]
    compute: Compute
    use_winograd: bool
    compiler_options: tuple[tuple[str, str], ...] = ()  # XLA options of the jitted network

    @property
    def conv_impl(self) -> str:
        """``"matmul"`` (:func:`posenet.cpu.conv.conv2d_as_matmul`) or ``"xla"`` (``lax.conv``)."""
        return self.compute.conv_impl

    @property
    def operand_dtype(self) -> Any:
        return jnp.dtype(self.compute.dtype)

    @property
    def act_dtype(self) -> Any:
        return jnp.dtype(self.compute.act_dtype)

    @property
    def jit_options(self) -> Optional[dict[str, str]]:
        """``compiler_options`` as :func:`jax.jit` takes them (None: the defaults)."""
        return dict(self.compiler_options) or None


def winograd_kind(plan: Plan, layer: Layer) -> str:
    """How ``layer`` is computed under ``plan``: ``"3x3"`` (Winograd F(2x2, 3x3), stride 1 with at least
    ``WINOGRAD_MIN_CHANNELS`` inputs), ``"7x1"`` / ``"1x7"`` (F(2, 7) along H / W, stride-1 "same"), or
    ``""`` (not by Winograd)."""
    if not plan.use_winograd or layer.strides != (1, 1):
        return ""
    if (layer.kh, layer.kw) == (3, 3) and layer.in_channels >= WINOGRAD_MIN_CHANNELS:
        return "3x3"
    if (layer.kh, layer.kw) in ((7, 1), (1, 7)) and layer.padding == "SAME":
        return f"{layer.kh}x{layer.kw}"
    return ""


def fold_backbone(backbone_params: dict, backbone_stats: dict, plan: Plan) -> dict:
    """Folded weights ``{i: (kernel, bias)}`` per layer ``ConvBN_{i}`` (jax arrays), the kernels of
    Winograd layers transformed (``(16, C_in, C_out)`` or ``(8, C_in, C_out)``)."""
    folded = {}
    for layer in plan.layers:
        name = f"ConvBN_{layer.index}"
        k, b = fold_batchnorm(backbone_params[name]["conv"]["kernel"], backbone_params[name]["bn"]["bias"],
                              backbone_stats[name]["bn"]["mean"], backbone_stats[name]["bn"]["var"])
        kind = winograd_kind(plan, layer)
        if kind == "3x3":
            k = winograd.transform_kernel_3x3(k)
        elif kind:
            k = winograd.transform_kernel_1d(k)
        folded[layer.index] = (k, b)
    return jax.tree_util.tree_map(jnp.asarray, folded)


class FoldedOps:
    """:class:`posenet.inception.InceptionOps` on arrays ``(B, H, W, C)`` with folded weights.

    The pool branch (3x3 "same" average pool, padding excluded, then 1x1 conv + BN + ReLU) pools the 1x1
    convolution's output, as :class:`posenet.inception.ConvBN` does; the folded bias is added before the
    pool, which it commutes with: the pool's weights at every pixel sum to one. The 1x1 convolutions
    are one matrix product each; the others take the plan's kernels.
    """

    def __init__(self, plan: Plan, weights: dict):
        self.plan, self.weights, self.count = plan, weights, 0

    def _product(self, x, kernel):
        return jax.lax.dot_general(x.astype(self.plan.operand_dtype), kernel.astype(self.plan.operand_dtype),
                                   (((3,), (0,)), ((), ())), preferred_element_type=jnp.float32)

    def _linear(self, layer: Layer, x):
        """Folded conv of ``layer`` on ``x`` without the bias, float32 (or ``act_dtype`` with ``lax.conv``)."""
        kernel, _ = self.weights[layer.index]
        kind = winograd_kind(self.plan, layer)
        if kind == "3x3":
            return winograd.conv3x3(x, kernel, layer.padding)
        if kind:
            return winograd.conv1d_same(x, kernel, axis=1 if kind == "7x1" else 2)
        if layer.pointwise:
            return self._product(x, kernel[0, 0])
        if self.plan.conv_impl == "matmul":
            geom = conv_geometry(x.shape[1:3], (layer.kh, layer.kw), layer.strides, layer.padding,
                                 self.plan.operand_dtype)
            return conv2d_as_matmul(x, kernel, geom)
        dt = self.plan.operand_dtype
        return jax.lax.conv_general_dilated(x.astype(dt), kernel.astype(dt), layer.strides, layer.padding,
                                            dimension_numbers=("NHWC", "HWIO", "NHWC"))

    def conv(self, x, filters, kh, kw, strides=(1, 1), padding="SAME", pooled=False):
        layer = self.plan.layers[self.count]
        self.count += 1
        y = self._linear(layer, x) + self.weights[layer.index][1].astype(self.plan.act_dtype)
        if layer.pooled:
            y = avg_pool_3x3_same(y)
        return jax.nn.relu(y.astype(self.plan.act_dtype))

    def max_pool(self, x):
        return max_pool_3x3_s2(x)

    def pooled_conv(self, x, filters):
        return self.conv(x, filters, 1, 1, pooled=True)

    def concat(self, xs):
        return jnp.concatenate(xs, axis=-1)


def resolve_convolutions(convolutions: str, dtype: Any, backend: Optional[str] = None) -> str:
    """The kernels ``convolutions`` (one of :data:`CONVOLUTIONS`) stands for, for a network computing in
    ``dtype`` on ``backend`` (default ``jax.default_backend()``). The 1x1 convolutions are always one
    matrix product each; the others:

    - ``"eigen"`` (what ``"auto"`` picks for float32 on CPU): ``lax.conv`` in an executable compiled with
      XLA:CPU's YNNPACK library limited to the matrix products (:data:`EIGEN_COMPILER_OPTIONS`), so that
      the convolutions run on XLA's Eigen kernels. YNNPACK's convolutions, this jaxlib's default, are
      about 2x slower than Eigen's on Inception v3's layers, and slower than our matrix-product forms.
      A jaxlib that refuses the option compiles with its defaults instead (same values; logged once).
    - ``"winograd"``: matrix-product convolutions (:func:`posenet.cpu.conv.conv2d_as_matmul`) with
      Winograd (:mod:`posenet.cpu.winograd`, float32 only): F(2x2, 3x3) for the stride-1 3x3 convolutions
      with at least ``WINOGRAD_MIN_CHANNELS`` inputs, F(2, 7) along one axis for the 1x7 and 7x1 ones.
    - ``"matmul"`` (what ``"auto"`` picks for bfloat16 on CPU, whose AVX512-BF16 products the matrix
      form reaches): :func:`posenet.cpu.conv.conv2d_as_matmul`, no Winograd.
    - ``"xla"`` (what ``"auto"`` picks off the CPU): ``lax.conv`` with the backend's default options.

    ``"winograd"`` and ``"eigen"`` need float32 and ``"eigen"`` the CPU (ValueError otherwise).
    """
    if convolutions not in CONVOLUTIONS:
        raise ValueError(f"convolutions must be one of {CONVOLUTIONS}, got {convolutions!r}")
    on_cpu = (backend or jax.default_backend()) == "cpu"
    is_float32 = jnp.dtype(dtype) == jnp.float32
    if convolutions == "auto":
        return ("eigen" if is_float32 else "matmul") if on_cpu else "xla"
    if convolutions in ("eigen", "winograd") and not is_float32:
        raise ValueError(f"convolutions={convolutions!r} computes in float32; the network's dtype is "
                         f"{jnp.dtype(dtype).name} (use 'matmul' or 'xla')")
    if convolutions == "eigen" and not on_cpu:
        raise ValueError("convolutions='eigen' selects XLA:CPU kernels; the backend is "
                         f"{backend or jax.default_backend()!r} (use 'xla' or 'auto')")
    return convolutions


def make_plan(backbone: InceptionV3, backbone_params: dict, convolutions: str = "auto",
              backend: Optional[str] = None) -> Plan:
    """The static :class:`Plan` of ``backbone`` (its dtype) for its parameters and the kernels
    ``convolutions`` (see :func:`resolve_convolutions`)."""
    dtype = resolve_dtype(backbone.dtype)
    kernels = resolve_convolutions(convolutions, dtype, backend)
    layers = [dataclasses.replace(layer, in_channels=int(
        backbone_params[f"ConvBN_{layer.index}"]["conv"]["kernel"].shape[2])) for layer in record_layers()]
    compute = make_compute("matmul" if kernels in ("winograd", "matmul") else "xla", backbone.width, dtype)
    options = EIGEN_COMPILER_OPTIONS if kernels == "eigen" else ()
    return Plan(tuple(layers), compute, kernels == "winograd", options)


class JitWithOptions:
    """``jax.jit(fn, compiler_options=options)``, falling back to ``jax.jit(fn)`` (logged once) when this
    jaxlib refuses one of the options: XLA's option names are not stable across the versions
    ``pyproject.toml`` allows, and a missing tuning option must not stop inference."""

    def __init__(self, fn: Callable, options: Optional[dict[str, str]]):
        self._options = options
        self._fn = jax.jit(fn, compiler_options=options) if options else jax.jit(fn)
        self._plain = jax.jit(fn) if options else None

    def __call__(self, *args):
        if self._plain is None:
            return self._fn(*args)
        try:
            return self._fn(*args)
        except jax.errors.JaxRuntimeError as error:
            if not any(name in str(error) for name in self._options):
                raise
            logging.warning("posenet.forward: this jaxlib refused the XLA options %s (%s); compiling "
                            "with the defaults, which give the same values, more slowly", self._options, error)
            self._fn, self._plain = self._plain, None
            return self._fn(*args)
