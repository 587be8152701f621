"""Pose regression networks: an Inception v3 backbone and one of three heads.

Heads (``PoseNet.head``):

- ``"paper"``: the authors' CGA-PoseNet head. The backbone keeps its ImageNet classifier and the head acts
  on the 1000 logits: ``Dense(2048)`` without activation, then ``Dense(8)``: the motor coefficients in the
  order ``[1, e12, e13, e14, e23, e24, e34, e1234]``. Returns a :class:`cga.Motor`.
- ``"pooled"``: global-average-pooled features (2048 at width 1), dropout, ``Dense(8)``. Returns a
  :class:`cga.Motor`.
- ``"baseline"``: PoseNet-style (Kendall et al. 2015): pooled features, ``Dense(2048)`` + ReLU, dropout,
  then ``Dense(3)`` position and ``Dense(4)`` quaternion ``(w, x, y, z)`` (not normalised). Returns
  ``(t, q)``.

The last layer can be chosen apart from the head's trunk (``PoseNet.outputs``, ``config.model.outputs``):
``"motor"`` is one ``Dense(8)``, ``"pose"`` a ``Dense(3)`` position and a ``Dense(4)`` quaternion; ``"auto"``
(the default) is each head's own (motor for ``"paper"`` and ``"pooled"``, pose for ``"baseline"``), so the
same trunk can be trained with the motor loss and with PoseNet's losses, differing only in that layer.

Raw motor outputs are not projected onto valid motors: the paper's loss is an MSE on the raw
coefficients; :func:`cga.pose_from_motor` projects when poses are read out. Positions live in the
training target space (normalised metres, see ``config.position_normalization``); the motor encodes them
with ``config.lam``.
"""

from __future__ import annotations

from typing import Any, Union

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

import cga
from posenet.conv import KERNEL_INIT, resolve_conv_impl
from posenet.inception import InceptionV3, resolve_dtype

HEADS = ("paper", "pooled", "baseline")
OUTPUTS = ("auto", "motor", "pose")
PAPER_HIDDEN = 2048  # the authors' Dense(2048) on the logits
BASELINE_HIDDEN = 2048  # PoseNet's fully connected layer before the regressors
MOTOR_SIZE = 8

Output = Union[cga.Motor, tuple[jnp.ndarray, jnp.ndarray]]


class PoseNet(nn.Module):
    """Backbone + pose head.

    Attributes:
      backbone: an :class:`InceptionV3` (or any module ``(images, train) -> (B, F)`` features). The
        ``"paper"`` head expects it with ``include_top=True`` (features = logits); ``"pooled"`` and
        ``"baseline"`` expect ``include_top=False, pooling="avg"``; :func:`build_posenet` sets this up.
      head: ``"paper"``, ``"pooled"`` or ``"baseline"``.
      dropout: dropout rate on the head's input features (all heads; 0 disables; the authors used none).
      dtype: compute dtype of the head's dense layers (parameters and outputs float32).
      outputs: the last layer, ``"auto"`` (the head's own), ``"motor"`` (8) or ``"pose"`` (3 + 4); see
        :func:`head_outputs`.

    ``__call__(images (B, S, S, 3), train)`` -> :class:`cga.Motor` with coeffs ``(B, 8)`` float32 (motor
    outputs), or ``(t (B, 3), q (B, 4))`` float32 (pose outputs). In training mode, dropout needs the ``"dropout"`` rng
    and ``batch_stats`` must be mutable.
    """

    backbone: nn.Module
    head: str = "paper"
    dropout: float = 0.0
    dtype: Any = jnp.float32
    outputs: str = "auto"

    @nn.compact
    def __call__(self, images: jnp.ndarray, train: bool) -> Output:
        if self.head not in HEADS:
            raise ValueError(f"head must be one of {HEADS}, got {self.head!r}")
        dtype = resolve_dtype(self.dtype)
        features = self.backbone(images, train=train)
        if features.ndim != 2:
            raise ValueError(
                f"the backbone must return (B, F) features, got shape {features.shape}: build InceptionV3 "
                "with include_top=True (paper head) or pooling='avg' (pooled/baseline heads)"
            )
        x = features.astype(dtype)
        if self.dropout > 0:
            x = nn.Dropout(self.dropout, deterministic=not train)(x)

        def dense(n, name):
            return nn.Dense(n, dtype=dtype, param_dtype=jnp.float32, kernel_init=KERNEL_INIT, name=name)

        if self.head == "paper":
            x = dense(PAPER_HIDDEN, "hidden")(x)
        elif self.head == "baseline":
            x = nn.relu(dense(BASELINE_HIDDEN, "hidden")(x))
            if self.dropout > 0:
                x = nn.Dropout(self.dropout, deterministic=not train)(x)
        if head_outputs(self.head, self.outputs) == "motor":
            return cga.Motor(dense(MOTOR_SIZE, "motor")(x).astype(jnp.float32))
        t = dense(3, "position")(x).astype(jnp.float32)
        q = dense(4, "orientation")(x).astype(jnp.float32)
        return t, q


def head_outputs(head: str, outputs: str = "auto") -> str:
    """The last layer of ``head`` with ``outputs``: ``"motor"`` (``Dense(8)``, named ``motor``) or ``"pose"``
    (``Dense(3)`` ``position`` and ``Dense(4)`` ``orientation``); ``"auto"`` is the head's own ("paper",
    "pooled": motor; "baseline": pose)."""
    if head not in HEADS:
        raise ValueError(f"head must be one of {HEADS}, got {head!r}")
    if outputs not in OUTPUTS:
        raise ValueError(f"outputs must be one of {OUTPUTS}, got {outputs!r}")
    if outputs != "auto":
        return outputs
    return "pose" if head == "baseline" else "motor"


def build_posenet(model_config: Any) -> PoseNet:
    """A :class:`PoseNet` from ``config.model`` (fields ``width``, ``head``, ``outputs``, ``dropout``, ``dtype``,
    ``num_classes`` and ``conv_impl``, see :class:`posenet.inception.InceptionV3`); the backbone keeps
    its classifier for the ``"paper"`` head only."""
    head = model_config.head
    if head not in HEADS:
        raise ValueError(f"config.model.head must be one of {HEADS}, got {head!r}")
    dtype = resolve_dtype(model_config.dtype)
    paper = head == "paper"
    backbone = InceptionV3(
        include_top=paper,
        pooling=None if paper else "avg",
        num_classes=int(model_config.num_classes),
        width=float(model_config.width),
        dtype=dtype,
        conv_impl=model_config.conv_impl,
    )
    # With matrix-product convolutions (XLA:CPU) the head computes in float32, as the backbone's
    # classifier does (see InceptionV3.dtype): XLA:CPU would upcast bfloat16 Dense layers anyway.
    matmul = resolve_conv_impl(backbone.conv_impl, backbone.width, dtype=dtype) == "matmul"
    head_dtype = jnp.float32 if matmul else dtype
    return PoseNet(backbone=backbone, head=head, dropout=float(model_config.dropout), dtype=head_dtype,
                   outputs=str(model_config.get("outputs", "auto")))


def outputs_to_motor(outputs: Output, lam) -> cga.Motor:
    """Network outputs as a motor: a Motor as is, ``(t, q)`` encoded with :func:`cga.motor_from_pose`."""
    if isinstance(outputs, cga.Motor):
        return outputs
    t, q = outputs
    return cga.motor_from_pose(t, q, lam)


def outputs_to_pose(outputs: Output, lam) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Network outputs as ``(t (B, 3), q (B, 4))`` with ``q`` unit and ``w >= 0``.

    A motor is read out with :func:`cga.pose_from_motor` (projection onto valid motors first); a raw
    ``(t, q)`` has ``q`` normalised and its sign fixed.
    """
    if isinstance(outputs, cga.Motor):
        return cga.pose_from_motor(outputs, lam)
    t, q = outputs
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return t, cga.canonical_quaternion(q)


def outputs_to_pose_raw(outputs: Output, lam) -> tuple[jnp.ndarray, jnp.ndarray]:
    """``(t, q)`` for the PoseNet losses: a motor is read out with :func:`cga.pose_from_motor` (unit
    ``q``, ``w >= 0``); a ``(t, q)`` head's outputs are returned as they are (``q`` not normalised, as in
    PoseNet's loss)."""
    if isinstance(outputs, cga.Motor):
        return cga.pose_from_motor(outputs, lam)
    return outputs


def _glorot_limit(shape: tuple[int, ...]) -> float:
    receptive = int(np.prod(shape[:-2])) if len(shape) > 2 else 1
    fan_in, fan_out = shape[-2] * receptive, shape[-1] * receptive
    return float(np.sqrt(6.0 / (fan_in + fan_out)))


def fast_init(model: nn.Module, rng: jax.Array, image_shape: tuple[int, ...]) -> dict:
    """Initial variables of ``model`` without compiling its ``init``.

    ``model.init`` of a full Inception v3 takes about a minute to compile on a CPU, most of it in the ~100
    separate random-number kernels. Here the variable shapes come from ``jax.eval_shape`` (no compilation)
    and the values follow Flax's/Keras' defaults for these layers, drawn from one random vector:
    ``kernel``: Glorot-uniform (limit ``sqrt(6 / (fan_in + fan_out))``, fans times the receptive field, as
    Keras' default for Conv2D and Dense); ``bias``, BatchNorm ``mean``: zeros; ``var``, ``scale``: ones.

    Args:
      model: a Flax module whose parameters are all named ``kernel``/``bias``/``scale`` and whose
        ``batch_stats`` are ``mean``/``var`` (true of :class:`PoseNet` and :class:`InceptionV3`).
      rng: PRNG key.
      image_shape: ``(B, S, S, 3)`` of the images the model is called with.

    Returns:
      ``{"params": ..., "batch_stats": ...}`` (float32 jax arrays).
    """
    shapes = jax.eval_shape(
        lambda: model.init({"params": jax.random.key(0), "dropout": jax.random.key(1)},
                           jnp.zeros(image_shape, jnp.float32), train=False)
    )
    flat, treedef = jax.tree_util.tree_flatten_with_path(shapes)
    kernel_sizes = []
    for path, leaf in flat:
        if jax.tree_util.keystr(path[-1:]) == "['kernel']":
            kernel_sizes.append(int(np.prod(leaf.shape)))
    uniform = jax.jit(jax.random.uniform, static_argnums=1)(rng, (max(1, sum(kernel_sizes)),))
    uniform = np.asarray(uniform) * 2.0 - 1.0
    leaves, offset = [], 0
    for path, leaf in flat:
        name = path[-1].key
        shape = tuple(leaf.shape)
        if name == "kernel":
            n = int(np.prod(shape))
            value = uniform[offset : offset + n].reshape(shape) * _glorot_limit(shape)
            offset += n
        elif name in ("bias", "mean"):
            value = np.zeros(shape)
        elif name in ("var", "scale"):
            value = np.ones(shape)
        else:
            raise ValueError(f"fast_init: no default initialiser for variable {jax.tree_util.keystr(path)}")
        leaves.append(jnp.asarray(value, dtype=leaf.dtype))
    return jax.tree_util.tree_unflatten(treedef, leaves)
