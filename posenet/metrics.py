"""Pose errors: the field's standard ones, the paper-compatible ones, and their summaries.

Standard (what to report and compare with other methods):

- position error ``||t^ - t||_2`` (metres, camera centres in world coordinates);
- rotation error ``2 arccos(|<q^, q>|)`` (degrees): the geodesic angle of ``R^ R^T``, the same for ``q`` and
  ``-q`` (computed as ``2 atan2(|v|, |w|)`` of the relative quaternion, accurate for small angles).

Paper-compatible (for comparison with the CGA-PoseNet paper's tables ONLY; always label them so): a
re-implementation of the evaluation in the authors' notebook, step for step, in G(4,0)
(:func:`paper_compatible_errors`). A 10 degree rotation error is 10 degrees standard and 5 degrees
paper-compatible.

Point-cloud error (the paper's check at the end of its section 5, Figure 8): :func:`point_cloud_error`.

Summaries: median, mean, 25/75/95th percentiles and the share of frames within (0.25 m, 2 deg),
(0.5 m, 5 deg), (5 m, 10 deg) and (10 m, 10 deg) (the last is the paper's).
"""

from __future__ import annotations

from typing import Optional, Sequence

import jax.numpy as jnp
import numpy as np

import cga
from posenet.reprojection import camera_points

THRESHOLDS = ((0.25, 2.0), (0.5, 5.0), (5.0, 10.0), (10.0, 10.0))  # (metres, degrees)
PERCENTILES = (25, 75, 95)
_E4 = 4  # index of e4 in the 16-component multivector order


# ---------------------------------------------------------------------------------------------------
# Standard errors


def position_error(t_pred, t) -> jnp.ndarray:
    """``||t^ - t||_2`` per frame: ``(*B, 3)`` x ``(*B, 3)`` -> ``(*B,)``, units of the input (metres)."""
    return jnp.linalg.norm(jnp.asarray(t_pred) - jnp.asarray(t), axis=-1)


def rotation_error(q_pred, q) -> jnp.ndarray:
    """Geodesic angle ``2 arccos(|<q^, q>|)`` in degrees per frame, ``(*B, 4)`` x ``(*B, 4)`` -> ``(*B,)``.

    Quaternions ``(w, x, y, z)``, normalised here; invariant to the sign of either. In ``[0, 180]``.
    """
    q_pred = jnp.asarray(q_pred)
    q = jnp.asarray(q, q_pred.dtype)
    q_pred = q_pred / jnp.linalg.norm(q_pred, axis=-1, keepdims=True)
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    conj = q * jnp.asarray([1.0, -1.0, -1.0, -1.0], q.dtype)
    rel = cga.quaternion_product(conj, q_pred)
    return jnp.degrees(2.0 * jnp.arctan2(jnp.linalg.norm(rel[..., 1:], axis=-1), jnp.abs(rel[..., 0])))


# ---------------------------------------------------------------------------------------------------
# Paper-compatible errors


def notebook_rotor_from_quaternion(q) -> jnp.ndarray:
    """The authors' map ``(w, x, y, z) -> w + x e13 + y e23 + z e12`` as motor coefficients ``(*B, 8)``
    ``[w, z, x, 0, y, 0, 0, 0]``; not normalised (as in the notebook). Not an algebra isomorphism: only
    for reproducing the notebook's labels."""
    q = jnp.asarray(q)
    w, x, y, z = (q[..., i] for i in range(4))
    zero = jnp.zeros_like(w)
    return jnp.stack([w, z, x, zero, y, zero, zero, zero], axis=-1)


def _rotor_as_stored(q, rotor_convention: str) -> jnp.ndarray:
    q = jnp.asarray(q)
    if rotor_convention == "notebook":
        return notebook_rotor_from_quaternion(q)
    if rotor_convention == "cga":
        # cga's map normalises; scale back so the rotor carries |q| as the notebook's does.
        return cga.rotor_from_quaternion(q).coeffs * jnp.linalg.norm(q, axis=-1, keepdims=True)
    raise ValueError(f"rotor_convention must be 'cga' or 'notebook', got {rotor_convention!r}")


def _scalar(x) -> jnp.ndarray:
    return x[..., 0]


def _sandwich_origin(m16) -> jnp.ndarray:
    origin = jnp.zeros(m16.shape, m16.dtype).at[..., _E4].set(1.0)
    return cga.geometric_product(cga.geometric_product(m16, origin), cga.reverse(m16))


def _decode(y16, x_gt, lam, decode: str) -> jnp.ndarray:
    vec = y16[..., 1:4]
    if decode == "ground_truth_norm":
        x2 = jnp.sum(jnp.square(x_gt), axis=-1, keepdims=True)
        return vec * (lam * lam + x2) / (2.0 * lam)
    if decode == "exact":
        return lam * vec / (1.0 + y16[..., _E4 : _E4 + 1])
    raise ValueError(f"decode must be 'ground_truth_norm' or 'exact', got {decode!r}")


def paper_compatible_errors(
    pred_motor,
    position,
    orientation,
    lam,
    decode: str = "ground_truth_norm",
    rotor_convention: str = "cga",
) -> dict[str, jnp.ndarray]:
    """The authors' notebook evaluation, step for step. FOR COMPARISON WITH THE PAPER ONLY.

    1. the ground-truth motor ``M = T_t R(q)`` with ``R(q)`` built from the quaternion *as stored* (not
       normalised), either with this project's rotor map (default; the one our labels use) or with the
       notebook's map ``w + x e13 + y e23 + z e12`` (``rotor_convention="notebook"``, for networks trained
       on the notebook's labels); the predicted motor normalised as ``M^ / sqrt(<M^ M^~>_0)`` (ignores
       the ``e1234`` part of ``M^ M^~``);
    2. ``S = M^ e4 M^~``, ``T = M e4 M~`` decoded to points, by default as the notebook's ``down1D(S, x)``
       does, with the *ground-truth* ``|x|^2``: ``s = S[e1..e3] (lam^2 + |x|^2) / (2 lam)``; or exactly
       (``decode="exact"``: ``s = lam S[e1..e3] / (1 + S[e4])``);
    3. position error: the *mean over the three axes* of ``|t - s|`` (not the L2 norm, not the L1 sum);
    4. rotors ``R^ = T_s~ M^``, ``R = T_t~ M`` and the rotation error ``arccos(<R R^~>_0)`` in degrees,
       the argument clipped to ``[-1, 1]``, without absolute value: half the geodesic angle for nearby
       rotations, and up to 180 degrees for the double cover's other sign.

    Args:
      pred_motor: ``(B, 8)`` raw network motors (or :class:`cga.Motor`), motor order, in the coordinates
        the labels were encoded in.
      position: ``(B, 3)`` ground-truth positions in the same coordinates (metres when no position
        normalisation is used, as in the paper).
      orientation: ``(B, 4)`` ground-truth quaternions ``(w, x, y, z)`` as stored (not normalised here).
      lam: the 1D-Up radius of the labels.
      decode: ``"ground_truth_norm"`` (the notebook: ``down1D`` with the ground-truth ``|x|^2``) or
        ``"exact"``.
      rotor_convention: ``"cga"`` (this project's quaternion -> rotor map, which our labels use) or
        ``"notebook"`` (``w + x e13 + y e23 + z e12``, for motors trained on the notebook's labels).

    Returns:
      ``{"position": (B,) mean over axes of |t - s| (units of position), "rotation": (B,) degrees,
      arccos(<R R^~>_0)}``.
    """
    pred = pred_motor.coeffs if isinstance(pred_motor, cga.Motor) else jnp.asarray(pred_motor)
    position = jnp.asarray(position, pred.dtype)
    orientation = jnp.asarray(orientation, pred.dtype)
    lam = jnp.asarray(lam, pred.dtype)

    rotor = cga.Motor(_rotor_as_stored(orientation, rotor_convention))
    m_real = (cga.translator(position, lam) @ rotor).to_multivector()
    m_pred = cga.Motor(pred).to_multivector()
    m_pred = m_pred / jnp.sqrt(_scalar(cga.geometric_product(m_pred, cga.reverse(m_pred))))[..., None]

    s = _decode(_sandwich_origin(m_pred), position, lam, decode)
    t = _decode(_sandwich_origin(m_real), position, lam, decode)
    pos_err = jnp.mean(jnp.abs(t - s), axis=-1)

    r_pred = cga.geometric_product(cga.reverse(cga.translator(s, lam).to_multivector()), m_pred)
    r_real = cga.geometric_product(cga.reverse(cga.translator(t, lam).to_multivector()), m_real)
    c = _scalar(cga.geometric_product(r_real, cga.reverse(r_pred)))
    rot_err = jnp.degrees(jnp.arccos(jnp.clip(c, -1.0, 1.0)))
    return {"position": pos_err, "rotation": rot_err}


# ---------------------------------------------------------------------------------------------------
# Point-cloud error


def point_cloud_error(pred_motor, position, orientation, points, points_valid, lam) -> jnp.ndarray:
    """The paper's point-cloud check (end of section 5, Figure 8): where the predicted pose puts what the
    camera sees, as a mean squared distance per frame.

    The frame's points are expressed in the ground-truth camera frame, ``c = R^T (p - t)``, lifted with
    :func:`cga.up`, moved by the ground-truth motor ``M = T_t R`` (:func:`cga.motor_from_pose`) and by the
    predicted ``M^``, each normalised with :meth:`cga.Motor.normalize` (sandwich ``M X M~``), brought back
    with :func:`cga.down` (the three steps are :meth:`cga.Motor.apply`); the error is
    ``mean_k |down(M^ up(c_k) M^~) - down(M up(c_k) M~)|^2`` over the valid points. ``down(M up(c) M~)``
    is the world point ``p`` exactly when ``t = 0``; otherwise the translator moves points through the
    1D-Up sphere and it differs from ``p`` by the method's distortion, of order ``|t| |c|^2 / lam^2`` (as
    in the paper's own check). For a pure translation error ``d`` the
    error is ``|d|^2`` up to the same order.

    Args:
      pred_motor: ``(*B, 8)`` predicted motors (raw network output or :class:`cga.Motor`), target space.
      position: ``(*B, 3)`` ground-truth camera centres, target space.
      orientation: ``(*B, 4)`` ground-truth camera-to-world quaternions ``(w, x, y, z)``.
      points: ``(*B, K, 3)`` world points the frames observe, target space.
      points_valid: ``(*B, K)``, 1 real point, 0 padding.
      lam: the 1D-Up radius of the motors (``config.lam``).

    Returns:
      ``(*B,)`` mean squared distance, target-space units squared (m^2 without position normalisation);
      NaN where a frame has no valid point.
    """
    pred = pred_motor.coeffs if isinstance(pred_motor, cga.Motor) else jnp.asarray(pred_motor)
    position = jnp.asarray(position, pred.dtype)
    orientation = jnp.asarray(orientation, pred.dtype)
    valid = jnp.asarray(points_valid) > 0
    points = jnp.where(valid[..., None], jnp.asarray(points, pred.dtype), 0.0)  # padding may hold anything
    camera = camera_points(points, position, orientation)  # (*B, K, 3)

    def moved(coeffs) -> jnp.ndarray:  # down(M up(c) M~), M normalised, one motor per frame
        return cga.Motor(coeffs[..., None, :]).normalize().apply(camera, lam)

    truth = moved(cga.motor_from_pose(position, orientation, lam).coeffs)
    sq = jnp.sum(jnp.square(moved(pred) - truth), axis=-1)
    count = jnp.sum(valid, axis=-1)
    total = jnp.sum(jnp.where(valid, sq, 0.0), axis=-1)
    return jnp.where(count > 0, total / jnp.maximum(count, 1), jnp.nan)


# ---------------------------------------------------------------------------------------------------
# Summaries


def threshold_key(metres: float, degrees: float) -> str:
    """Summary key of a threshold pair, e.g. ``within_0.25m_2deg``."""
    return f"within_{metres:g}m_{degrees:g}deg"


def summarize(
    position_errors,
    rotation_errors,
    mask: Optional[np.ndarray] = None,
    thresholds: Sequence[tuple[float, float]] = THRESHOLDS,
    percentiles: Sequence[float] = PERCENTILES,
) -> dict[str, float]:
    """Summary statistics of per-frame errors (host side, numpy).

    Args:
      position_errors, rotation_errors: ``(N,)`` per-frame errors (metres, degrees; standard or
        paper-compatible: label the result accordingly).
      mask: optional ``(N,)``, 1 for real frames, 0 for padding (dropped from every statistic).
      thresholds: ``(metres, degrees)`` pairs; a frame counts when both errors are within (``<=``).
      percentiles: extra percentiles to report.

    Returns:
      ``{"count", "nonfinite", "position_median", "position_mean", "position_p25", ...,
      "rotation_median", ..., "within_0.25m_2deg", ...}``. Non-finite errors (failed predictions) count
      as infinitely wrong: they are reported in ``"nonfinite"``, enter the percentiles as ``inf`` and the
      means as ``inf``, and never fall within a threshold.
    """
    p = np.asarray(position_errors, np.float64).reshape(-1)
    r = np.asarray(rotation_errors, np.float64).reshape(-1)
    if p.shape != r.shape:
        raise ValueError(f"position errors {p.shape} and rotation errors {r.shape} differ in length")
    if mask is not None:
        keep = np.asarray(mask).reshape(-1) > 0
        if keep.shape != p.shape:
            raise ValueError(f"mask has {keep.shape[0]} entries for {p.shape[0]} frames")
        p, r = p[keep], r[keep]
    if p.size == 0:
        raise ValueError("no frames to summarise (empty input or everything masked)")
    bad = ~(np.isfinite(p) & np.isfinite(r))
    p = np.where(np.isfinite(p), p, np.inf)
    r = np.where(np.isfinite(r), r, np.inf)
    out: dict[str, float] = {"count": float(p.size), "nonfinite": float(bad.sum())}
    for name, e in (("position", p), ("rotation", r)):
        out[f"{name}_median"] = float(np.median(e))
        out[f"{name}_mean"] = float(np.mean(e))
        for q in percentiles:
            with np.errstate(invalid="ignore"):  # interpolating between infinities gives NaN
                value = float(np.percentile(e, q))
            out[f"{name}_p{q:g}"] = np.inf if np.isnan(value) else value
    for metres, degrees in thresholds:
        out[threshold_key(metres, degrees)] = float(np.mean((p <= metres) & (r <= degrees)))
    return out
