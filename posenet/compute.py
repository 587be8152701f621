"""How a network computes: its convolution layers, its pools and its dtypes, chosen once.

:func:`make_compute` is the one place that turns ``config.model.conv_impl`` and ``config.model.dtype``
into a :class:`Compute`: the layers :class:`posenet.inception.InceptionV3` builds its convolutions and
pools from (it never asks which implementation it got), the dtype of the convolutions' operands
(``dtype``) and the dtype everything else computes in (``act_dtype``: BatchNorm, ReLU, the pools, the
classifier and the pose head). The implementations themselves live in :mod:`posenet.cpu`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar, Optional

import flax.linen as nn
import jax.numpy as jnp

from posenet.cpu.conv import MatmulConv, resolve_conv_impl
from posenet.cpu.pooling import avg_pool_3x3_same, max_pool_3x3_s2

KERNEL_INIT = nn.initializers.glorot_uniform()  # Keras' default for Conv2D and Dense
_DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}


def resolve_dtype(dtype: Any) -> Any:
    """``"float32"`` / ``"bfloat16"`` (or a jnp dtype) -> jnp dtype; ValueError otherwise."""
    if isinstance(dtype, str):
        if dtype not in _DTYPES:
            raise ValueError(f"model dtype must be one of {sorted(_DTYPES)}, got {dtype!r}")
        return _DTYPES[dtype]
    return dtype


@dataclasses.dataclass(frozen=True)
class Compute:
    """The layers and dtypes of one network (hashable; made by :func:`make_compute`).

    ``dtype``: the convolutions' operand dtype (the model's compute dtype); ``act_dtype``: the dtype of
    the activations between layers and of every layer but the convolutions. Parameters are float32.
    """

    dtype: Any
    act_dtype: Any
    conv_impl: ClassVar[str] = ""

    def conv(self, filters: int, kernel_size: tuple[int, int], strides: tuple[int, int], padding: str) -> nn.Module:
        """A bias-free Conv2D named ``conv`` (parameter ``kernel`` ``(kh, kw, C_in, filters)``, float32),
        created in the calling module: ``(B, H, W, C_in)`` -> ``(B, H', W', filters)``, TensorFlow padding."""
        raise NotImplementedError

    def max_pool(self, x: jnp.ndarray) -> jnp.ndarray:
        """3x3 stride-2 "valid" max pool: ``(B, H, W, C)`` -> ``(B, (H - 3) // 2 + 1, (W - 3) // 2 + 1, C)``."""
        return max_pool_3x3_s2(x)

    def avg_pool(self, x: jnp.ndarray) -> jnp.ndarray:
        """3x3 stride-1 "same" average pool, the padding excluded from the mean: ``(B, H, W, C)``, same shape."""
        return avg_pool_3x3_same(x)


@dataclasses.dataclass(frozen=True)
class XlaCompute(Compute):
    """``lax.conv`` (``flax.linen.Conv``) computing in ``dtype``; everything else in ``dtype`` too."""

    conv_impl: ClassVar[str] = "xla"

    def conv(self, filters, kernel_size, strides, padding):
        return nn.Conv(filters, kernel_size, strides=strides, padding=padding, use_bias=False, dtype=self.dtype,
                       param_dtype=jnp.float32, kernel_init=KERNEL_INIT, name="conv")


@dataclasses.dataclass(frozen=True)
class MatmulCompute(Compute):
    """Convolutions as matrix products (:class:`posenet.cpu.conv.MatmulConv`) with ``dtype`` operands
    accumulated in float32; everything else in float32 (``act_dtype``), which XLA:CPU runs natively (it
    emulates bfloat16 elementwise arithmetic with converts and would upcast a bfloat16 Dense layer)."""

    conv_impl: ClassVar[str] = "matmul"

    def conv(self, filters, kernel_size, strides, padding):
        return MatmulConv(filters, kernel_size, strides, padding, self.dtype, kernel_init=KERNEL_INIT, name="conv")


_COMPUTES = {"xla": XlaCompute, "matmul": MatmulCompute}


def make_compute(conv_impl: str = "auto", width: float = 1.0, dtype: Any = "float32",
                 backend: Optional[str] = None) -> Compute:
    """The :class:`Compute` of a network of width multiplier ``width`` computing in ``dtype``
    (``"float32"``/``"bfloat16"`` or a jnp dtype) with ``conv_impl`` (``"xla"``, ``"matmul"`` or ``"auto"``,
    resolved by :func:`posenet.cpu.conv.resolve_conv_impl` for ``backend``, default the current one)."""
    dtype = resolve_dtype(dtype)
    cls = _COMPUTES[resolve_conv_impl(conv_impl, width, backend, dtype)]
    return cls(dtype=dtype, act_dtype=jnp.float32 if cls is MatmulCompute else dtype)
