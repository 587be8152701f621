"""The learned motor variance (``config.model.uncertainty = "motor_variance"``): the head's extra output,
its loss against a direct formula and its reduction to the paper's motor MSE, and a train step."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cga
from configs import default
from experiments.core import config_check
from posenet import heads, losses, uncertainty
from posenet.model import PoseNet, build_posenet
from posenet.steps import create_train_state, eval_step, train_step


def _variables(model, images):
    return model.init({"params": jax.random.key(0), "dropout": jax.random.key(1)}, images, train=False)


@pytest.mark.slow
@pytest.mark.parametrize("head, outputs", [("pooled", "auto"), ("baseline", "motor"), ("baseline", "pose")])
def test_the_variance_is_one_more_dense_layer_beside_an_unchanged_head(head, outputs, tiny_backbone):
    images = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (3, 16, 16, 3)), jnp.float32)
    plain = PoseNet(backbone=tiny_backbone(features=12), head=head, outputs=outputs)
    learned = PoseNet(backbone=tiny_backbone(features=12), head=head, outputs=outputs, uncertainty="motor_variance")
    p, v = _variables(plain, images)["params"], _variables(learned, images)["params"]
    assert set(v) - set(p) == {"log_variance"} and v["log_variance"]["kernel"].shape[-1] == 8
    for name in p:  # the same seed draws the same weights for every layer the plain head has
        jax.tree.map(np.testing.assert_array_equal, p[name], v[name])
    out = learned.apply({"params": v, "batch_stats": _variables(learned, images)["batch_stats"]}, images, train=False)
    assert isinstance(out, heads.WithVariance) and out.log_variance.shape == (3, 8)
    plain_out = plain.apply(_variables(plain, images), images, train=False)
    for a, b in zip(jax.tree.leaves(heads.pose_outputs(out)), jax.tree.leaves(plain_out)):
        np.testing.assert_array_equal(a, b)
    read = heads.read_out(out, 10.0)
    assert read["pred_log_variance"].shape == (3, 8) and "pred_log_variance" not in heads.read_out(plain_out, 10.0)


@pytest.mark.slow
def test_the_variance_does_not_steer_the_features_or_the_pose(tiny_backbone):
    """The log-variance layer sees the trunk's features with their gradient stopped: a loss on the variance
    alone moves only that layer's parameters."""
    images = jnp.asarray(np.random.default_rng(5).uniform(-1, 1, (3, 16, 16, 3)), jnp.float32)
    model = PoseNet(backbone=tiny_backbone(features=12), head="baseline", outputs="motor", uncertainty="motor_variance")
    variables = _variables(model, images)

    def variance_only(params):
        out = model.apply({"params": params, "batch_stats": variables["batch_stats"]}, images, train=False)
        return jnp.sum(jnp.square(out.log_variance - 1.0))

    grads = jax.grad(variance_only)(variables["params"])
    for name, tree in grads.items():
        moved = any(float(jnp.abs(g).max()) > 0 for g in jax.tree.leaves(tree))
        assert moved == (name == "log_variance"), name


@pytest.mark.slow
def test_an_unknown_uncertainty_is_refused(tiny_backbone):
    model = PoseNet(backbone=tiny_backbone(), head="pooled", uncertainty="dropout")
    with pytest.raises(ValueError, match="uncertainty must be one of"):
        _variables(model, jnp.zeros((1, 16, 16, 3)))


def test_the_nll_is_the_direct_gaussian_formula_over_four():
    rng = np.random.default_rng(1)
    pred, target = rng.normal(size=(2, 5, 8)), rng.normal(size=(2, 5, 8))
    s = rng.normal(size=(2, 5, 8))
    direct = 0.5 * np.sum((pred - target) ** 2 / np.exp(s) + s, axis=-1) / 4  # -log N without 0.5 log 2 pi
    np.testing.assert_allclose(losses.motor_variance_nll(pred, s, target), direct, rtol=1e-6)
    np.testing.assert_allclose(losses.motor_variance_nll(pred, s, target),
                               uncertainty.motor_gaussian_nll_per_frame(pred, s, target) / 4, rtol=1e-6)


def test_at_a_fixed_unit_variance_the_loss_is_the_papers_motor_mse():
    rng = np.random.default_rng(2)
    pred, target = rng.normal(size=(6, 8)).astype(np.float32), rng.normal(size=(6, 8)).astype(np.float32)
    loss = losses.make_loss(_config())
    batch = {"motor": target}
    with_variance, parts = loss({}, heads.WithVariance(cga.Motor(pred), jnp.zeros((6, 8))), batch)
    plain, _ = loss({}, cga.Motor(pred), batch)
    np.testing.assert_allclose(with_variance, plain, rtol=1e-6)
    np.testing.assert_allclose(parts["motor_mse"], losses.motor_mse(pred, target), rtol=1e-6)
    assert set(parts) == {"motor_mse", "motor_nll"}


def test_with_beta_one_the_motor_is_trained_by_the_motor_mse_gradient_at_any_variance():
    rng = np.random.default_rng(4)
    pred, target = rng.normal(size=(5, 8)), rng.normal(size=(5, 8))
    s = jnp.asarray(rng.normal(size=(5, 8)))
    grad_beta = jax.grad(lambda p: jnp.sum(losses.motor_variance_nll(p, s, target, beta=1.0)))(jnp.asarray(pred))
    grad_mse = jax.grad(lambda p: jnp.sum(losses.motor_mse(p, target)))(jnp.asarray(pred))
    np.testing.assert_allclose(grad_beta, grad_mse, rtol=1e-5, atol=1e-7)
    plain = jax.grad(lambda p: jnp.sum(losses.motor_variance_nll(p, s, target)))(jnp.asarray(pred))
    assert not np.allclose(plain, grad_mse)  # the plain NLL reweights the residuals by exp(-s)
    # the variance still moves towards the squared residual: the gradient in s vanishes at s = log r^2
    at_residual = jnp.log(jnp.square(jnp.asarray(pred - target)))
    grad_s = jax.grad(lambda v: jnp.sum(losses.motor_variance_nll(pred, v, target, beta=1.0)))(at_residual)
    np.testing.assert_allclose(grad_s, 0.0, atol=1e-6)


def test_the_sign_invariant_nll_takes_the_nearer_of_m_and_minus_m():
    rng = np.random.default_rng(3)
    target = rng.normal(size=(4, 8)).astype(np.float32)
    s = rng.normal(size=(4, 8)).astype(np.float32)
    loss = losses.make_loss(_config(loss="motor_mse_sign_invariant"))
    per_example, _ = loss({}, heads.WithVariance(cga.Motor(-target + 0.01), jnp.asarray(s)), {"motor": target})
    np.testing.assert_allclose(per_example, losses.motor_variance_nll(-target + 0.01, s, -target, beta=1.0),
                               rtol=1e-5)


def _config(loss="motor_mse"):
    c = default.get_config()
    c.lam, c.loss = 10.0, loss
    return c


def test_config_check_refuses_a_learned_variance_with_a_pose_loss():
    c = _config(loss="posenet_beta")
    c.model.uncertainty = "motor_variance"
    with pytest.raises(ValueError, match="config.model.uncertainty = 'motor_variance' .* needs config.loss"):
        config_check.check(c)
    c.model.uncertainty = "gaussian"
    with pytest.raises(ValueError, match=r"config.model.uncertainty = 'gaussian': expected one of"):
        config_check.check(c)


@pytest.mark.slow
def test_a_train_step_learns_the_variance_and_eval_reports_it(make_config, random_batch, tiny_backbone):
    config = make_config(head="pooled", lr=1e-2)
    config.model.uncertainty = "motor_variance"
    assert build_posenet(config.model).uncertainty == "motor_variance"
    batch = random_batch(batch=8, size=16)
    model = PoseNet(backbone=tiny_backbone(), head="pooled", uncertainty="motor_variance")
    state = create_train_state(jax.random.key(0), config, batch["image"].shape, model=model)
    step = jax.jit(train_step)
    history = []
    for _ in range(25):
        state, metrics = step(state, batch)
        history.append({k: float(v) for k, v in metrics.items()})
    assert set(history[0]) == {"loss", "loss_motor_mse", "loss_motor_nll", "learning_rate", "grad_norm"}
    assert all(np.isfinite(h["loss"]) for h in history) and history[-1]["loss"] < history[0]["loss"] - 0.1
    out = jax.jit(eval_step)(state, batch)
    assert out["pred_log_variance"].shape == (8, 8) and out["loss"].shape == (8,)
    assert float(jnp.mean(out["pred_log_variance"])) < 0.0  # the variance fell below its unit start
