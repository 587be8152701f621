"""The reprojection loss against hand-computed pixel offsets, its clipping, minimum depth and gradients."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import cga
from posenet import losses, reprojection
from posenet.model import PoseNet, fast_init
from posenet.steps import create_train_state, train_step

FX, FY, CX, CY = 500.0, 400.0, 320.0, 240.0
INTRINSICS = np.array([[FX, FY, CX, CY]], np.float32)
# A camera-to-world pose that is not the identity, and its rotation matrix (columns: camera axes in world).
T = np.array([0.5, -1.0, 2.0])
Q = np.array([0.9, 0.1, -0.3, 0.2]) / np.linalg.norm([0.9, 0.1, -0.3, 0.2])
R = Rotation.from_quat(Q[[1, 2, 3, 0]]).as_matrix()


def _world(camera):
    """World points ``R c + t`` of camera-frame points ``(K, 3)`` of the pose (T, Q)."""
    return np.asarray(camera) @ R.T + T


K = 6  # points per frame in _frame: the given ones, then NaN padding (one shape keeps eager JAX fast)


def _frame(camera, valid=None):
    """A one-frame batch with the world points of ``camera`` ``(<= K, 3)`` seen from (T, Q), padded to K."""
    camera = np.asarray(camera, np.float64)
    n = len(camera)
    points = np.full((K, 3), np.nan)
    points[:n] = _world(camera)
    mask = np.zeros(K)
    mask[:n] = 1.0 if valid is None else valid
    return {
        "target_position": jnp.asarray(T[None], jnp.float32),
        "orientation": jnp.asarray(Q[None], jnp.float32),
        "motor": cga.motor_from_pose(jnp.asarray(T[None], jnp.float32), jnp.asarray(Q[None], jnp.float32), 10.0).coeffs,
        "points": jnp.asarray(points[None], jnp.float32),
        "points_valid": jnp.asarray(mask[None], jnp.float32),
        "intrinsics": jnp.asarray(INTRINSICS),
    }


def _loss(make_config, clip=100.0, min_depth=0.05):
    config = make_config(loss="reprojection")
    config.reprojection_clip_px, config.reprojection_min_depth = clip, min_depth
    return losses.make_loss(config)


def _shifted(camera_offset):
    """A (t, q) output whose camera centre is moved by ``camera_offset`` along the camera's own axes."""
    return jnp.asarray((T + R @ np.asarray(camera_offset))[None], jnp.float32), jnp.asarray(Q[None], jnp.float32)


CAMERA = [[0.3, -0.2, 2.0], [-1.0, 0.5, 4.0], [0.0, 0.0, 5.0], [2.0, 1.0, 8.0]]


def test_make_loss_reads_the_clip_and_the_minimum_depth(make_config):
    loss = _loss(make_config, clip=37.0, min_depth=0.25)
    assert (loss.name, loss.reprojection_clip_px, loss.reprojection_min_depth) == ("reprojection", 37.0, 0.25)
    assert loss.init_params() == {} and not loss.uses_motor


@pytest.mark.slow
def test_loss_is_zero_at_the_ground_truth_for_motor_and_pose_outputs(make_config):
    batch = _frame(CAMERA)
    loss = _loss(make_config)
    value, parts = loss({}, cga.Motor(batch["motor"]), batch)
    np.testing.assert_allclose(value, 0.0, atol=1e-3)  # pixels, float32 round trip through the motor
    np.testing.assert_allclose(parts["reprojection_points"], 4.0)
    # A (t, q) output: the quaternion is normalised and its sign is irrelevant.
    for scale in (1.0, 3.0, -0.5):
        value, _ = loss({}, (batch["target_position"], scale * batch["orientation"]), batch)
        np.testing.assert_allclose(value, 0.0, atol=1e-3)


@pytest.mark.slow
@pytest.mark.parametrize("axis, focal", [(0, FX), (1, FY)])
def test_a_sideways_camera_shift_moves_every_pixel_by_focal_times_shift_over_depth(make_config, axis, focal):
    # The camera moves by d along its own x (y) axis: c^ = c - d e_x, so u (v) moves by f d / Z and the
    # other coordinate stays: the L1 error of a point is f d / Z.
    d = 0.02
    batch = _frame(CAMERA)
    offset = np.zeros(3)
    offset[axis] = d
    value, parts = _loss(make_config)({}, _shifted(offset), batch)
    depths = np.array(CAMERA)[:, 2]
    np.testing.assert_allclose(value, [np.mean(focal * d / depths)], rtol=1e-3)
    np.testing.assert_allclose(parts["reprojection"], value)
    np.testing.assert_allclose(parts["position"], [d], rtol=1e-3)  # the pose losses' terms, as reported
    np.testing.assert_allclose(parts["orientation"], [0.0], atol=1e-6)


def test_errors_above_the_clip_count_as_the_clip_and_carry_no_gradient(make_config):
    # Shift d = 0.12 along x: 500 * 0.12 / 2 = 30 px (kept) and 500 * 0.12 / 0.2 = 300 px (clipped at 100).
    camera = [[0.0, 0.0, 2.0], [0.0, 0.0, 0.2]]
    batch = _frame(camera)
    loss = _loss(make_config, clip=100.0)

    def value(d):
        t = jnp.asarray(T[None], jnp.float32) + d * jnp.asarray(R[:, 0][None], jnp.float32)
        return loss({}, (t, jnp.asarray(Q[None], jnp.float32)), batch)[0][0]

    v, g = jax.jit(jax.value_and_grad(value))(0.12)
    assert float(v) == pytest.approx((30.0 + 100.0) / 2, rel=1e-4)
    # d/dd of the mean: only the kept point, 500 / 2 / 2 (points); the clipped one adds nothing.
    assert float(g) == pytest.approx(FX / 2.0 / 2.0, rel=1e-3)


def test_points_at_or_behind_the_true_camera_are_left_out(make_config):
    kept = [[0.3, -0.2, 2.0], [-1.0, 0.5, 4.0]]
    left_out = [[0.0, 0.0, -3.0], [0.5, 0.5, 0.04], [1.0, 1.0, 0.0]]  # behind, nearer than 0.05, at the centre
    loss = _loss(make_config, min_depth=0.05)
    output = _shifted([0.02, 0.0, 0.0])
    value, parts = loss({}, output, _frame(kept + left_out))
    reference, _ = loss({}, output, _frame(kept))
    np.testing.assert_allclose(parts["reprojection_points"], [2.0])
    np.testing.assert_allclose(value, reference, rtol=1e-6)
    np.testing.assert_allclose(value, [np.mean(FX * 0.02 / np.array([2.0, 4.0]))], rtol=1e-3)


@pytest.mark.slow
def test_predicted_depth_is_clamped_at_the_minimum_depth(make_config):
    # The point (1, 0, 2) is in front of the true camera; the predicted camera, 3 forward, has it at depth
    # -1: projected as if at depth 0.05, u^ - u = 500 (1 / 0.05 - 1 / 2) px (clip far away).
    batch = _frame([[1.0, 0.0, 2.0]])
    loss = _loss(make_config, clip=1e6, min_depth=0.05)
    value, _ = loss({}, _shifted([0.0, 0.0, 3.0]), batch)
    np.testing.assert_allclose(value, [FX * (1 / 0.05 - 1 / 2)], rtol=1e-4)
    grad = jax.grad(lambda t: loss({}, (t, batch["orientation"]), batch)[0].sum())(_shifted([0.0, 0.0, 3.0])[0])
    assert np.all(np.isfinite(grad))


def test_a_frame_without_usable_points_contributes_zero_and_says_so(make_config):
    batch = _frame(CAMERA[:2], valid=np.array([0.0, 0.0]))
    value, parts = _loss(make_config)({}, _shifted([0.1, 0.0, 0.0]), batch)
    assert float(value[0]) == 0.0 and float(parts["reprojection_points"][0]) == 0.0
    value, parts = _loss(make_config)({}, _shifted([0.1, 0.0, 0.0]), _frame(CAMERA[:2]))
    assert float(value[0]) > 1.0 and float(parts["reprojection_points"][0]) == 2.0


@pytest.mark.slow
def test_gradients_are_finite_at_the_ground_truth_and_away_from_it(make_config, random_batch):
    batch = random_batch(batch=4, size=75)  # its padding points hold NaN
    loss = _loss(make_config)

    def total(coeffs, t, q):  # a motor output and a (t, q) output, in one compiled gradient
        return jnp.sum(loss({}, cga.Motor(coeffs), batch)[0]) + jnp.sum(loss({}, (t, q), batch)[0])

    grad = jax.jit(jax.grad(total, argnums=(0, 1, 2)))
    exact, t, q = jnp.asarray(batch["motor"]), jnp.asarray(batch["target_position"]), jnp.asarray(batch["orientation"])
    at_truth = grad(exact, t, q)  # the L1 norm's kink
    assert all(np.all(np.isfinite(g)) for g in at_truth)
    far = jnp.asarray(np.random.default_rng(1).normal(size=(4, 8)), jnp.float32)
    away = grad(far, t + 0.05, 2.0 * q)
    assert all(np.all(np.isfinite(g)) for g in away)
    assert float(jnp.max(jnp.abs(grad(exact + 0.05, t, q)[0]))) > 0.0


@pytest.mark.slow
def test_loss_is_in_pixels_whatever_the_position_normalisation(make_config):
    # Points and positions normalised together, (x - mean) / scale: every projection is unchanged.
    batch, output = _frame(CAMERA), _shifted([0.03, -0.02, 0.1])
    mean, scale = jnp.asarray([3.0, -2.0, 1.0]), 7.0
    normalised = dict(batch, target_position=(batch["target_position"] - mean) / scale,
                      points=(batch["points"] - mean) / scale)
    loss = _loss(make_config, min_depth=0.01)
    np.testing.assert_allclose(loss({}, ((output[0] - mean) / scale, output[1]), normalised)[0],
                               loss({}, output, batch)[0], rtol=1e-4)


@pytest.mark.parametrize("head", ["paper", "pooled", "baseline"])
def test_every_head_is_decoded_to_a_unit_pose_before_projection(make_config, tiny_backbone, head):
    batch = dict(_frame(CAMERA), image=jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (1, 16, 16, 3)),
                                                   jnp.float32))
    model = PoseNet(backbone=tiny_backbone(), head=head)
    variables = fast_init(model, jax.random.key(0), batch["image"].shape)
    outputs = model.apply(variables, batch["image"], train=False)
    value, parts = _loss(make_config, clip=1e6)({}, outputs, batch)
    assert value.shape == (1,) and np.all(np.isfinite(value))
    assert set(parts) == {"reprojection", "reprojection_points", "position", "orientation"}
    # The same as projecting with the decoded pose (cga.pose_from_motor for motors, q / |q| otherwise).
    if isinstance(outputs, cga.Motor):
        t, q = cga.pose_from_motor(outputs, 10.0)
    else:
        t, q = outputs[0], outputs[1] / jnp.linalg.norm(outputs[1], axis=-1, keepdims=True)
    expected, count = reprojection.reprojection_error(
        t, q, batch["target_position"], batch["orientation"], batch["points"], batch["points_valid"],
        batch["intrinsics"], 1e6, 0.05)
    np.testing.assert_allclose(value, expected, rtol=1e-5)
    np.testing.assert_allclose(count, parts["reprojection_points"])


@pytest.mark.slow
def test_jit_and_vmap_agree_with_the_eager_loss(random_batch):
    b = random_batch(batch=4, size=16)
    args = (jnp.asarray(b["target_position"]) + 0.1, jnp.asarray(b["orientation"]), b["target_position"],
            b["orientation"], b["points"], b["points_valid"], b["intrinsics"])
    eager, _ = reprojection.reprojection_error(*args, 100.0, 0.05)
    stacked = [jnp.asarray(a).reshape((2, 2) + jnp.shape(a)[1:]) for a in args]  # (2, 2, ...)
    mapped, _ = jax.jit(jax.vmap(lambda *a: reprojection.reprojection_error(*a, 100.0, 0.05)))(*stacked)
    np.testing.assert_allclose(mapped.reshape(-1), eager, rtol=1e-5)
    assert np.all(np.asarray(eager) > 0)


def test_a_batch_without_points_is_a_clear_error(make_config):
    batch = _frame(CAMERA)
    loss = _loss(make_config)
    del batch["points"]
    with pytest.raises(ValueError, match=r"config.loss = 'reprojection' needs a dataset with per-frame points.*"
                                         r"lacks \['points'\]"):
        loss({}, cga.Motor(batch["motor"]), batch)
    batch = _frame(CAMERA)
    batch["intrinsics"] = jnp.ones((1, 3))
    with pytest.raises(ValueError, match=r"batch\['intrinsics'\] must have shape \(1, 4\)"):
        loss({}, cga.Motor(batch["motor"]), batch)


@pytest.mark.slow
def test_reprojection_fine_tunes_a_model_trained_with_the_motor_loss(make_config, random_batch, tiny_backbone):
    # Kendall & Cipolla's recipe: train with another loss, then continue with the reprojection loss on the
    # same state (same parameters and optimiser state; only the loss changes).
    batch = random_batch(batch=8, size=16)
    model = PoseNet(backbone=tiny_backbone(), head="pooled")
    state = create_train_state(jax.random.key(0), make_config(loss="motor_mse", lr=1e-2), batch["image"].shape,
                               model=model)
    step = jax.jit(train_step)
    for _ in range(20):
        state, _ = step(state, batch)
    state = state.replace(loss_fn=_loss(make_config, clip=1000.0))
    history = []
    for _ in range(15):
        state, metrics = step(state, batch)
        history.append(float(metrics["loss"]))
    assert history[-1] < 0.7 * history[0]
    assert metrics["loss_reprojection_points"] == pytest.approx(float(np.sum(batch["points_valid"]) / 8))
