"""Optimiser schedule and clipping, train and eval steps."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from posenet import losses
from posenet.model import PoseNet
from posenet.steps import (
    create_train_state,
    ema_update,
    eval_step,
    make_learning_rate_schedule,
    make_optimizer,
    predict,
    train_step,
)


def test_notebook_schedule_decays_by_ten_percent_every_ten_thousand_steps(make_config):
    lr = make_learning_rate_schedule(make_config(lr=1e-4, decay_steps=10000, decay_rate=0.9, staircase=True))
    np.testing.assert_allclose([lr(0), lr(9999), lr(10000), lr(25000)], [1e-4, 1e-4, 9e-5, 8.1e-5], rtol=1e-5)


def test_smooth_schedule_expresses_the_papers_decay_rate(make_config):
    lr = make_learning_rate_schedule(make_config(lr=1e-4, decay_steps=100, decay_rate=0.99, staircase=False))
    np.testing.assert_allclose([lr(50), lr(300)], [1e-4 * 0.99**0.5, 1e-4 * 0.99**3], rtol=1e-5)
    constant = make_learning_rate_schedule(make_config(lr=3e-4, decay_steps=0))
    assert float(constant(10**6)) == pytest.approx(3e-4)


def test_floor_rate_holds_the_rate_once_the_decay_reaches_it(make_config):
    lr = make_learning_rate_schedule(make_config(lr=1e-3, decay_steps=150, decay_rate=0.1, staircase=False,
                                                 floor_rate=0.1))
    np.testing.assert_allclose([lr(0), lr(75), lr(150), lr(151), lr(10**5)],
                               [1e-3, 1e-3 * 0.1**0.5, 1e-4, 1e-4, 1e-4], rtol=1e-5)


def test_gradient_clipping_bounds_the_gradient_seen_by_adam(make_config):
    # One huge gradient, then a small opposite one. Without clipping Adam's momentum keeps moving along
    # the huge one; with clipping at norm 1 both have norm 1 and the second step reverses direction.
    params = jnp.zeros(2)
    g1, g2 = jnp.array([600.0, 800.0]), jnp.array([-0.6, -0.8])

    def second_update(tx):
        state = tx.init(params)
        _, state = tx.update(g1, state, params)
        update, _ = tx.update(g2, state, params)
        return np.asarray(update)

    plain = second_update(make_optimizer(make_config(lr=1e-3)))
    clipped = second_update(make_optimizer(make_config(lr=1e-3, grad_clip_norm=1.0)))
    assert np.all(plain < 0) and np.all(clipped > 0)


@pytest.mark.parametrize("eps", [1e-7, 1.0])
def test_adam_epsilon_is_the_configs(make_config, eps):
    # Adam's first step is -lr * g / (|g| + eps) (bias-corrected moments g and g^2): -lr / (1 + eps) at g = 1.
    params = jnp.zeros(1)
    tx = make_optimizer(make_config(lr=1e-2, adam_epsilon=eps))
    update, _ = tx.update(jnp.ones(1), tx.init(params), params)
    np.testing.assert_allclose(update, [-1e-2 / (1.0 + eps)], rtol=1e-4)


@pytest.mark.slow
def test_weight_decay_shrinks_kernels_only_by_lr_times_decay(make_config):
    params = {
        "model": {"conv": {"kernel": jnp.full((3, 3, 2, 4), 2.0)}, "bn": {"bias": jnp.full((4,), 2.0)},
                  "head": {"kernel": jnp.full((4, 8), 2.0), "bias": jnp.full((8,), 2.0)}},
        "loss": {"s_q": jnp.asarray(2.0)},
    }
    zero_grads = jax.tree_util.tree_map(jnp.zeros_like, params)
    tx = make_optimizer(make_config(lr=1e-2, weight_decay=0.5))
    update, _ = tx.update(zero_grads, tx.init(params), params)
    step = jax.tree_util.tree_map(lambda u: float(np.unique(np.asarray(u))[0]), update)
    # AdamW: w <- w - lr * wd * w = 2 - 1e-2 * 0.5 * 2 on kernels; Adam's part is 0 for zero gradients.
    expected = {
        "model": {"conv": {"kernel": -0.01}, "bn": {"bias": 0.0}, "head": {"kernel": -0.01, "bias": 0.0}},
        "loss": {"s_q": 0.0},
    }
    assert jax.tree_util.tree_structure(step) == jax.tree_util.tree_structure(expected)
    np.testing.assert_allclose(jax.tree_util.tree_leaves(step), jax.tree_util.tree_leaves(expected), atol=1e-8)
    plain = make_optimizer(make_config(lr=1e-2))
    update, _ = plain.update(zero_grads, plain.init(params), params)
    assert all(float(jnp.abs(u).max()) == 0.0 for u in jax.tree_util.tree_leaves(update))


def _tiny_state(config, tiny_backbone, head, batch):
    model = PoseNet(backbone=tiny_backbone(), head=head)
    return create_train_state(jax.random.key(0), config, batch["image"].shape, model=model)


def _losses_after(state, batch, steps):
    step = jax.jit(train_step, donate_argnums=0)
    history = []
    for _ in range(steps):
        state, metrics = step(state, batch)
        history.append({k: float(v) for k, v in metrics.items()})
    return state, history


@pytest.mark.slow
@pytest.mark.parametrize("loss", losses.LOSSES)
@pytest.mark.parametrize("head", ["pooled", "baseline"])
def test_train_steps_lower_the_loss(loss, head, make_config, random_batch, tiny_backbone):
    batch = random_batch(batch=8, size=16)
    config = make_config(loss=loss, lr=1e-2)
    # From a random initialisation most points land over 100 px off (clipped: no gradient, by design);
    # a wide clip lets the reprojection loss train from scratch here.
    config.reprojection_clip_px = 1e4
    state = _tiny_state(config, tiny_backbone, head, batch)
    state, history = _losses_after(state, batch, 25)
    if loss == "homoscedastic":  # can go negative: compare differences, not ratios
        assert history[-1]["loss"] < history[0]["loss"] - 0.5
    else:
        assert history[-1]["loss"] < 0.7 * history[0]["loss"]
    assert int(state.step) == 25
    expected = {"loss", "learning_rate", "grad_norm"}
    expected |= {"loss_motor_mse"} if loss.startswith("motor") else {"loss_position", "loss_orientation"}
    expected |= {"loss_reprojection", "loss_reprojection_points"} if loss == "reprojection" else set()
    expected |= {"s_t", "s_q"} if loss == "homoscedastic" else set()
    assert set(history[0]) == expected
    if loss == "homoscedastic":  # the learned log variances move
        assert history[-1]["s_q"] != pytest.approx(-3.0, abs=1e-3)


@pytest.mark.slow
def test_padded_frames_do_not_count(make_config, random_batch, tiny_backbone):
    batch = random_batch(batch=4, size=16)
    state = _tiny_state(make_config(loss="motor_mse"), tiny_backbone, "pooled", batch)
    garbage = {k: v.copy() for k, v in batch.items()}
    garbage["motor"][3] = 100.0
    garbage["mask"] = np.array([1, 1, 1, 0], np.float32)
    batch["mask"] = np.array([1, 1, 1, 0], np.float32)
    _, clean = jax.jit(train_step)(state, batch)
    _, masked = jax.jit(train_step)(state, garbage)
    assert float(masked["loss"]) == pytest.approx(float(clean["loss"]), rel=1e-6)


@pytest.mark.slow
def test_full_inception_train_step_lowers_the_loss_and_eval_step_reads_out_poses(
    make_config, random_batch, fast_compile
):
    batch = random_batch(batch=4, size=75)
    config = make_config(loss="motor_mse", head="paper", width=0.125, lr=3e-4)
    state = create_train_state(jax.random.key(0), config, batch["image"].shape)
    stats_before = np.asarray(state.batch_stats["backbone"]["ConvBN_0"]["bn"]["mean"])
    state, history = _losses_after(state, batch, 8)
    assert min(h["loss"] for h in history[-3:]) < history[0]["loss"]
    assert history[0]["learning_rate"] == pytest.approx(3e-4)
    assert not np.allclose(np.asarray(state.batch_stats["backbone"]["ConvBN_0"]["bn"]["mean"]), stats_before)

    out = jax.jit(eval_step)(state, batch)
    assert out["pred_motor"].shape == (4, 8) and out["loss"].shape == (4,)
    assert out["pred_position"].shape == (4, 3)
    q = np.asarray(out["pred_orientation"])
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=1e-5)
    assert np.all(q[:, 0] >= 0)
    per_example = np.mean((np.asarray(out["pred_motor"]) - batch["motor"]) ** 2, axis=1)
    np.testing.assert_allclose(out["loss"], per_example, rtol=1e-5)


def test_train_state_is_a_pytree_of_arrays_with_static_functions(make_config, random_batch, tiny_backbone):
    batch = random_batch(batch=2, size=16)
    state = _tiny_state(make_config(loss="homoscedastic"), tiny_backbone, "baseline", batch)
    leaves = jax.tree_util.tree_leaves(state)
    assert all(isinstance(x, jax.Array) for x in leaves)
    assert set(state.loss_params) == {"s_t", "s_q"}
    assert isinstance(state.tx, optax.GradientTransformation)


def test_ema_update_follows_the_warmed_up_decay():
    # d = min(decay, (1 + step) / (10 + step)): 0.1 at step 0, 0.9 = decay from step 80 on.
    ema, params = {"w": jnp.array([1.0, -2.0])}, {"w": jnp.array([3.0, 4.0])}
    np.testing.assert_allclose(ema_update(ema, params, 0, 0.9)["w"], [0.1 * 1 + 0.9 * 3, 0.1 * -2 + 0.9 * 4], rtol=1e-6)
    np.testing.assert_allclose(ema_update(ema, params, 10, 0.9)["w"], [0.55 * 1 + 0.45 * 3, 0.55 * -2 + 0.45 * 4], rtol=1e-6)
    np.testing.assert_allclose(ema_update(ema, params, 500, 0.9)["w"], [0.9 * 1 + 0.1 * 3, 0.9 * -2 + 0.1 * 4], rtol=1e-6)


@pytest.mark.slow
def test_train_step_keeps_the_moving_average_of_the_parameters(make_config, random_batch, tiny_backbone):
    batch = random_batch(batch=4, size=16)
    state = _tiny_state(make_config(head="pooled", ema_decay=0.5), tiny_backbone, "pooled", batch)
    expected = jax.tree_util.tree_map(np.asarray, state.params)
    step = jax.jit(train_step, donate_argnums=0)
    for k in range(3):
        state, _ = step(state, batch)
        d = min(0.5, (1 + k) / (10 + k))
        expected = jax.tree_util.tree_map(lambda e, p: d * e + (1 - d) * np.asarray(p), expected, state.params)
    jax.tree_util.tree_map(lambda e, a: np.testing.assert_allclose(a, e, rtol=1e-5, atol=1e-7), expected, state.ema_params)
    moved = jax.tree_util.tree_leaves(jax.tree_util.tree_map(lambda a, b: float(jnp.max(jnp.abs(a - b))), state.ema_params, state.params))
    assert max(moved) > 0  # the average lags behind the trained parameters


@pytest.mark.slow
def test_inference_reads_the_average_when_it_is_on_and_the_parameters_otherwise(make_config, random_batch, tiny_backbone):
    batch = random_batch(batch=4, size=16)
    plain = _tiny_state(make_config(head="pooled"), tiny_backbone, "pooled", batch)
    assert plain.ema_params == {} and plain.ema_decay == 0.0
    averaged = _tiny_state(make_config(head="pooled", ema_decay=0.99), tiny_backbone, "pooled", batch)
    shifted = jax.tree_util.tree_map(lambda p: p + 0.5, averaged.params)
    averaged = averaged.replace(ema_params=shifted)
    with_ema = np.asarray(predict(averaged, batch["image"]).coeffs)
    with_shifted = np.asarray(predict(plain.replace(params=shifted), batch["image"]).coeffs)
    with_params = np.asarray(predict(plain, batch["image"]).coeffs)
    np.testing.assert_allclose(with_ema, with_shifted, rtol=1e-6)
    assert np.max(np.abs(with_ema - with_params)) > 1e-3
    out = eval_step(averaged, batch)
    np.testing.assert_allclose(np.asarray(out["pred_motor"]), with_ema, rtol=1e-6)


