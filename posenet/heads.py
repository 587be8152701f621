"""The pose heads, once: :class:`PoseHead` (trunk and last layer) and the read-out of its outputs.

Training applies :class:`PoseHead` inside :class:`posenet.model.PoseNet` (sharing its scope, so the head's
layers are ``PoseNet``'s ``hidden``, ``motor``, ``position``, ``orientation``); inference
(:mod:`posenet.forward`) applies the same module to the folded backbone's features. Raw motor outputs
are not projected onto valid motors (the paper's loss is an MSE on the raw coefficients);
:func:`outputs_to_pose` projects when poses are read out. Positions live in the training target space
(normalised metres, see ``config.position_normalization``); the motor encodes them with ``config.lam``.
With ``uncertainty="motor_variance"`` the head also outputs a log-variance per motor coefficient
(:class:`WithVariance`; issue 26, :mod:`posenet.uncertainty`).
"""

from __future__ import annotations

from typing import Any, Union

import flax.linen as nn
import flax.struct as struct
import jax
import jax.numpy as jnp

import cga
from posenet.compute import KERNEL_INIT, resolve_dtype

HEADS = ("paper", "pooled", "baseline")
OUTPUTS = ("auto", "motor", "pose")
PAPER_HIDDEN = 2048  # the authors' Dense(2048) on the logits
BASELINE_HIDDEN = 2048  # PoseNet's fully connected layer before the regressors
MOTOR_SIZE = 8
UNCERTAINTIES = ("none", "motor_variance")


@struct.dataclass
class WithVariance:
    """Pose outputs with a learned variance: ``outputs`` (a :class:`cga.Motor` or ``(t, q)``) and
    ``log_variance`` float32 ``(B, 8)``, the natural log of each motor coefficient's variance (coefficient
    units squared, motor order), the ``Dense(8)`` named ``log_variance``."""

    outputs: Any
    log_variance: jnp.ndarray


Output = Union[cga.Motor, tuple[jnp.ndarray, jnp.ndarray], WithVariance]


def pose_outputs(outputs: Output):
    """The pose part of ``outputs``: a :class:`WithVariance`'s ``outputs``, anything else as it is."""
    return outputs.outputs if isinstance(outputs, WithVariance) else outputs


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


class PoseHead(nn.Module):
    """A pose head on backbone features: dropout, the trunk of ``head``, then the last layer of ``outputs``.

    Trunks (``head``, ``config.model.head``):

    - ``"paper"``: the authors' CGA-PoseNet head, on the backbone's 1000 ImageNet logits: ``Dense(2048)``
      (``hidden``) without activation;
    - ``"pooled"``: nothing (the global-average-pooled features, 2048 at width 1);
    - ``"baseline"``: PoseNet-style (Kendall et al. 2015): ``Dense(2048)`` (``hidden``) + ReLU, dropout.

    The last layer (``outputs``, ``config.model.outputs``, see :func:`head_outputs`): ``"motor"``, one
    ``Dense(8)``: the motor coefficients in the order ``[1, e12, e13, e14, e23, e24, e34, e1234]``;
    ``"pose"``, ``Dense(3)`` position and ``Dense(4)`` quaternion ``(w, x, y, z)`` (not normalised);
    ``"auto"`` (the default), the head's own (motor for "paper" and "pooled", pose for "baseline"), so
    the same trunk can be trained with the motor loss and with PoseNet's losses.

    Attributes: ``dropout``, the rate on the input features (and after the baseline's hidden layer; 0
    disables; the authors used none); ``dtype``, the dense layers' compute dtype (parameters and outputs
    float32); ``uncertainty`` (``config.model.uncertainty``): ``"none"``, or ``"motor_variance"``, a
    ``Dense(8)`` ``log_variance`` beside the last layer, on the trunk's features with their gradient stopped:
    the variance learns from the features without steering them, so the pose is trained as without it
    (sharing them cost the courtyard's test median 2.6 -> 4.6 m; docs/uncertainty.md).

    ``__call__(features (B, F), train)`` -> :class:`cga.Motor` with coeffs ``(B, 8)`` float32, or
    ``(t (B, 3), q (B, 4))`` float32, wrapped in :class:`WithVariance` with ``"motor_variance"``. In
    training mode, dropout needs the ``"dropout"`` rng.
    """

    head: str = "paper"
    outputs: str = "auto"
    dropout: float = 0.0
    dtype: Any = jnp.float32
    uncertainty: str = "none"

    @nn.compact
    def __call__(self, features: jnp.ndarray, train: bool) -> Output:
        last = head_outputs(self.head, self.outputs)
        dtype = resolve_dtype(self.dtype)

        def dense(n, name):
            return nn.Dense(n, dtype=dtype, param_dtype=jnp.float32, kernel_init=KERNEL_INIT, name=name)

        def dropout(x):
            return nn.Dropout(self.dropout, deterministic=not train)(x) if self.dropout > 0 else x

        x = dropout(features.astype(dtype))
        if self.head == "paper":
            x = dense(PAPER_HIDDEN, "hidden")(x)
        elif self.head == "baseline":
            x = dropout(nn.relu(dense(BASELINE_HIDDEN, "hidden")(x)))
        if last == "motor":
            out = cga.Motor(dense(MOTOR_SIZE, "motor")(x).astype(jnp.float32))
        else:
            out = dense(3, "position")(x).astype(jnp.float32), dense(4, "orientation")(x).astype(jnp.float32)
        if self.uncertainty == "none":
            return out
        if self.uncertainty != "motor_variance":
            raise ValueError(f"uncertainty must be one of {UNCERTAINTIES}, got {self.uncertainty!r}")
        features = jax.lax.stop_gradient(x)
        return WithVariance(out, dense(MOTOR_SIZE, "log_variance")(features).astype(jnp.float32))


def outputs_to_motor(outputs: Output, lam) -> cga.Motor:
    """Network outputs as a motor: a Motor as is, ``(t, q)`` encoded with :func:`cga.motor_from_pose`."""
    outputs = pose_outputs(outputs)
    if isinstance(outputs, cga.Motor):
        return outputs
    t, q = outputs
    return cga.motor_from_pose(t, q, lam)


def outputs_to_pose(outputs: Output, lam) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Network outputs as ``(t (B, 3), q (B, 4))`` with ``q`` unit and ``w >= 0``.

    A motor is read out with :func:`cga.pose_from_motor` (projection onto valid motors first); a raw
    ``(t, q)`` has ``q`` normalised and its sign fixed.
    """
    outputs = pose_outputs(outputs)
    if isinstance(outputs, cga.Motor):
        return cga.pose_from_motor(outputs, lam)
    t, q = outputs
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return t, cga.canonical_quaternion(q)


def outputs_to_pose_raw(outputs: Output, lam) -> tuple[jnp.ndarray, jnp.ndarray]:
    """``(t, q)`` for the PoseNet losses: a motor is read out with :func:`cga.pose_from_motor` (unit
    ``q``, ``w >= 0``); a ``(t, q)`` head's outputs are returned as they are (``q`` not normalised, as in
    PoseNet's loss)."""
    outputs = pose_outputs(outputs)
    if isinstance(outputs, cga.Motor):
        return cga.pose_from_motor(outputs, lam)
    return outputs


def read_out(outputs: Output, lam) -> dict[str, jnp.ndarray]:
    """The predictions of :class:`PoseHead` outputs: ``{"pred_motor" (B, 8), "pred_position" (B, 3),
    "pred_orientation" (B, 4)}`` float32 in the target space (:func:`outputs_to_motor`,
    :func:`outputs_to_pose`: unit quaternion, ``w >= 0``), and ``"pred_log_variance"`` ``(B, 8)`` for a
    :class:`WithVariance`."""
    position, orientation = outputs_to_pose(outputs, lam)
    out = {"pred_motor": outputs_to_motor(outputs, lam).coeffs, "pred_position": position,
           "pred_orientation": orientation}
    if isinstance(outputs, WithVariance):
        out["pred_log_variance"] = outputs.log_variance
    return out
