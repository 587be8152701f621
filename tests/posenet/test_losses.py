"""Losses against hand-computed values."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cga
from posenet import losses

LAM = 10.0  # as make_config's


def test_motor_mse_is_mean_over_coefficients():
    pred = jnp.array([[1.0, 0, 0, 0, 0, 0, 0, 0], [0.5, 0, 0, 0, 0, 0, 0, 3.0]])
    target = jnp.array([[0.0] * 8, [0.5, 0, 0, 0, 0, 0, 0, 1.0]])
    np.testing.assert_allclose(losses.motor_mse(pred, target), [1 / 8, 4 / 8])


def test_sign_invariant_motor_mse_takes_the_closer_sign():
    m = jnp.array([0.6, 0.0, 0.8, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert float(losses.motor_mse_sign_invariant(-m, m)) == 0.0
    assert float(losses.motor_mse(-m, m)) == pytest.approx(4 * 1.0 / 8)
    near = m + 0.1
    assert float(losses.motor_mse_sign_invariant(near, m)) == pytest.approx(0.01)
    assert float(losses.motor_mse_sign_invariant(-near, m)) == pytest.approx(0.01)


def test_posenet_beta_hand_values():
    t_pred, t = jnp.array([1.0, 2.0, 2.0]), jnp.zeros(3)
    # q is normalised inside: (2, 0, 0, 0) -> (1, 0, 0, 0); q_pred is not.
    assert float(losses.posenet_beta(t_pred, jnp.array([1.0, 0, 0, 0]), t, jnp.array([2.0, 0, 0, 0]), 100.0)) == (
        pytest.approx(3.0)
    )
    value = losses.posenet_beta(t_pred, jnp.array([0.0, 2.0, 0, 0]), t, jnp.array([1.0, 0, 0, 0]), 10.0)
    assert float(value) == pytest.approx(3.0 + 10.0 * np.sqrt(5.0))


def test_homoscedastic_hand_values_and_optimal_log_variance():
    t_pred, t = jnp.array([3.0, 0.0, 4.0]), jnp.zeros(3)  # L_t = 5
    q_pred, q = jnp.array([1.0, 0.0, 0.0, 0.5]), jnp.array([1.0, 0.0, 0.0, 0.0])  # L_q = 0.5
    value = losses.homoscedastic(t_pred, q_pred, t, q, 0.0, -3.0)
    assert float(value) == pytest.approx(5.0 + 0.5 * np.exp(3.0) - 3.0, rel=1e-6)
    # d/ds (L e^-s + s) = 0 at s = log L: the learned weights settle at the log of each error.
    grads = jax.grad(lambda s: losses.homoscedastic(t_pred, q_pred, t, q, s[0], s[1]))(
        jnp.array([np.log(5.0), np.log(0.5)])
    )
    np.testing.assert_allclose(grads, [0.0, 0.0], atol=1e-6)


def test_norm_gradient_is_finite_at_a_perfect_prediction():
    g = jax.grad(lambda x: losses.posenet_beta(x, jnp.array([1.0, 0, 0, 0]), x, jnp.array([1.0, 0, 0, 0]), 1.0))(
        jnp.ones(3)
    )
    assert np.all(np.isfinite(g))


@pytest.mark.parametrize("name", losses.LOSSES)
def test_make_loss_selects_by_config_name(name, make_config):
    loss = losses.make_loss(make_config(loss=name))
    assert loss.name == name and loss.lam == LAM and loss.beta == 10.0
    assert set(loss.init_params()) == ({"s_t", "s_q"} if name == "homoscedastic" else set())
    if name == "homoscedastic":
        assert float(loss.init_params()["s_t"]) == 0.0 and float(loss.init_params()["s_q"]) == -3.0


def test_unknown_loss_name_is_rejected(make_config):
    with pytest.raises(ValueError, match="config.loss must be one of"):
        losses.make_loss(make_config(loss="l1"))


def _pose_batch():
    t = jnp.array([[1.0, -2.0, 0.5]])
    q = jnp.array([[np.cos(0.2), 0.0, 0.0, np.sin(0.2)]])
    return {"motor": cga.motor_from_pose(t, q, LAM).coeffs, "target_position": t, "orientation": q}


def test_pose_loss_on_motor_output_reads_the_pose_out_of_the_motor(make_config):
    batch = _pose_batch()
    loss = losses.make_loss(make_config(loss="posenet_beta"))
    exact = cga.Motor(batch["motor"])
    value, parts = loss({}, exact, batch)
    np.testing.assert_allclose(value, 0.0, atol=1e-5)
    shifted = cga.motor_from_pose(batch["target_position"] + jnp.array([0.0, 0.3, 0.4]), batch["orientation"], LAM)
    value, parts = loss({}, shifted, batch)
    np.testing.assert_allclose(parts["position"], 0.5, rtol=1e-4)
    np.testing.assert_allclose(parts["orientation"], 0.0, atol=1e-5)


def test_motor_loss_on_pose_output_encodes_the_pose_as_a_motor(make_config):
    batch = _pose_batch()
    loss = losses.make_loss(make_config(loss="motor_mse"))
    value, parts = loss({}, (batch["target_position"], 3.0 * batch["orientation"]), batch)
    np.testing.assert_allclose(value, 0.0, atol=1e-7)  # motor_from_pose normalises q
    value, _ = loss({}, (batch["target_position"], -batch["orientation"]), batch)
    assert float(value[0]) > 0.1  # -q gives -M: a motor MSE sees the sign ...
    sign_free = losses.make_loss(make_config(loss="motor_mse_sign_invariant"))
    np.testing.assert_allclose(sign_free({}, (batch["target_position"], -batch["orientation"]), batch)[0], 0.0,
                               atol=1e-7)  # ... the sign-invariant one does not
