"""An inference-only forward pass of a trained PoseNet, faster on XLA:CPU than ``apply(train=False)``.

:func:`make_inference_fn` turns a :class:`posenet.train.TrainState` into ``fn(images) -> predictions``
with the values of :func:`posenet.train.inference_step` (up to float rounding), computed differently:

- **BatchNorm folded** into the convolutions once, outside jit: inference BatchNorm is the per-channel
  affine map ``x * s + (beta - mean * s)``, ``s = 1 / sqrt(var + eps)``, so each layer becomes a
  convolution with kernel ``kernel * s`` plus a bias, then ReLU.
- **The pool branch** (3x3 "same" average pool, padding excluded, then 1x1 conv + BN + ReLU) pools the
  1x1 convolution's output, as :class:`posenet.inception.ConvBN` does; the folded bias is added before
  the pool, which it commutes with: the pool's weights at every pixel sum to one (the padding is left
  out of the count).
- **The convolution kernels** (``convolutions``, one of :data:`CONVOLUTIONS`; the 1x1 convolutions are
  always one matrix product each):

  - ``"eigen"`` (what ``"auto"`` picks for float32 on CPU): ``lax.conv`` in an executable compiled with
    XLA:CPU's YNNPACK library limited to the matrix products (:data:`EIGEN_COMPILER_OPTIONS`), so that
    the convolutions run on XLA's Eigen kernels. YNNPACK's convolutions, this jaxlib's default, are
    about 2x slower than Eigen's on Inception v3's layers, and slower than our matrix-product forms.
    A jaxlib that refuses the option compiles with its defaults instead (same values; logged once).
  - ``"winograd"``: matrix-product convolutions (:func:`posenet.conv.conv2d_as_matmul`) with Winograd
    (:mod:`posenet.winograd`, float32 only): F(2x2, 3x3) for the stride-1 3x3 convolutions with at
    least ``WINOGRAD_MIN_CHANNELS`` inputs, F(2, 7) along one axis for the 1x7 and 7x1 ones.
  - ``"matmul"`` (what ``"auto"`` picks for bfloat16 on CPU, whose AVX512-BF16 products the matrix form
    reaches): :func:`posenet.conv.conv2d_as_matmul`, no Winograd.
  - ``"xla"`` (what ``"auto"`` picks off the CPU): ``lax.conv`` with the backend's default options.

The architecture is not repeated: :func:`posenet.inception.inception_v3_body` runs once with recording
``ops`` to list its layers, then on arrays with the folded ones. Measurements:
docs/2026-12-cpu-performance.md ("Inference").
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

import cga
from posenet import winograd
from posenet.conv import conv_geometry, conv2d_as_matmul
from posenet.inception import BN_EPSILON, InceptionV3, inception_v3_body, resolve_dtype
from posenet.model import head_outputs, outputs_to_motor, outputs_to_pose
from posenet.pooling import avg_pool_3x3_same, max_pool_3x3_s2


@dataclasses.dataclass(frozen=True)
class _Layer:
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
    """The ``ops`` of :func:`inception_v3_body` on no data: records the convolutions' settings."""

    def __init__(self):
        self.layers: list[_Layer] = []

    def conv(self, x, filters, kh, kw, strides=(1, 1), padding="SAME", pooled=False):
        self.layers.append(_Layer(len(self.layers), kh, kw, tuple(strides), padding, pooled))

    def max_pool(self, x):
        return None

    def pooled_conv(self, x, filters):
        return self.conv(x, filters, 1, 1, pooled=True)

    def concat(self, xs):
        return None


def record_layers() -> list[_Layer]:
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
class _Plan:
    """Static settings of the folded backbone (hashable, closed over by the jitted function)."""

    layers: tuple[_Layer, ...]
    operand_dtype: Any  # the convolutions' operand dtype
    act_dtype: Any  # the dtype of activations between layers
    conv_impl: str  # "matmul" or "xla"
    use_winograd: bool
    compiler_options: tuple[tuple[str, str], ...] = ()  # XLA options of the jitted network

    @property
    def jit_options(self) -> dict[str, str] | None:
        """``compiler_options`` as :func:`jax.jit` takes them (None: the defaults)."""
        return dict(self.compiler_options) or None


CONVOLUTIONS = ("auto", "eigen", "winograd", "matmul", "xla")
# XLA:CPU's YNNPACK library kept for the matrix products only, so that the convolutions run on XLA's
# Eigen kernels (option "eigen"; this jaxlib's default also gives YNNPACK the convolutions and reductions).
EIGEN_COMPILER_OPTIONS = (("xla_cpu_experimental_ynn_fusion_type", "LIBRARY_FUSION_TYPE_INDIVIDUAL_DOT"),)
WINOGRAD_MIN_CHANNELS = 64  # Winograd for 3x3 stride-1 convolutions with at least this many inputs


def winograd_kind(plan: _Plan, layer: _Layer) -> str:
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


def fold_backbone(backbone_params: dict, backbone_stats: dict, plan: _Plan) -> dict:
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


class _FoldedOps:
    """The ``ops`` of :func:`inception_v3_body` on arrays with folded weights (see the module)."""

    def __init__(self, plan: _Plan, weights: dict):
        self.plan, self.weights, self.count = plan, weights, 0

    def _product(self, x, kernel):
        return jax.lax.dot_general(x.astype(self.plan.operand_dtype), kernel.astype(self.plan.operand_dtype),
                                   (((3,), (0,)), ((), ())), preferred_element_type=jnp.float32)

    def _linear(self, layer: _Layer, x):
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


def _dense(params: dict, x, dtype):
    """Flax ``nn.Dense(dtype=dtype)`` with float32 ``params`` ``{"kernel", "bias"}``."""
    y = jnp.dot(x.astype(dtype), params["kernel"].astype(dtype)) + params["bias"].astype(dtype)
    return y


def resolve_convolutions(convolutions: str, dtype: Any, backend: str | None = None) -> str:
    """The kernels ``convolutions`` (one of :data:`CONVOLUTIONS`) stands for, for a network computing in
    ``dtype`` on ``backend`` (default ``jax.default_backend()``): ``"auto"`` gives ``"eigen"`` for
    float32 and ``"matmul"`` for bfloat16 on CPU, ``"xla"`` elsewhere; the others are returned as they
    are, except that ``"winograd"`` and ``"eigen"`` need float32 and ``"eigen"`` the CPU (errors)."""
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
              backend: str | None = None) -> _Plan:
    """The static :class:`_Plan` of ``backbone`` (its dtype) for its parameters and the kernels
    ``convolutions`` (see the module and :func:`resolve_convolutions`)."""
    dtype = resolve_dtype(backbone.dtype)
    kernels = resolve_convolutions(convolutions, dtype, backend)
    layers = [dataclasses.replace(layer, in_channels=int(
        backbone_params[f"ConvBN_{layer.index}"]["conv"]["kernel"].shape[2])) for layer in record_layers()]
    conv_impl = "matmul" if kernels in ("winograd", "matmul") else "xla"
    act_dtype = jnp.float32 if conv_impl == "matmul" else dtype
    options = EIGEN_COMPILER_OPTIONS if kernels == "eigen" else ()
    return _Plan(tuple(layers), jnp.dtype(dtype), jnp.dtype(act_dtype), conv_impl, kernels == "winograd", options)


def _network(plan: _Plan, backbone: InceptionV3, head: str, outputs: str, head_dtype, weights: dict, images):
    """The folded PoseNet on ``images`` ``(B, S, S, 3)``: a :class:`cga.Motor` or ``(t, q)`` (float32)."""
    x = inception_v3_body(_FoldedOps(plan, weights["backbone"]), images.astype(plan.act_dtype))
    x = jnp.mean(x.astype(jnp.float32), axis=(1, 2))
    if backbone.include_top:
        x = _dense(weights["predictions"], x.astype(plan.operand_dtype), plan.act_dtype).astype(jnp.float32)
    x = x.astype(head_dtype)
    if head == "paper":
        x = _dense(weights["hidden"], x, head_dtype)
    elif head == "baseline":
        x = jax.nn.relu(_dense(weights["hidden"], x, head_dtype))
    if head_outputs(head, outputs) == "motor":
        return cga.Motor(_dense(weights["motor"], x, head_dtype).astype(jnp.float32))
    return (_dense(weights["position"], x, head_dtype).astype(jnp.float32),
            _dense(weights["orientation"], x, head_dtype).astype(jnp.float32))


def make_inference_fn(state: Any, convolutions: str = "auto") -> Callable[[jnp.ndarray], dict[str, jnp.ndarray]]:
    """A jitted ``fn(images)`` with the values of ``posenet.train.inference_step(state, images)``.

    ``state``: a :class:`posenet.train.TrainState` whose model is a :class:`posenet.model.PoseNet` on an
    :class:`InceptionV3` backbone; its :attr:`~posenet.train.TrainState.eval_variables` (the EMA
    parameters when ``state.ema_decay > 0``) are folded once, here. ``images`` float32 ``(B, S, S, 3)``,
    prepared. Returns ``{"pred_motor" (B, 8), "pred_position" (B, 3), "pred_orientation" (B, 4)}`` float32
    in the target (normalised) space, as :func:`posenet.train.inference_step`. Later changes to ``state``
    are not seen. ``convolutions``: the kernels (:data:`CONVOLUTIONS`, see the module); the training
    config's ``model.conv_impl`` does not enter, since all kernels give the same values up to rounding.
    Another backbone: the jitted reference itself.
    """
    from posenet import train as posenet_train  # train imports losses; keep this module light

    model = getattr(state.apply_fn, "__self__", None)
    backbone = getattr(model, "backbone", None)
    if not isinstance(backbone, InceptionV3) or backbone.pooling not in (None, "avg") or (
            not backbone.include_top and backbone.pooling != "avg"):
        reference = jax.jit(posenet_train.inference_step)
        return lambda images: reference(state, images)
    variables = state.eval_variables
    params, stats = variables["params"], variables["batch_stats"]
    plan = make_plan(backbone, params["backbone"], convolutions)
    weights = {name: value for name, value in params.items() if name != "backbone"}
    weights["backbone"] = fold_backbone(params["backbone"], stats["backbone"], plan)
    if backbone.include_top:
        weights["predictions"] = params["backbone"]["predictions"]
    head_dtype = resolve_dtype(model.dtype)
    lam = state.loss_fn.lam

    def run(weights, images):
        outputs = _network(plan, backbone, model.head, model.outputs, head_dtype, weights, images)
        position, orientation = outputs_to_pose(outputs, lam)
        return {"pred_motor": outputs_to_motor(outputs, lam).coeffs, "pred_position": position,
                "pred_orientation": orientation}

    jitted = _JitWithOptions(run, plan.jit_options)
    return lambda images: jitted(weights, images)


class _JitWithOptions:
    """``jax.jit(fn, compiler_options=options)``, falling back to ``jax.jit(fn)`` (logged once) when this
    jaxlib refuses one of the options: XLA's option names are not stable across the versions
    ``pyproject.toml`` allows, and a missing tuning option must not stop inference."""

    def __init__(self, fn: Callable, options: dict[str, str] | None):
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
            logging.warning("posenet.inference: this jaxlib refused the XLA options %s (%s); compiling "
                            "with the defaults, which give the same values, more slowly", self._options, error)
            self._fn, self._plain = self._plain, None
            return self._fn(*args)
