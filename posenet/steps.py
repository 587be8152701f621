"""Training state, optimiser, and the jit-able train and eval steps.

Batches are dicts of arrays (built by ``datasets.streams``):

- ``"image"`` float32 ``(B, S, S, 3)``, preprocessed;
- ``"motor"`` float32 ``(B, 8)``: the label motor of the (normalised) position and orientation;
- ``"target_position"`` float32 ``(B, 3)``: the normalised position (what the network regresses);
- ``"orientation"`` float32 ``(B, 4)``: unit quaternion ``(w, x, y, z)``, camera-to-world;
- optionally ``"mask"`` float32 ``(B,)`` (1 real frame, 0 padding): padded frames do not count;
- optionally ``"points"`` float32 ``(B, K, 3)`` (world points the frame observes, target space),
  ``"points_valid"`` ``(B, K)`` and ``"intrinsics"`` ``(B, 4)``: read by ``config.loss = "reprojection"``,
  and by :func:`eval_step` for the point-cloud error.
  Other keys (``"position"``, ``"image_path"``) are ignored here; pass only arrays into jit. Usage::

    state = create_train_state(jax.random.key(config.seed), config, (config.batch_size, S, S, 3))
    step = jax.jit(train_step, donate_argnums=0)
    state, metrics = step(state, batch)          # metrics: dict of float32 scalars
    out = jax.jit(eval_step)(state, eval_batch)  # per-example predictions and losses
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

import flax.struct as struct
import jax
import jax.numpy as jnp
import optax

from posenet import heads
from posenet.losses import PoseLoss, make_loss
from posenet.metrics import point_cloud_error
from posenet.model import build_posenet, fast_init
from posenet.reprojection import batch_points
from posenet.weights import check_same_structure, load_keras_inception_v3


@struct.dataclass
class TrainState:
    """Everything a train step reads and writes.

    Attributes:
      step: int32 scalar, optimiser steps taken.
      params: the PoseNet parameters (``{"backbone": ..., "hidden"/"motor"/...: ...}``), float32.
      batch_stats: BatchNorm running statistics of the backbone.
      loss_params: trainable loss parameters (``{"s_t", "s_q"}`` for homoscedastic, else ``{}``).
      opt_state: optax state over ``{"model": params, "loss": loss_params}``.
      rng: PRNG key; dropout in step ``n`` uses ``fold_in(rng, n)``.
      ema_params: exponential moving average of ``params`` (same tree) when ``ema_decay > 0``, else ``{}``.
      apply_fn, tx, loss_fn, learning_rate_fn: static (not arrays): the model's ``apply``, the optimiser,
        the :class:`PoseLoss`, and the learning-rate schedule ``step -> lr``.
      ema_decay: static float, the EMA's decay per step (``config.optimizer.ema_decay``; 0 = no EMA).
      lam: static float, the 1D-Up radius of the motors (``config.lam``) that the read-out decodes with.
    """

    step: jnp.ndarray
    params: Any
    batch_stats: Any
    loss_params: Any
    opt_state: Any
    rng: jax.Array
    ema_params: Any
    apply_fn: Callable = struct.field(pytree_node=False)
    tx: optax.GradientTransformation = struct.field(pytree_node=False)
    loss_fn: PoseLoss = struct.field(pytree_node=False)
    learning_rate_fn: Callable = struct.field(pytree_node=False)
    ema_decay: float = struct.field(pytree_node=False, default=0.0)
    lam: float = struct.field(pytree_node=False, default=1.0)

    @property
    def variables(self) -> dict:
        """``{"params", "batch_stats"}`` for ``apply_fn``: the parameters being trained."""
        return {"params": self.params, "batch_stats": self.batch_stats}

    @property
    def eval_variables(self) -> dict:
        """The variables inference uses: ``ema_params`` when the EMA is on, else :attr:`variables`."""
        params = self.ema_params if self.ema_decay > 0 else self.params
        return {"params": params, "batch_stats": self.batch_stats}


def make_learning_rate_schedule(config: Any) -> optax.Schedule:
    """``lr(step) = learning_rate * max(decay_rate ** (step / decay_steps), floor_rate)`` (the exponent's
    ``floor`` if staircase).

    Reads ``config.optimizer.learning_rate``, ``.decay_steps``, ``.decay_rate``, ``.staircase``,
    ``.floor_rate`` (0 = none: the rate keeps falling; e.g. 0.1 with decay_rate 0.1 falls to a tenth at
    ``decay_steps`` and stays there); the
    notebook's schedule is ``(1e-4, 10000, 0.9, True)`` (Keras ExponentialDecay, steps = optimiser
    steps); the paper's "decay rate 0.99" is e.g. ``(1e-4, steps_per_epoch, 0.99, False)``.
    ``decay_steps <= 0`` or ``decay_rate == 1`` gives a constant rate.
    """
    opt = config.optimizer
    lr = float(opt.learning_rate)
    decay_steps = int(opt.decay_steps)
    decay_rate = float(opt.decay_rate)
    if decay_steps <= 0 or decay_rate == 1.0:
        return optax.constant_schedule(lr)
    floor_rate = float(opt.floor_rate)
    return optax.exponential_decay(
        init_value=lr, transition_steps=decay_steps, decay_rate=decay_rate, staircase=bool(opt.staircase),
        end_value=lr * floor_rate if floor_rate > 0 else None,
    )


def decays_weight(path: tuple, leaf: Any) -> bool:
    """Weight decay applies to the model's weight matrices and convolution kernels (``kernel`` leaves, ndim
    >= 2) only: not to biases, BatchNorm offsets or the loss's learned log-variances."""
    names = [getattr(k, "key", getattr(k, "name", str(k))) for k in path]
    return bool(names) and names[0] == "model" and names[-1] == "kernel" and getattr(leaf, "ndim", 0) >= 2


def make_optimizer(config: Any) -> optax.GradientTransformation:
    """Adam on :func:`make_learning_rate_schedule` with epsilon ``config.optimizer.adam_epsilon``, after
    gradient clipping by global norm when ``config.optimizer.grad_clip_norm > 0``.
    ``config.optimizer.weight_decay > 0``: decoupled weight decay (AdamW, Loshchilov & Hutter:
    ``w <- w - lr(step) * wd * w``) on the kernels of :func:`decays_weight`.

    The optimiser updates the pytree ``{"model": params, "loss": loss_params}``.
    """
    opt = config.optimizer
    clip = float(opt.grad_clip_norm)
    eps = float(opt.adam_epsilon)
    wd = float(opt.weight_decay)
    schedule = make_learning_rate_schedule(config)
    if wd > 0:
        mask = lambda tree: jax.tree_util.tree_map_with_path(decays_weight, tree)  # noqa: E731
        adam = optax.adamw(schedule, eps=eps, weight_decay=wd, mask=mask)
    else:
        adam = optax.adam(schedule, eps=eps)
    if clip > 0:
        return optax.chain(optax.clip_by_global_norm(clip), adam)
    return adam


def ema_update(ema_params: Any, params: Any, step: jnp.ndarray, decay: float) -> Any:
    """One EMA step after optimiser step ``step`` (0-based): ``ema <- d ema + (1 - d) params`` with
    ``d = min(decay, (1 + step) / (10 + step))``, the warm-up of TensorFlow's ExponentialMovingAverage
    (``num_updates``), so that the average is not dominated by the random initialisation early on."""
    step = jnp.asarray(step, jnp.float32)
    d = jnp.minimum(jnp.float32(decay), (1.0 + step) / (10.0 + step))
    return jax.tree_util.tree_map(lambda e, p: d * e + (1.0 - d) * p, ema_params, params)


def _image_shape(image_shape) -> tuple[int, int, int, int]:
    shape = tuple(int(s) for s in image_shape)
    if len(shape) == 3:
        shape = (1,) + shape
    if len(shape) != 4 or shape[-1] != 3:
        raise ValueError(f"image_shape must be (B, S, S, 3) or (S, S, 3), got {tuple(image_shape)}")
    return shape


def load_pretrained_backbone(config: Any, variables: dict) -> dict:
    """``variables`` with the backbone replaced by the Keras ImageNet weights of
    ``config.model.pretrained_weights`` (a path, a directory, or ``"imagenet"`` for ``~/.keras/models``).

    The paper head uses the file with the classifier, the others the ``_notop`` file. Needs width 1.0
    (``experiments.core.config_check`` refuses pretrained weights with another width).
    """
    model_cfg = config.model
    include_top = model_cfg.head == "paper"
    loaded = load_keras_inception_v3(
        model_cfg.pretrained_weights, include_top=include_top, num_classes=int(model_cfg.num_classes)
    )
    params = dict(variables["params"])
    stats = dict(variables["batch_stats"])
    check_same_structure(loaded["params"], params["backbone"], "pretrained backbone params")
    check_same_structure(loaded["batch_stats"], stats["backbone"], "pretrained backbone batch_stats")
    params["backbone"] = jax.tree_util.tree_map(jnp.asarray, loaded["params"])
    stats["backbone"] = jax.tree_util.tree_map(jnp.asarray, loaded["batch_stats"])
    return {"params": params, "batch_stats": stats}


def create_train_state(rng: jax.Array, config: Any, image_shape, model: Any = None) -> TrainState:
    """A fresh :class:`TrainState` for ``config`` (``config.model``, ``config.loss``, ``config.optimizer``,
    ``config.lam``, ...), with images of shape ``image_shape`` ``(B, S, S, 3)`` (or ``(S, S, 3)``).

    Parameters are initialised with :func:`posenet.model.fast_init`; the backbone is then replaced by
    the Keras ImageNet weights when ``config.model.pretrained_weights`` is set. ``model``: a
    :class:`posenet.model.PoseNet` to use instead of ``build_posenet(config.model)`` (e.g. with another
    backbone); pretrained Inception weights are then not loaded.
    """
    custom = model is not None
    model = model if custom else build_posenet(config.model)
    init_rng, state_rng = jax.random.split(rng)
    variables = fast_init(model, init_rng, _image_shape(image_shape))
    if not custom and config.model.pretrained_weights:
        variables = load_pretrained_backbone(config, variables)
    loss_fn = make_loss(config)
    loss_params = loss_fn.init_params()
    tx = make_optimizer(config)
    params = variables["params"]
    opt_state = tx.init({"model": params, "loss": loss_params})
    ema_decay = float(config.optimizer.ema_decay)  # in [0, 1); 0 = no EMA
    return TrainState(
        step=jnp.zeros((), jnp.int32),
        params=params,
        batch_stats=variables.get("batch_stats", {}),
        loss_params=loss_params,
        opt_state=opt_state,
        rng=state_rng,
        ema_params=jax.tree_util.tree_map(jnp.copy, params) if ema_decay > 0 else {},
        apply_fn=model.apply,
        tx=tx,
        loss_fn=loss_fn,
        learning_rate_fn=make_learning_rate_schedule(config),
        ema_decay=ema_decay,
        lam=float(config.lam),
    )


def _weights(batch: Mapping[str, Any], n: int) -> jnp.ndarray:
    if "mask" in batch:
        return jnp.asarray(batch["mask"], jnp.float32).reshape(n)
    return jnp.ones((n,), jnp.float32)


def _weighted_mean(x: jnp.ndarray, w: jnp.ndarray) -> jnp.ndarray:
    return jnp.sum(x * w) / jnp.maximum(jnp.sum(w), 1.0)


def train_step(state: TrainState, batch: Mapping[str, Any]) -> tuple[TrainState, dict[str, jnp.ndarray]]:
    """One optimiser step on ``batch``; jit with ``donate_argnums=0``.

    Returns the new state and float32 scalars: ``loss`` (batch mean of the per-example loss), its parts
    (``loss_motor_mse`` or ``loss_position`` / ``loss_orientation``), ``learning_rate`` (the rate this
    step used), ``grad_norm`` (global norm before clipping), and ``s_t``, ``s_q`` for homoscedastic.
    """
    images = batch["image"]
    n = images.shape[0]
    weights = _weights(batch, n)
    dropout_rng = jax.random.fold_in(state.rng, state.step)

    def objective(trainable):
        outputs, updates = state.apply_fn(
            {"params": trainable["model"], "batch_stats": state.batch_stats},
            images,
            train=True,
            rngs={"dropout": dropout_rng},
            mutable=["batch_stats"],
        )
        per_example, parts = state.loss_fn(trainable["loss"], outputs, batch)
        loss = _weighted_mean(per_example, weights)
        parts = {f"loss_{k}": _weighted_mean(v, weights) for k, v in parts.items()}
        return loss, (updates["batch_stats"], parts)

    trainable = {"model": state.params, "loss": state.loss_params}
    (loss, (batch_stats, parts)), grads = jax.value_and_grad(objective, has_aux=True)(trainable)
    updates, opt_state = state.tx.update(grads, state.opt_state, trainable)
    trainable = optax.apply_updates(trainable, updates)
    metrics = {
        "loss": loss,
        **parts,
        "learning_rate": jnp.asarray(state.learning_rate_fn(state.step), jnp.float32),
        "grad_norm": optax.tree.norm(grads),
    }
    for k, v in state.loss_params.items():
        metrics[k] = jnp.asarray(v, jnp.float32)
    ema_params = state.ema_params
    if state.ema_decay > 0:
        ema_params = ema_update(ema_params, trainable["model"], state.step, state.ema_decay)
    new_state = state.replace(
        step=state.step + 1,
        ema_params=ema_params,
        params=trainable["model"],
        batch_stats=batch_stats,
        loss_params=trainable["loss"],
        opt_state=opt_state,
    )
    return new_state, metrics


def predict(state: TrainState, images: jnp.ndarray):
    """Network outputs in inference mode (running BatchNorm statistics; the EMA parameters when
    ``state.ema_decay > 0``): a :class:`cga.Motor` or ``(t, q)``, for images ``(B, S, S, 3)``."""
    return state.apply_fn(state.eval_variables, images, train=False)


def inference_step(state: TrainState, images: jnp.ndarray) -> dict[str, jnp.ndarray]:
    """Predictions for images ``(B, S, S, 3)`` in inference mode (jit-able): ``pred_motor`` ``(B, 8)``, the
    raw network motor (a ``(t, q)`` head's output encoded with ``config.lam``); ``pred_position`` ``(B, 3)``
    and ``pred_orientation`` ``(B, 4)`` (unit, ``w >= 0``), in the target (normalised) space."""
    return heads.read_out(predict(state, images), state.lam)


def eval_step(state: TrainState, batch: Mapping[str, Any]) -> dict[str, jnp.ndarray]:
    """:func:`inference_step` on ``batch["image"]`` plus ``loss`` ``(B,)``, the per-example training loss
    (jit-able; no state change), and, when the batch has ``"points"``, ``point_sq_error`` ``(B,)``: the
    paper's point-cloud error (:func:`posenet.metrics.point_cloud_error`, target-space units squared, NaN
    for a frame without valid points, padded frames included)."""
    outputs = predict(state, batch["image"])
    per_example, _ = state.loss_fn(state.loss_params, outputs, batch)
    out = {**heads.read_out(outputs, state.lam), "loss": per_example}
    if "points" in batch:
        points, valid = batch_points(batch, "eval_step's point_sq_error", intrinsics=False)
        out["point_sq_error"] = point_cloud_error(
            out["pred_motor"], batch["target_position"], batch["orientation"], points, valid, state.lam
        )
    return out
