"""An inference-only forward pass of a trained PoseNet, faster on XLA:CPU than ``apply(train=False)``.

:func:`make_inference_fn` turns a :class:`posenet.steps.TrainState` into ``fn(images) -> predictions``
with the values of :func:`posenet.steps.inference_step` (up to float rounding), computed differently:
BatchNorm folded into the convolutions once, outside jit, and the convolutions run on the kernels
``convolutions`` names (:data:`CONVOLUTIONS`: Eigen, Winograd, matrix products or ``lax.conv``; see
:func:`posenet.cpu.folded.resolve_convolutions`).

Nothing is written twice: the backbone is :func:`posenet.inception.inception_v3_body` on
:class:`posenet.cpu.folded.FoldedOps`, and the head and the read-out are the training model's own
(:class:`posenet.heads.PoseHead`, :func:`posenet.heads.read_out`). Measurements:
docs/2026-12-cpu-performance.md ("Inference").
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp

from posenet.cpu.folded import CONVOLUTIONS, FoldedOps, JitWithOptions, Plan, fold_backbone, make_plan
from posenet.heads import PoseHead, read_out
from posenet.inception import InceptionV3, classifier, global_average_pool, inception_v3_body
from posenet import steps
from posenet.model import pose_head

__all__ = ["CONVOLUTIONS", "make_inference_fn"]


def _features(plan: Plan, backbone: InceptionV3, weights: dict, images: jnp.ndarray) -> jnp.ndarray:
    """The folded backbone on ``images`` ``(B, S, S, 3)``: ``(B, F)`` float32 features, as
    :class:`InceptionV3` returns them with the top or with ``pooling="avg"``."""
    x = inception_v3_body(FoldedOps(plan, weights["backbone"]), images.astype(plan.act_dtype))
    x = global_average_pool(x)
    if backbone.include_top:
        top = classifier(backbone.num_classes, plan.compute)
        x = top.apply({"params": weights["predictions"]}, x.astype(plan.operand_dtype)).astype(jnp.float32)
    return x


def _foldable(model: Any) -> bool:
    """Whether ``model`` is a PoseNet on an :class:`InceptionV3` that returns ``(B, F)`` features."""
    backbone = getattr(model, "backbone", None)
    return isinstance(backbone, InceptionV3) and (
        backbone.pooling == "avg" if not backbone.include_top else backbone.pooling in (None, "avg"))


def make_inference_fn(state: Any, convolutions: str = "auto") -> Callable[[jnp.ndarray], dict[str, jnp.ndarray]]:
    """A jitted ``fn(images)`` with the values of ``posenet.steps.inference_step(state, images)``.

    ``state``: a :class:`posenet.steps.TrainState` whose model is a :class:`posenet.model.PoseNet` on an
    :class:`InceptionV3` backbone; its :attr:`~posenet.steps.TrainState.eval_variables` (the EMA
    parameters when ``state.ema_decay > 0``) are folded once, here. ``images`` float32 ``(B, S, S, 3)``,
    prepared. Returns ``{"pred_motor" (B, 8), "pred_position" (B, 3), "pred_orientation" (B, 4)}`` float32
    in the target (normalised) space, as :func:`posenet.steps.inference_step`. Later changes to ``state``
    are not seen. ``convolutions``: the kernels (:data:`CONVOLUTIONS`); the training config's
    ``model.conv_impl`` does not enter, since all kernels give the same values up to rounding.
    Another backbone: the jitted reference itself.
    """
    model = getattr(state.apply_fn, "__self__", None)
    if not _foldable(model):
        reference = jax.jit(steps.inference_step)
        return lambda images: reference(state, images)
    backbone = model.backbone
    variables = state.eval_variables
    params, stats = variables["params"], variables["batch_stats"]
    plan = make_plan(backbone, params["backbone"], convolutions)
    weights = {"backbone": fold_backbone(params["backbone"], stats["backbone"], plan),
               "head": {name: value for name, value in params.items() if name != "backbone"}}
    if backbone.include_top:
        weights["predictions"] = params["backbone"]["predictions"]
    head: PoseHead = pose_head(model)
    lam = state.lam

    def run(weights, images):
        features = _features(plan, backbone, weights, images)
        return read_out(head.apply({"params": weights["head"]}, features, train=False), lam)

    jitted = JitWithOptions(run, plan.jit_options)
    return lambda images: jitted(weights, images)
