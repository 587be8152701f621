"""Inception v3 in Flax linen, layer for layer the network of ``keras.applications.InceptionV3``.

The architecture is written once, in :func:`inception_v3_body`, against the :class:`InceptionOps`
protocol. :class:`InceptionV3` runs it on arrays, with the layers :func:`posenet.compute.make_compute`
chose; :mod:`posenet.keras_layout` records it as Keras layers (the order of Keras' weight files) and
:mod:`posenet.cpu.folded` runs it with BatchNorm folded (inference). One description drives them all.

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
from typing import Any, Optional, Protocol, Sequence, TypeVar, runtime_checkable

import flax.linen as nn
import jax.numpy as jnp

from posenet.compute import KERNEL_INIT, Compute, make_compute, resolve_dtype

__all__ = ["BN_EPSILON", "BN_MOMENTUM", "FEATURE_CHANNELS", "MIN_INPUT_SIZE", "ConvBN", "InceptionOps",
           "InceptionV3", "classifier", "global_average_pool", "inception_v3_body", "resolve_dtype",
           "scaled_filters"]

# Keras defaults that the pretrained weights were trained with.
BN_EPSILON = 1e-3
BN_MOMENTUM = 0.99
MIN_INPUT_SIZE = 75  # keras.applications.InceptionV3 refuses smaller inputs
FEATURE_CHANNELS = 2048  # channels of mixed10 at width 1.0

T = TypeVar("T")


@runtime_checkable
class InceptionOps(Protocol[T]):
    """The operations :func:`inception_v3_body` is written against, on values of type ``T``.

    ``T`` is whatever the implementer computes on: arrays ``(B, H, W, C)`` NHWC (training, and inference
    with folded weights), graph node indices (:mod:`posenet.keras_layout`) or nothing (a recorder of the
    layers). ``filters`` are the width-1.0 channel counts; the implementer scales them by its width
    multiplier (:func:`scaled_filters`). The shapes below are those of the array implementers.
    """

    def conv(self, x: T, filters: int, kh: int, kw: int, strides: tuple[int, int] = (1, 1),
             padding: str = "SAME") -> T:
        """The next convolution (``ConvBN_{i}``, counted in call order): ``Conv2D(use_bias=False)`` ->
        ``BatchNormalization(scale=False)`` -> ReLU, ``(B, H, W, C_in)`` -> ``(B, H', W', filters')``,
        TensorFlow padding (``"SAME"`` only with stride 1)."""
        ...

    def max_pool(self, x: T) -> T:
        """3x3 stride-2 "valid" max pool: ``(B, H, W, C)`` -> ``(B, (H - 3) // 2 + 1, (W - 3) // 2 + 1, C)``."""
        ...

    def pooled_conv(self, x: T, filters: int) -> T:
        """The mixed blocks' pool branch: 3x3 stride-1 "same" average pool (padding excluded from the
        mean), then the next 1x1 :meth:`conv`: ``(B, H, W, C_in)`` -> ``(B, H, W, filters')``."""
        ...

    def concat(self, xs: Sequence[T]) -> T:
        """Concatenation on the channel axis, in the given order: ``(B, H, W, C_k)`` -> ``(B, H, W, sum C_k)``."""
        ...


def scaled_filters(filters: int, width: float) -> int:
    """Channels of a layer that has ``filters`` channels in Inception v3, at width multiplier ``width``."""
    return max(1, int(round(filters * width)))


def inception_v3_body(ops: InceptionOps[T], x: T) -> T:
    """The convolutional part of Inception v3 (Keras' ``InceptionV3`` up to ``mixed10``), on ``ops``.

    For an input ``(B, H, W, 3)`` the result has ``2048 * width`` channels and spatial size
    ``((H - 75) // 32 + 1)``-ish (8x8 at 299, 5x5 at 224, 1x1 at 75). The stages below call ``ops`` in
    Keras' creation order, which names the convolutions (``ConvBN_{i}``) and orders the Keras graph;
    their channel counts are at width 1.0, their spatial sizes at 299x299.
    """
    x = _stem(ops, x)
    for pool_filters in (32, 64, 64):  # mixed0, mixed1, mixed2 (35x35 at 299)
        x = _block_35(ops, x, pool_filters)
    x = _reduction_17(ops, x)  # mixed3
    for inner in (128, 160, 160, 192):  # mixed4 .. mixed7 (17x17)
        x = _block_17(ops, x, inner)
    x = _reduction_8(ops, x)  # mixed8
    for _ in range(2):  # mixed9, mixed10 (8x8)
        x = _block_8(ops, x)
    return x


def _stem(ops: InceptionOps[T], x: T) -> T:
    """Five convolutions and two max pools: ``(B, 299, 299, 3)`` -> ``(B, 35, 35, 192)``."""
    x = ops.conv(x, 32, 3, 3, strides=(2, 2), padding="VALID")
    x = ops.conv(x, 32, 3, 3, padding="VALID")
    x = ops.conv(x, 64, 3, 3)
    x = ops.max_pool(x)
    x = ops.conv(x, 80, 1, 1, padding="VALID")
    x = ops.conv(x, 192, 3, 3, padding="VALID")
    return ops.max_pool(x)


def _block_35(ops: InceptionOps[T], x: T, pool_filters: int) -> T:
    """mixed0 .. mixed2: 1x1, 5x5, double 3x3 and pool branches; ``64 + 64 + 96 + pool_filters`` channels."""
    b1 = ops.conv(x, 64, 1, 1)
    b5 = ops.conv(x, 48, 1, 1)
    b5 = ops.conv(b5, 64, 5, 5)
    b3 = ops.conv(x, 64, 1, 1)
    b3 = ops.conv(b3, 96, 3, 3)
    b3 = ops.conv(b3, 96, 3, 3)
    bp = ops.pooled_conv(x, pool_filters)
    return ops.concat([b1, b5, b3, bp])


def _reduction_17(ops: InceptionOps[T], x: T) -> T:
    """mixed3: grid reduction 35x35 -> 17x17, ``384 + 96 + C_in`` channels."""
    b3 = ops.conv(x, 384, 3, 3, strides=(2, 2), padding="VALID")
    bd = ops.conv(x, 64, 1, 1)
    bd = ops.conv(bd, 96, 3, 3)
    bd = ops.conv(bd, 96, 3, 3, strides=(2, 2), padding="VALID")
    bp = ops.max_pool(x)
    return ops.concat([b3, bd, bp])


def _block_17(ops: InceptionOps[T], x: T, inner: int) -> T:
    """mixed4 .. mixed7: factorised 7x7 blocks with ``inner`` inner channels; 768 channels."""
    b1 = ops.conv(x, 192, 1, 1)
    b7 = ops.conv(x, inner, 1, 1)
    b7 = ops.conv(b7, inner, 1, 7)
    b7 = ops.conv(b7, 192, 7, 1)
    bd = ops.conv(x, inner, 1, 1)
    bd = ops.conv(bd, inner, 7, 1)
    bd = ops.conv(bd, inner, 1, 7)
    bd = ops.conv(bd, inner, 7, 1)
    bd = ops.conv(bd, 192, 1, 7)
    bp = ops.pooled_conv(x, 192)
    return ops.concat([b1, b7, bd, bp])


def _reduction_8(ops: InceptionOps[T], x: T) -> T:
    """mixed8: grid reduction 17x17 -> 8x8, ``320 + 192 + C_in`` channels."""
    b3 = ops.conv(x, 192, 1, 1)
    b3 = ops.conv(b3, 320, 3, 3, strides=(2, 2), padding="VALID")
    b7 = ops.conv(x, 192, 1, 1)
    b7 = ops.conv(b7, 192, 1, 7)
    b7 = ops.conv(b7, 192, 7, 1)
    b7 = ops.conv(b7, 192, 3, 3, strides=(2, 2), padding="VALID")
    bp = ops.max_pool(x)
    return ops.concat([b3, b7, bp])


def _block_8(ops: InceptionOps[T], x: T) -> T:
    """mixed9, mixed10: expanded filter banks; ``320 + 768 + 768 + 192 = 2048`` channels."""
    b1 = ops.conv(x, 320, 1, 1)
    b3 = ops.conv(x, 384, 1, 1)
    b3 = ops.concat([ops.conv(b3, 384, 1, 3), ops.conv(b3, 384, 3, 1)])
    bd = ops.conv(x, 448, 1, 1)
    bd = ops.conv(bd, 384, 3, 3)
    bd = ops.concat([ops.conv(bd, 384, 1, 3), ops.conv(bd, 384, 3, 1)])
    bp = ops.pooled_conv(x, 192)
    return ops.concat([b1, b3, bd, bp])


class ConvBN(nn.Module):
    """``Conv2D(use_bias=False)`` -> ``BatchNormalization(scale=False)`` -> ReLU, as Keras' ``conv2d_bn``.

    Input ``(B, H, W, C_in)``; output ``(B, H', W', filters)`` in ``compute.act_dtype``. The convolution is
    ``compute``'s (:func:`posenet.compute.make_compute`); parameters and batch statistics are float32, and
    BatchNorm statistics are computed in float32 even for bfloat16.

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
    compute: Compute = make_compute("xla")
    pooled: bool = False

    @nn.compact
    def __call__(self, x: jnp.ndarray, train: bool) -> jnp.ndarray:
        if self.pooled and (tuple(self.kernel_size), tuple(self.strides)) != ((1, 1), (1, 1)):
            raise ValueError("pooled=True needs a 1x1 stride-1 convolution")
        x = self.compute.conv(self.filters, self.kernel_size, self.strides, self.padding)(x)
        if self.pooled:
            x = self.compute.avg_pool(x)
        x = nn.BatchNorm(
            use_running_average=not train,
            momentum=BN_MOMENTUM,
            epsilon=BN_EPSILON,
            use_scale=False,
            dtype=self.compute.act_dtype,
            param_dtype=jnp.float32,
            name="bn",
        )(x)
        return nn.relu(x)


@dataclasses.dataclass
class _FlaxOps:
    """:class:`InceptionOps` on arrays, creating ``ConvBN_{i}`` submodules of the calling module."""

    width: float
    compute: Compute
    train: bool
    count: int = 0

    def conv(self, x, filters, kh, kw, strides=(1, 1), padding="SAME", pooled=False):
        name = f"ConvBN_{self.count}"
        self.count += 1
        filters = scaled_filters(filters, self.width)
        return ConvBN(filters, (kh, kw), strides, padding, self.compute, pooled, name=name)(x, self.train)

    def max_pool(self, x):
        return self.compute.max_pool(x)

    def pooled_conv(self, x, filters):
        return self.conv(x, filters, 1, 1, pooled=True)

    def concat(self, xs):
        return jnp.concatenate(xs, axis=-1)


def global_average_pool(x: jnp.ndarray) -> jnp.ndarray:
    """``(B, h, w, C)`` -> ``(B, C)`` float32: the mean over the feature map (Keras' ``avg`` pooling)."""
    return jnp.mean(x.astype(jnp.float32), axis=(1, 2))


def classifier(num_classes: int, compute: Compute) -> nn.Dense:
    """Keras' ``predictions`` layer: ``Dense(num_classes)`` computing in ``compute.act_dtype`` (logits,
    no softmax), to be called on ``(B, 2048 * width)`` features in ``compute.dtype``."""
    return nn.Dense(num_classes, dtype=compute.act_dtype, param_dtype=jnp.float32, kernel_init=KERNEL_INIT,
                    name="predictions")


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
        returned array is float32. Which layers compute in it is the :class:`posenet.compute.Compute`'s
        choice (``dtype`` and ``act_dtype``).
      conv_impl: ``"xla"``, ``"matmul"`` or ``"auto"`` (the default), resolved when the network is
        traced (:func:`posenet.compute.make_compute`). A performance option only.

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
        compute = make_compute(self.conv_impl, self.width, self.dtype)
        x = inception_v3_body(_FlaxOps(self.width, compute, train), images.astype(compute.act_dtype))
        if self.include_top:
            x = classifier(self.num_classes, compute)(global_average_pool(x).astype(compute.dtype))
        elif self.pooling == "avg":
            x = global_average_pool(x)
        elif self.pooling == "max":
            x = jnp.max(x, axis=(1, 2))
        return x.astype(jnp.float32)
