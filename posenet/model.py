"""Pose regression networks: ``PoseNet(backbone, head)``, an Inception v3 backbone and a pose head.

The heads themselves (``"paper"``, ``"pooled"``, ``"baseline"``; the last layer ``"motor"`` or ``"pose"``)
and the read-out of their outputs are :mod:`posenet.heads`, which inference applies too; their names are
re-exported here. :func:`build_posenet` builds the network from ``config.model``; :func:`fast_init`
initialises it without compiling ``init``.
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from posenet.compute import make_compute, resolve_dtype
from posenet.heads import (BASELINE_HIDDEN, HEADS, MOTOR_SIZE, OUTPUTS, PAPER_HIDDEN, UNCERTAINTIES, Output,
                           PoseHead, WithVariance, head_outputs, outputs_to_motor, outputs_to_pose,
                           outputs_to_pose_raw, pose_outputs, read_out)
from posenet.inception import InceptionV3

__all__ = ["BASELINE_HIDDEN", "HEADS", "MOTOR_SIZE", "OUTPUTS", "PAPER_HIDDEN", "UNCERTAINTIES", "Output",
           "PoseHead", "PoseNet", "WithVariance", "build_posenet", "fast_init", "head_outputs", "outputs_to_motor",
           "outputs_to_pose", "outputs_to_pose_raw", "pose_head", "pose_outputs", "read_out"]


class PoseNet(nn.Module):
    """Backbone + pose head.

    Attributes:
      backbone: an :class:`InceptionV3` (or any module ``(images, train) -> (B, F)`` features). The
        ``"paper"`` head expects it with ``include_top=True`` (features = logits); ``"pooled"`` and
        ``"baseline"`` expect ``include_top=False, pooling="avg"``; :func:`build_posenet` sets this up.
      head: ``"paper"``, ``"pooled"`` or ``"baseline"`` (see :class:`posenet.heads.PoseHead`).
      dropout: dropout rate on the head's input features (all heads; 0 disables; the authors used none).
      dtype: compute dtype of the head's dense layers (parameters and outputs float32).
      outputs: the last layer, ``"auto"`` (the head's own), ``"motor"`` (8) or ``"pose"`` (3 + 4); see
        :func:`head_outputs`.
      uncertainty: ``"none"`` or ``"motor_variance"`` (a learned log-variance per motor coefficient; the
        outputs are then a :class:`posenet.heads.WithVariance`).

    ``__call__(images (B, S, S, 3), train)`` -> :class:`cga.Motor` with coeffs ``(B, 8)`` float32 (motor
    outputs), or ``(t (B, 3), q (B, 4))`` float32 (pose outputs). In training mode, dropout needs the
    ``"dropout"`` rng and ``batch_stats`` must be mutable. The head's layers are ``PoseNet``'s own
    (``hidden``, ``motor``, ...: the :class:`PoseHead` shares its scope).
    """

    backbone: nn.Module
    head: str = "paper"
    dropout: float = 0.0
    dtype: Any = jnp.float32
    outputs: str = "auto"
    uncertainty: str = "none"

    def setup(self):
        self.pose_head = pose_head(self)
        nn.share_scope(self, self.pose_head)

    def __call__(self, images: jnp.ndarray, train: bool) -> Output:
        head_outputs(self.head, self.outputs)  # unknown names fail before the backbone runs
        features = self.backbone(images, train=train)
        if features.ndim != 2:
            raise ValueError(
                f"the backbone must return (B, F) features, got shape {features.shape}: build InceptionV3 "
                "with include_top=True (paper head) or pooling='avg' (pooled/baseline heads)"
            )
        return self.pose_head(features, train)


def pose_head(model: PoseNet) -> PoseHead:
    """The (unbound) :class:`PoseHead` of ``model``: its head, outputs, dropout and dtype."""
    return PoseHead(head=model.head, outputs=model.outputs, dropout=model.dropout, dtype=model.dtype,
                    uncertainty=model.uncertainty)


def build_posenet(model_config: Any) -> PoseNet:
    """A :class:`PoseNet` from ``config.model`` (fields ``width``, ``head``, ``outputs``, ``uncertainty``,
    ``dropout``, ``dtype``,
    ``num_classes`` and ``conv_impl``, see :class:`posenet.inception.InceptionV3`); the backbone keeps
    its classifier for the ``"paper"`` head only. The head computes in the dtype of the backbone's
    classifier, ``act_dtype`` of :func:`posenet.compute.make_compute`."""
    head = model_config.head
    head_outputs(head, str(model_config.outputs))  # the names checked (posenet.heads) before anything is built
    width, dtype = float(model_config.width), resolve_dtype(model_config.dtype)
    paper = head == "paper"
    backbone = InceptionV3(
        include_top=paper,
        pooling=None if paper else "avg",
        num_classes=int(model_config.num_classes),
        width=width,
        dtype=dtype,
        conv_impl=model_config.conv_impl,
    )
    head_dtype = make_compute(model_config.conv_impl, width, dtype).act_dtype
    return PoseNet(backbone=backbone, head=head, dropout=float(model_config.dropout), dtype=head_dtype,
                   outputs=str(model_config.outputs), uncertainty=str(model_config.uncertainty))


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
