"""Inception v3 in Flax linen, layer for layer the network of ``keras.applications.InceptionV3``.

The architecture is written once, in :func:`inception_v3_body`, against a small "ops" interface
(``conv``, ``max_pool``, ``pooled_conv``, ``concat``). :class:`InceptionV3` runs it on arrays;
:mod:`posenet.keras_layout` records it as a graph of Keras layers to derive the order of the layers in
Keras' weight files. One description therefore drives both the computation and the weight mapping.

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
from typing import Any, Optional

import flax.linen as nn
import jax.numpy as jnp

from posenet.conv import KERNEL_INIT, MatmulConv, resolve_conv_impl
from posenet.pooling import avg_pool_3x3_same, max_pool_3x3_s2

# Keras defaults that the pretrained weights were trained with.
BN_EPSILON = 1e-3
BN_MOMENTUM = 0.99
MIN_INPUT_SIZE = 75  # keras.applications.InceptionV3 refuses smaller inputs
FEATURE_CHANNELS = 2048  # channels of mixed10 at width 1.0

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
                kernel_init=KERNEL_INIT,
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
      conv_impl: ``"xla"`` (``lax.conv``), ``"matmul"`` (:class:`posenet.conv.MatmulConv`: im2col and
        matrix products forward and backward; same parameters and results) or ``"auto"`` (the default:
        ``"matmul"`` on CPU in bfloat16 or from width 0.5 up, ``"xla"`` otherwise, see
        :func:`posenet.conv.resolve_conv_impl`). A performance option only.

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
                kernel_init=KERNEL_INIT,
                name="predictions",
            )(x.astype(dtype))
        elif self.pooling == "avg":
            x = jnp.mean(x.astype(jnp.float32), axis=(1, 2))
        elif self.pooling == "max":
            x = jnp.max(x, axis=(1, 2))
        return x.astype(jnp.float32)
