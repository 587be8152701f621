"""Inception v3 in Flax linen, layer for layer the network of ``keras.applications.InceptionV3``.

The architecture is written once, in :func:`inception_v3_body`, against a tiny "ops" interface
(``conv``, ``max_pool``, ``pooled_conv``, ``concat``). Two implementations use it:

- :class:`InceptionV3` (the Flax module) runs it on arrays;
- :func:`inception_v3_graph` records it as a graph of Keras-style layers (Conv2D, BatchNormalization,
  Activation, pooling, Concatenate), from which :mod:`posenet.weights` derives the order in which a
  legacy Keras HDF5 file stores the layers (Keras sorts a functional model's layers by depth, not by
  creation). One description therefore drives both the computation and the weight mapping.

Faithful to Keras: every convolution is ``Conv2D(use_bias=False)`` followed by
``BatchNormalization(scale=False, epsilon=1e-3, momentum=0.99)`` and ReLU; "same" average pooling excludes
the padding from the mean (TensorFlow semantics); the branches are concatenated in Keras' order, so the
channels of ``mixed0 .. mixed10`` line up with the Keras model's. Layout is NHWC.

Flax parameter names: the ``i``-th convolution in creation order (``i = 0 .. 93``, the order of Keras'
``conv2d``, ``conv2d_1``, ... names in a freshly built model) is the submodule ``ConvBN_{i}`` with children
``conv`` (``kernel`` ``(kh, kw, c_in, c_out)``) and ``bn`` (params ``bias``; batch_stats ``mean``,
``var``); the classifier is ``predictions`` (``kernel`` ``(2048, num_classes)``, ``bias``).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Optional, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from posenet.conv import conv2d_as_matmul, conv_geometry

# Keras defaults that the pretrained weights were trained with.
BN_EPSILON = 1e-3
BN_MOMENTUM = 0.99
MIN_INPUT_SIZE = 75  # keras.applications.InceptionV3 refuses smaller inputs
FEATURE_CHANNELS = 2048  # channels of mixed10 at width 1.0

_KERNEL_INIT = nn.initializers.glorot_uniform()  # Keras' default for Conv2D and Dense
_DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}


def resolve_dtype(dtype: Any) -> Any:
    """``"float32"`` / ``"bfloat16"`` (or a jnp dtype) -> jnp dtype; ValueError otherwise."""
    if isinstance(dtype, str):
        if dtype not in _DTYPES:
            raise ValueError(f"model dtype must be one of {sorted(_DTYPES)}, got {dtype!r}")
        return _DTYPES[dtype]
    return dtype


def scaled_filters(filters: int, width: float) -> int:
    """Channels of a layer that has ``filters`` channels in Inception v3, at width multiplier ``width``."""
    return max(1, int(round(filters * width)))


def inception_v3_body(ops: Any, x: Any) -> Any:
    """The convolutional part of Inception v3 (Keras' ``InceptionV3`` up to ``mixed10``).

    ``ops`` provides ``conv(x, filters, kh, kw, strides=(1, 1), padding="SAME")`` (conv + BN + ReLU),
    ``max_pool(x)`` (3x3, stride 2, valid), ``pooled_conv(x, filters)`` (the pool branch of the mixed
    blocks: 3x3 stride-1 "same" average pooling, padding excluded, then a 1x1 conv + BN + ReLU) and
    ``concat(list)`` (channel axis). ``filters`` are the width-1.0 channel counts; ``ops`` scales them.
    For an input ``(B, H, W, 3)`` the result has ``2048 * width`` channels and spatial size
    ``((H - 75) // 32 + 1)``-ish (8x8 at 299, 5x5 at 224, 1x1 at 75).
    """
    conv = ops.conv
    x = conv(x, 32, 3, 3, strides=(2, 2), padding="VALID")
    x = conv(x, 32, 3, 3, padding="VALID")
    x = conv(x, 64, 3, 3)
    x = ops.max_pool(x)
    x = conv(x, 80, 1, 1, padding="VALID")
    x = conv(x, 192, 3, 3, padding="VALID")
    x = ops.max_pool(x)

    # mixed0, mixed1, mixed2 (35x35 at 299): pool branch has 32, 64, 64 channels.
    for pool_filters in (32, 64, 64):
        b1 = conv(x, 64, 1, 1)
        b5 = conv(x, 48, 1, 1)
        b5 = conv(b5, 64, 5, 5)
        b3 = conv(x, 64, 1, 1)
        b3 = conv(b3, 96, 3, 3)
        b3 = conv(b3, 96, 3, 3)
        bp = ops.pooled_conv(x, pool_filters)
        x = ops.concat([b1, b5, b3, bp])

    # mixed3: grid reduction to 17x17.
    b3 = conv(x, 384, 3, 3, strides=(2, 2), padding="VALID")
    bd = conv(x, 64, 1, 1)
    bd = conv(bd, 96, 3, 3)
    bd = conv(bd, 96, 3, 3, strides=(2, 2), padding="VALID")
    bp = ops.max_pool(x)
    x = ops.concat([b3, bd, bp])

    # mixed4 .. mixed7: factorised 7x7 blocks with 128, 160, 160, 192 inner channels.
    for inner in (128, 160, 160, 192):
        b1 = conv(x, 192, 1, 1)
        b7 = conv(x, inner, 1, 1)
        b7 = conv(b7, inner, 1, 7)
        b7 = conv(b7, 192, 7, 1)
        bd = conv(x, inner, 1, 1)
        bd = conv(bd, inner, 7, 1)
        bd = conv(bd, inner, 1, 7)
        bd = conv(bd, inner, 7, 1)
        bd = conv(bd, 192, 1, 7)
        bp = ops.pooled_conv(x, 192)
        x = ops.concat([b1, b7, bd, bp])

    # mixed8: grid reduction to 8x8.
    b3 = conv(x, 192, 1, 1)
    b3 = conv(b3, 320, 3, 3, strides=(2, 2), padding="VALID")
    b7 = conv(x, 192, 1, 1)
    b7 = conv(b7, 192, 1, 7)
    b7 = conv(b7, 192, 7, 1)
    b7 = conv(b7, 192, 3, 3, strides=(2, 2), padding="VALID")
    bp = ops.max_pool(x)
    x = ops.concat([b3, b7, bp])

    # mixed9, mixed10: expanded filter banks.
    for _ in range(2):
        b1 = conv(x, 320, 1, 1)
        b3 = conv(x, 384, 1, 1)
        b3 = ops.concat([conv(b3, 384, 1, 3), conv(b3, 384, 3, 1)])
        bd = conv(x, 448, 1, 1)
        bd = conv(bd, 384, 3, 3)
        bd = ops.concat([conv(bd, 384, 1, 3), conv(bd, 384, 3, 1)])
        bp = ops.pooled_conv(x, 192)
        x = ops.concat([b1, b3, bd, bp])
    return x


CONV_IMPLS = ("xla", "matmul", "auto")


AUTO_MATMUL_MIN_WIDTH = 0.5  # "auto" on CPU: matrix products from this width multiplier up


def resolve_conv_impl(
    conv_impl: str, width: float = 1.0, backend: Optional[str] = None, dtype: Any = "float32"
) -> str:
    """``"auto"`` -> ``"matmul"`` on the CPU backend for bfloat16 compute at any width and for float32
    networks of ``width >= AUTO_MATMUL_MIN_WIDTH``, and ``"xla"`` otherwise (always off the CPU);
    ``"xla"``/``"matmul"`` are returned unchanged. ``backend`` defaults to ``jax.default_backend()``;
    ``dtype``: the compute dtype (``"float32"``/``"bfloat16"`` or a dtype).

    Measured on a 2-core AVX-512 CPU (``benchmarks/train_step.py``, train step): width 1.0 at 224x224,
    batch 8, float32: matmul 1.39-1.55 s, lax.conv 1.72-1.95 s; width 0.5 at 139x139, batch 32: about equal
    (0.87-1.0 s); width 0.25 at 139x139, batch 16 (images/s): float32 lax.conv 79, matmul 72 (with 8-96
    channels the im2col copies cost more than XLA's convolution kernels lose; with the row-shift form of
    ``posenet.conv`` about equal, 108-113 against 111-120, so ``auto`` keeps ``lax.conv`` there and the
    demo's numbers unchanged); bfloat16 matmul 94, lax.conv 51 (XLA:CPU upcasts bfloat16 convolutions
    through converts). Mixing the two per layer was slower than
    either. On GPU/TPU, ``lax.conv`` (cuDNN, ...) is the fast path.
    """
    if conv_impl not in CONV_IMPLS:
        raise ValueError(f"conv_impl must be one of {CONV_IMPLS}, got {conv_impl!r}")
    if conv_impl != "auto":
        return conv_impl
    if (backend or jax.default_backend()) != "cpu":
        return "xla"
    if resolve_dtype(dtype) == jnp.bfloat16:
        return "matmul"
    return "matmul" if width >= AUTO_MATMUL_MIN_WIDTH else "xla"


class MatmulConv(nn.Module):
    """A bias-free 2-D convolution computed as matrix products (:func:`posenet.conv.conv2d_as_matmul`).

    Same parameter (``kernel`` ``(kh, kw, c_in, c_out)``, float32) and same result as
    ``nn.Conv(use_bias=False)`` with TensorFlow padding semantics, but the forward pass and both gradients
    are matrix products: on XLA:CPU this avoids its slow convolution kernels (see
    ``benchmarks/train_step.py``). ``dtype`` is the products' operand dtype; they accumulate in float32 and
    the output ``(B, H', W', filters)`` is float32. Input ``(B, H, W, c_in)``.
    """

    filters: int
    kernel_size: tuple[int, int]
    strides: tuple[int, int] = (1, 1)
    padding: str = "SAME"
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jnp.ndarray) -> jnp.ndarray:
        kh, kw = self.kernel_size
        kernel = self.param("kernel", _KERNEL_INIT, (kh, kw, x.shape[-1], self.filters), jnp.float32)
        geom = conv_geometry(x.shape[1:3], self.kernel_size, self.strides, self.padding, resolve_dtype(self.dtype))
        return conv2d_as_matmul(x, kernel, geom)


def _pool_windows(h: int, w: int) -> tuple[int, int, list[tuple[int, int]]]:
    h_out, w_out = (h - 3) // 2 + 1, (w - 3) // 2 + 1
    return h_out, w_out, [(i, j) for i in range(3) for j in range(3)]


def _strided_window(x, i, j, h_out, w_out):
    return x[:, i : i + 2 * (h_out - 1) + 1 : 2, j : j + 2 * (w_out - 1) + 1 : 2, :]


@jax.custom_vjp
def max_pool_3x3_s2(x: jnp.ndarray) -> jnp.ndarray:
    """``MaxPooling2D((3, 3), strides=(2, 2))`` ("valid") on ``(B, H, W, C)``: the maximum of 9 strided
    slices (the same values as ``lax.reduce_window``).

    Its gradient goes, as TensorFlow's, to the first maximal element of each window (row-major). The
    backward pass finds that element's tap index (0..8, int8) per window with 9 compares, then adds the
    9 taps' shares with interior-padded adds: XLA:CPU otherwise lowers the gradient of a max
    reduce-window to a variadic argmax reduce-window over four index iotas, which it runs slowly, and a
    running "already taken" mask (the other obvious formulation) makes each tap depend on all earlier ones.
    """
    h_out, w_out, offsets = _pool_windows(x.shape[1], x.shape[2])
    y = _strided_window(x, 0, 0, h_out, w_out)
    for i, j in offsets[1:]:
        y = jnp.maximum(y, _strided_window(x, i, j, h_out, w_out))
    return y


def _max_pool_fwd(x):
    y = max_pool_3x3_s2(x)
    return y, (x, y)


def _max_pool_bwd(residuals, g):
    x, y = residuals
    h, w = x.shape[1], x.shape[2]
    h_out, w_out, offsets = _pool_windows(h, w)
    first = jnp.full(y.shape, len(offsets), jnp.int8)  # tap index of the first maximum of each window
    for t in reversed(range(len(offsets))):
        i, j = offsets[t]
        first = jnp.where(_strided_window(x, i, j, h_out, w_out) == y, jnp.int8(t), first)
    zero = jnp.zeros((), g.dtype)
    grad = None
    for t, (i, j) in enumerate(offsets):
        share = jnp.where(first == t, g, zero)
        pads = [(0, 0, 0), (i, h - (i + 2 * (h_out - 1) + 1), 1), (j, w - (j + 2 * (w_out - 1) + 1), 1), (0, 0, 0)]
        share = jax.lax.pad(share, zero, pads)
        grad = share if grad is None else grad + share
    return (grad,)


max_pool_3x3_s2.defvjp(_max_pool_fwd, _max_pool_bwd)


def _box_sum_3x3(x: jnp.ndarray) -> jnp.ndarray:
    """``(B, H, W, C)`` -> the sum over each pixel's 3x3 neighbourhood (zeros outside), same shape."""
    h, w = x.shape[1], x.shape[2]
    padded = jnp.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0)))
    total = None
    for i in range(3):
        for j in range(3):
            s = padded[:, i : i + h, j : j + w, :]
            total = s if total is None else total + s
    return total


def _inverse_counts(h: int, w: int, dtype: Any) -> jnp.ndarray:
    """``(1, h, w, 1)``: one over the number of in-image pixels of each 3x3 neighbourhood (host constant)."""
    rows = np.minimum(np.arange(h) + 1, h - 1) - np.maximum(np.arange(h) - 1, 0) + 1
    cols = np.minimum(np.arange(w) + 1, w - 1) - np.maximum(np.arange(w) - 1, 0) + 1
    return jnp.asarray((1.0 / np.outer(rows, cols)).astype(np.float32)[None, :, :, None], dtype)


@jax.custom_vjp
def avg_pool_3x3_same(x: jnp.ndarray) -> jnp.ndarray:
    """``AveragePooling2D((3, 3), strides=(1, 1), padding="same")`` on ``(B, H, W, C)``: the mean over the
    window's pixels inside the image (TensorFlow excludes the padding), as a sum of 9 shifted slices
    times per-pixel inverse counts computed on the host (a constant, not a per-step computation).

    The 3x3 box sum is its own transpose, so the gradient is ``box_sum(g * inverse_counts)``: 9 shifted
    slices again, which XLA fuses into one pass, where the autodiff transpose of the slices would be 9
    padded copies of the gradient summed afterwards."""
    return _box_sum_3x3(x) * _inverse_counts(x.shape[1], x.shape[2], x.dtype)


def _avg_pool_fwd(x):
    return avg_pool_3x3_same(x), None


def _avg_pool_bwd(_, g):
    return (_box_sum_3x3(g * _inverse_counts(g.shape[1], g.shape[2], g.dtype)),)


avg_pool_3x3_same.defvjp(_avg_pool_fwd, _avg_pool_bwd)


class ConvBN(nn.Module):
    """``Conv2D(use_bias=False)`` -> ``BatchNormalization(scale=False)`` -> ReLU, as Keras' ``conv2d_bn``.

    Input ``(B, H, W, C_in)`` in ``dtype``; output ``(B, H', W', filters)`` in ``dtype``. Parameters and
    batch statistics are float32; BatchNorm statistics are computed in float32 even for bfloat16.

    ``pooled=True`` (1x1 stride-1 only) applies the layer to the 3x3 "same" average pool of the input
    (Keras' ``AveragePooling2D`` -> ``conv2d_bn``, the mixed blocks' pool branch), computed as the pool of
    the convolution's output: a 1x1 convolution and the pool are both linear and the pool's weights do not
    depend on the channel, so the two orders give the same values (up to float rounding), and pooling
    after the convolution runs on ``filters`` instead of ``C_in`` channels (192 instead of 2048 in mixed10)
    and hands the input gradient straight from a matrix product.
    """

    filters: int
    kernel_size: tuple[int, int]
    strides: tuple[int, int] = (1, 1)
    padding: str = "SAME"
    dtype: Any = jnp.float32
    conv_impl: str = "xla"
    pooled: bool = False

    @nn.compact
    def __call__(self, x: jnp.ndarray, train: bool) -> jnp.ndarray:
        if self.pooled and (tuple(self.kernel_size), tuple(self.strides)) != ((1, 1), (1, 1)):
            raise ValueError("pooled=True needs a 1x1 stride-1 convolution")
        act_dtype = self.dtype
        if self.conv_impl == "matmul":
            # Products in ``dtype`` accumulated in float32; BatchNorm and ReLU then run in float32, which
            # XLA:CPU executes natively (it emulates bfloat16 elementwise arithmetic with converts).
            x = MatmulConv(self.filters, self.kernel_size, self.strides, self.padding, self.dtype, name="conv")(x)
            act_dtype = jnp.float32
        else:
            x = nn.Conv(
                self.filters,
                self.kernel_size,
                strides=self.strides,
                padding=self.padding,
                use_bias=False,
                dtype=self.dtype,
                param_dtype=jnp.float32,
                kernel_init=_KERNEL_INIT,
                name="conv",
            )(x)
        if self.pooled:
            x = avg_pool_3x3_same(x)
        x = nn.BatchNorm(
            use_running_average=not train,
            momentum=BN_MOMENTUM,
            epsilon=BN_EPSILON,
            use_scale=False,
            dtype=act_dtype,
            param_dtype=jnp.float32,
            name="bn",
        )(x)
        return nn.relu(x)


@dataclasses.dataclass
class _FlaxOps:
    """Runs :func:`inception_v3_body` on arrays, creating ``ConvBN_{i}`` submodules of the caller."""

    width: float
    dtype: Any
    train: bool
    conv_impl: str = "xla"
    count: int = 0

    def conv(self, x, filters, kh, kw, strides=(1, 1), padding="SAME", pooled=False):
        name = f"ConvBN_{self.count}"
        self.count += 1
        filters = scaled_filters(filters, self.width)
        layer = ConvBN(filters, (kh, kw), strides, padding, self.dtype, self.conv_impl, pooled, name=name)
        return layer(x, self.train)

    def max_pool(self, x):
        return max_pool_3x3_s2(x)

    def pooled_conv(self, x, filters):
        return self.conv(x, filters, 1, 1, pooled=True)

    def concat(self, xs):
        return jnp.concatenate(xs, axis=-1)


class InceptionV3(nn.Module):
    """Inception v3 (Szegedy et al. 2016) as ``keras.applications.InceptionV3``, in Flax.

    Attributes:
      include_top: end with global average pooling and the ``predictions`` Dense layer (logits, no
        softmax: Keras' ``classifier_activation=None``).
      pooling: without the top, ``None`` (return the last feature map), ``"avg"`` or ``"max"`` (global
        pooling). Ignored with the top (which always average-pools), as in Keras.
      num_classes: classifier outputs with the top.
      width: channel multiplier; 1.0 is Inception v3 (and the only width pretrained weights exist for).
      dtype: compute dtype, ``"float32"``/``"bfloat16"`` or a jnp dtype; parameters stay float32 and the
        returned array is float32. With ``conv_impl="xla"`` every layer computes in ``dtype``; with
        ``"matmul"`` only the convolutions' matrix products take ``dtype`` operands (accumulated in
        float32) and BatchNorm, ReLU, pooling and the classifier run in float32 (bfloat16 mixed
        precision as XLA:CPU runs it natively: it would compute a bfloat16 Dense layer in float32
        anyway, after rounding its weights to bfloat16 on every call).
      conv_impl: ``"xla"`` (``lax.conv``), ``"matmul"`` (:class:`MatmulConv`: im2col and matrix products
        forward and backward; same parameters and results) or ``"auto"`` (the default: ``"matmul"`` on
        CPU in bfloat16 or from width 0.5 up, ``"xla"`` otherwise, see :func:`resolve_conv_impl`). A performance option only (see
        benchmarks/train_step.py).

    ``__call__(images, train)``: ``images`` ``(B, H, W, 3)`` float, H, W >= 75, preprocessed as the weights
    expect (Keras' Inception preprocessing: RGB in ``[-1, 1]``); ``train`` selects batch statistics (and
    updates ``batch_stats``, which must then be mutable) instead of the running averages. Returns
    ``(B, num_classes)`` logits with the top, ``(B, 2048 * width)`` pooled features, or the
    ``(B, h, w, 2048 * width)`` feature map.
    """

    include_top: bool = True
    pooling: Optional[str] = None
    num_classes: int = 1000
    width: float = 1.0
    dtype: Any = jnp.float32
    conv_impl: str = "auto"

    @nn.compact
    def __call__(self, images: jnp.ndarray, train: bool) -> jnp.ndarray:
        if images.ndim != 4 or images.shape[-1] != 3:
            raise ValueError(f"InceptionV3 expects images (B, H, W, 3), got shape {images.shape}")
        if min(images.shape[1:3]) < MIN_INPUT_SIZE:
            raise ValueError(
                f"InceptionV3 needs H, W >= {MIN_INPUT_SIZE} (as Keras), got {images.shape[1:3]}"
            )
        if self.pooling not in (None, "avg", "max"):
            raise ValueError(f"pooling must be None, 'avg' or 'max', got {self.pooling!r}")
        dtype = resolve_dtype(self.dtype)
        conv_impl = resolve_conv_impl(self.conv_impl, self.width, dtype=dtype)
        ops = _FlaxOps(self.width, dtype, train, conv_impl)
        act_dtype = jnp.float32 if conv_impl == "matmul" else dtype  # see ConvBN
        x = inception_v3_body(ops, images.astype(act_dtype))
        if self.include_top:
            x = jnp.mean(x.astype(jnp.float32), axis=(1, 2))
            x = nn.Dense(
                self.num_classes,
                dtype=act_dtype,
                param_dtype=jnp.float32,
                kernel_init=_KERNEL_INIT,
                name="predictions",
            )(x.astype(dtype))
        elif self.pooling == "avg":
            x = jnp.mean(x.astype(jnp.float32), axis=(1, 2))
        elif self.pooling == "max":
            x = jnp.max(x, axis=(1, 2))
        return x.astype(jnp.float32)


# ----------------------------------------------------------------------------------------------------
# The same network as a graph of Keras layers (for the legacy-HDF5 layer order).


@dataclasses.dataclass(frozen=True)
class GraphNode:
    """One Keras layer of the recorded graph.

    ``kind``: "input", "conv", "bn", "relu", "max_pool", "avg_pool", "concat", "global_pool", "dense".
    ``inputs``: indices of the parent nodes, in call order. ``flax_path``: the Flax module path of the
    weights (e.g. ``("ConvBN_3", "conv")``), empty for layers without weights. ``shapes``: shapes of the
    weights in Keras' storage order (Conv2D: kernel; BatchNormalization(scale=False): beta, moving_mean,
    moving_variance; Dense: kernel, bias). ``channels``: output channels.
    """

    kind: str
    inputs: tuple[int, ...]
    channels: int
    flax_path: tuple[str, ...] = ()
    shapes: tuple[tuple[int, ...], ...] = ()


@dataclasses.dataclass
class _GraphOps:
    width: float
    nodes: list = dataclasses.field(default_factory=list)
    count: int = 0

    def add(self, node: GraphNode) -> int:
        self.nodes.append(node)
        return len(self.nodes) - 1

    def conv(self, x, filters, kh, kw, strides=(1, 1), padding="SAME"):
        c_in = self.nodes[x].channels
        c = scaled_filters(filters, self.width)
        name = f"ConvBN_{self.count}"
        self.count += 1
        x = self.add(GraphNode("conv", (x,), c, (name, "conv"), ((kh, kw, c_in, c),)))
        x = self.add(GraphNode("bn", (x,), c, (name, "bn"), ((c,), (c,), (c,))))
        return self.add(GraphNode("relu", (x,), c))

    def max_pool(self, x):
        return self.add(GraphNode("max_pool", (x,), self.nodes[x].channels))

    def avg_pool(self, x):
        return self.add(GraphNode("avg_pool", (x,), self.nodes[x].channels))

    def pooled_conv(self, x, filters):
        return self.conv(self.avg_pool(x), filters, 1, 1)

    def concat(self, xs):
        return self.add(GraphNode("concat", tuple(xs), sum(self.nodes[i].channels for i in xs)))


def inception_v3_graph(
    include_top: bool = True, num_classes: int = 1000, width: float = 1.0
) -> tuple[list[GraphNode], int]:
    """Record :func:`inception_v3_body` (+ the top) as Keras layers. Returns ``(nodes, output_index)``."""
    ops = _GraphOps(width)
    x = ops.add(GraphNode("input", (), 3))
    x = inception_v3_body(ops, x)
    if include_top:
        c = ops.nodes[x].channels
        x = ops.add(GraphNode("global_pool", (x,), c))
        x = ops.add(
            GraphNode("dense", (x,), num_classes, ("predictions",), ((c, num_classes), (num_classes,)))
        )
    return ops.nodes, x


def keras_layer_order(nodes: Sequence[GraphNode], output: int) -> list[int]:
    """The order of ``model.layers`` that Keras gives this graph (and writes into legacy HDF5 files).

    Keras (``keras.src.ops.function.map_graph``, inherited from Keras 2's network mapping) walks the graph
    depth-first from the output, numbering each layer when first reached (parents in call order), sets a
    layer's depth to the longest path to the output, and lists layers by decreasing depth, ties broken by
    that traversal number. Reproduced here for a graph without shared layers.
    """
    traversal: dict[int, int] = {}
    post_order: list[int] = []
    done: set[int] = set()

    # Iterative version of the recursive DFS: number on entry, emit after all parents.
    stack: list[tuple[int, int]] = [(output, 0)]
    while stack:
        node, next_parent = stack.pop()
        if next_parent == 0:
            if node in done:
                continue
            traversal.setdefault(node, len(traversal))
        parents = nodes[node].inputs
        if next_parent < len(parents):
            stack.append((node, next_parent + 1))
            parent = parents[next_parent]
            if parent not in done:
                stack.append((parent, 0))
        else:
            done.add(node)
            post_order.append(node)

    depth: dict[int, int] = {}
    for node in reversed(post_order):
        d = depth.setdefault(node, 0)
        for parent in nodes[node].inputs:
            depth[parent] = max(d + 1, depth.get(parent, 0))
    return sorted(post_order, key=lambda n: (-depth[n], traversal[n]))

