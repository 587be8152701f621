"""Pose losses: the paper's motor MSE and the PoseNet baselines' weighted losses.

All losses are per example ``(B,)``; the train step averages them over the batch (Keras' "mse").

- :func:`motor_mse`: ``mean_k (M^_k - M_k)^2`` over the 8 motor coefficients (CGA-PoseNet).
- :func:`motor_mse_sign_invariant`: ``min(mse(M^, M), mse(M^, -M))``: M and -M are the same pose.
- :func:`posenet_beta`: ``||t^ - t||_2 + beta ||q^ - q/|q| ||_2`` (Kendall et al. 2015).
- :func:`homoscedastic`: ``L_t exp(-s_t) + s_t + L_q exp(-s_q) + s_q`` with the two norms above and
  learned ``s_t``, ``s_q`` (Kendall & Cipolla 2017; initialised from the config).
- :func:`motor_variance_nll`: with a learned log-variance per coefficient (``config.model.uncertainty``),
  the motor losses become the coefficients' Gaussian NLL over 4, as beta-NLL (``config.variance_beta``).
- ``"reprojection"``: the mean clipped L1 pixel distance between the frame's points projected with the
  predicted and the ground-truth pose (Kendall & Cipolla 2017; formula, clipping and minimum depth in
  :mod:`posenet.reprojection`), in pixels.

:func:`make_loss` picks one by ``config.loss`` and adapts the network output: a motor head trained with a
position/quaternion loss (or the reprojection loss) is read out with :func:`cga.pose_from_motor`; a (t, q)
head trained with a motor loss is encoded with :func:`cga.motor_from_pose` (with ``config.lam``).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import jax
import jax.numpy as jnp

from posenet.model import Output, WithVariance, outputs_to_motor, outputs_to_pose, outputs_to_pose_raw
from posenet.reprojection import batch_points, reprojection_error

LOSSES = ("motor_mse", "motor_mse_sign_invariant", "posenet_beta", "homoscedastic", "reprojection")
MOTOR_LOSSES = ("motor_mse", "motor_mse_sign_invariant")  # the losses that train the motor coefficients


def motor_mse(pred: jnp.ndarray, target: jnp.ndarray) -> jnp.ndarray:
    """Mean squared difference of motor coefficients. ``pred``, ``target``: ``(*B, 8)`` -> ``(*B,)``."""
    return jnp.mean(jnp.square(pred - target), axis=-1)


def motor_mse_sign_invariant(pred: jnp.ndarray, target: jnp.ndarray) -> jnp.ndarray:
    """``min(motor_mse(pred, target), motor_mse(pred, -target))``, ``(*B, 8)`` -> ``(*B,)``."""
    return jnp.minimum(motor_mse(pred, target), motor_mse(pred, -target))


def motor_variance_nll(pred: jnp.ndarray, log_variance: jnp.ndarray, target: jnp.ndarray,
                       beta: float = 0.0) -> jnp.ndarray:
    """``mean_k w_k (exp(-s_k) (pred_k - target_k)^2 + s_k)``: ``(*B, 8)`` each -> ``(*B,)``.

    With ``beta = 0`` (``w = 1``) that is ``posenet.uncertainty.motor_gaussian_nll_per_frame / 4`` (the
    Gaussian NLL of the 8 coefficients with variances ``exp(s)``, without its constant), scaled so that at
    ``s = 0`` it equals :func:`motor_mse` and the paper's learning rates carry over. ``beta > 0`` weights
    each term by ``stop_gradient(exp(s_k)) ** beta`` (beta-NLL): the plain NLL lets a network buy a lower
    loss by calling hard coefficients uncertain instead of fitting them (measured: docs/uncertainty.md),
    and at ``beta = 1`` the gradient with respect to ``pred`` is exactly :func:`motor_mse`'s, while ``s``
    still moves to the log of the squared residual.
    """
    terms = jnp.exp(-log_variance) * jnp.square(pred - target) + log_variance
    if beta:
        terms = terms * jax.lax.stop_gradient(jnp.exp(beta * log_variance))
    return jnp.mean(terms, axis=-1)


def position_distance(t_pred: jnp.ndarray, t: jnp.ndarray) -> jnp.ndarray:
    """``||t^ - t||_2``, ``(*B, 3)`` -> ``(*B,)``, in the units of the targets."""
    return _safe_norm(t_pred - t)


def quaternion_distance(q_pred: jnp.ndarray, q: jnp.ndarray) -> jnp.ndarray:
    """``||q^ - q/|q| ||_2`` (PoseNet's orientation term), ``(*B, 4)`` -> ``(*B,)``; ``q^`` not normalised."""
    q_unit = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return _safe_norm(q_pred - q_unit)


def posenet_beta(t_pred, q_pred, t, q, beta: float) -> jnp.ndarray:
    """PoseNet's loss ``||t^ - t||_2 + beta ||q^ - q/|q| ||_2`` per example ``(*B,)``."""
    return position_distance(t_pred, t) + beta * quaternion_distance(q_pred, q)


def homoscedastic(t_pred, q_pred, t, q, s_t, s_q) -> jnp.ndarray:
    """Learned-weight loss ``L_t exp(-s_t) + s_t + L_q exp(-s_q) + s_q`` per example ``(*B,)``.

    ``L_t = ||t^ - t||_2``, ``L_q = ||q^ - q/|q| ||_2``; ``s_t``, ``s_q`` scalars (log variances, trained).
    """
    l_t = position_distance(t_pred, t)
    l_q = quaternion_distance(q_pred, q)
    return l_t * jnp.exp(-s_t) + s_t + l_q * jnp.exp(-s_q) + s_q


def _safe_norm(x: jnp.ndarray) -> jnp.ndarray:
    """Euclidean norm over the last axis with a finite gradient at 0 (where the norm is 0)."""
    sq = jnp.sum(jnp.square(x), axis=-1)
    nonzero = sq > 0
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, sq, 1.0)), 0.0)


@dataclasses.dataclass(frozen=True)
class PoseLoss:
    """A loss chosen by name, callable on network outputs and a batch.

    Attributes:
      name: one of :data:`LOSSES`.
      lam: 1D-Up radius (config.lam) for converting between motors and poses.
      beta: weight of the orientation term of ``posenet_beta``.
      init_s_t, init_s_q: initial log variances of ``homoscedastic``.
      reprojection_clip_px: per-point clip of ``reprojection``'s L1 pixel error (pixels, > 0).
      reprojection_min_depth: ``reprojection``'s minimum depth (target-space units, > 0).
      variance_beta: the beta of :func:`motor_variance_nll` for a learned variance (>= 0).

    The values come from a run config, which ``experiments.core.config_check`` has validated.

    ``loss(loss_params, outputs, batch)`` -> ``(per_example (B,), parts)``: ``parts`` maps names to
    per-example ``(B,)`` terms (``"position"``, ``"orientation"`` for pose losses, ``"motor_mse"`` for motor
    losses; ``"reprojection"`` (pixels), ``"reprojection_points"`` (points used) and ``"position"``,
    ``"orientation"`` for ``reprojection``). Batch keys read: ``"motor"`` ``(B, 8)`` for motor losses;
    With :class:`posenet.heads.WithVariance` outputs a motor loss is :func:`motor_variance_nll` with
    ``variance_beta`` (the sign invariant one the smaller of it against ``M`` and ``-M``), with its part
    ``"motor_nll"``, the plain NLL (``beta = 0``) over 4.
    ``"target_position"`` ``(B, 3)`` (normalised position) and ``"orientation"`` ``(B, 4)`` (wxyz) for pose
    losses and ``reprojection``, which also reads ``"points"`` ``(B, K, 3)`` (target space),
    ``"points_valid"`` ``(B, K)`` and ``"intrinsics"`` ``(B, 4)`` (``ValueError`` when they are missing).
    """

    name: str
    lam: float
    beta: float
    init_s_t: float
    init_s_q: float
    reprojection_clip_px: float
    reprojection_min_depth: float
    variance_beta: float = 1.0

    @property
    def uses_motor(self) -> bool:
        return self.name in MOTOR_LOSSES

    def init_params(self) -> dict[str, jnp.ndarray]:
        """Trainable loss parameters: ``{"s_t", "s_q"}`` (float32 scalars) for homoscedastic, else ``{}``."""
        if self.name == "homoscedastic":
            return {"s_t": jnp.asarray(self.init_s_t, jnp.float32), "s_q": jnp.asarray(self.init_s_q, jnp.float32)}
        return {}

    def __call__(
        self, loss_params: Mapping[str, jnp.ndarray], outputs: Output, batch: Mapping[str, Any]
    ) -> tuple[jnp.ndarray, dict[str, jnp.ndarray]]:
        if self.uses_motor:
            pred = outputs_to_motor(outputs, self.lam).coeffs
            target = jnp.asarray(batch["motor"], pred.dtype)
            parts = {"motor_mse": motor_mse(pred, target)}
            if isinstance(outputs, WithVariance):
                s = outputs.log_variance
                per_example = motor_variance_nll(pred, s, target, self.variance_beta)
                nll = motor_variance_nll(pred, s, target)
                if self.name == "motor_mse_sign_invariant":
                    per_example = jnp.minimum(per_example, motor_variance_nll(pred, s, -target, self.variance_beta))
                    nll = jnp.minimum(nll, motor_variance_nll(pred, s, -target))
                return per_example, {**parts, "motor_nll": nll}
            fn = motor_mse if self.name == "motor_mse" else motor_mse_sign_invariant
            return fn(pred, target), parts
        t_pred, q_pred = outputs_to_pose_raw(outputs, self.lam)
        t = jnp.asarray(batch["target_position"], t_pred.dtype)
        q = jnp.asarray(batch["orientation"], q_pred.dtype)
        parts = {"position": position_distance(t_pred, t), "orientation": quaternion_distance(q_pred, q)}
        if self.name == "reprojection":
            points, valid, intrinsics = batch_points(batch, f"config.loss = {self.name!r}")
            t_unit, q_unit = outputs_to_pose(outputs, self.lam)  # unit quaternion for either head
            per_example, count = reprojection_error(
                t_unit, q_unit, t, q, points, valid, intrinsics, self.reprojection_clip_px,
                self.reprojection_min_depth,
            )
            return per_example, {"reprojection": per_example, "reprojection_points": count, **parts}
        if self.name == "posenet_beta":
            return posenet_beta(t_pred, q_pred, t, q, self.beta), parts
        return homoscedastic(t_pred, q_pred, t, q, loss_params["s_t"], loss_params["s_q"]), parts


def make_loss(config: Any) -> PoseLoss:
    """The loss named by ``config.loss``, with ``config.lam``, ``config.beta``,
    ``config.homoscedastic_init_s_t``, ``config.homoscedastic_init_s_q``, ``config.reprojection_clip_px``
    and ``config.reprojection_min_depth``."""
    return PoseLoss(
        name=config.loss,
        lam=float(config.lam),
        beta=float(config.beta),
        init_s_t=float(config.homoscedastic_init_s_t),
        init_s_q=float(config.homoscedastic_init_s_q),
        reprojection_clip_px=float(config.reprojection_clip_px),
        reprojection_min_depth=float(config.reprojection_min_depth),
        variance_beta=float(config.variance_beta),
    )
