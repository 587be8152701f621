"""Losses against hand-computed values and motors built with the clifford package."""

from __future__ import annotations

import clifford
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import cga
from posenet import losses

LAM = 10.0  # as make_config's

_LAYOUT, _BLADES = clifford.Cl(4)
_MOTOR_BLADES = [(), (1, 2), (1, 3), (1, 4), (2, 3), (2, 4), (3, 4), (1, 2, 3, 4)]  # the motor order


def _coefficients(mv, blades):
    return np.array([mv.value[_LAYOUT.bladeTupList.index(blade)] for blade in blades])


def _reference_motor(t, q, lam):
    """``T_t R`` computed by clifford from DEVELOPERS.md's conventions, in motor order: ``R`` the rotor
    ``w - z e12 + y e13 - x e23`` of the unit ``q`` (checked here to rotate as scipy does) and
    ``T_t = (lam + t e4) / sqrt(lam^2 + |t|^2)``."""
    e = _BLADES
    t, q = np.asarray(t, np.float64), np.asarray(q, np.float64) / np.linalg.norm(q)
    w, x, y, z = q
    rotor = w - z * e["e12"] + y * e["e13"] - x * e["e23"]
    v = np.array([0.3, -1.2, 0.7])
    rotated = rotor * (v[0] * e["e1"] + v[1] * e["e2"] + v[2] * e["e3"]) * ~rotor
    np.testing.assert_allclose(_coefficients(rotated, [(1,), (2,), (3,)]), Rotation.from_quat([x, y, z, w]).apply(v))
    translator = (lam + t[0] * e["e14"] + t[1] * e["e24"] + t[2] * e["e34"]) / np.sqrt(lam**2 + t @ t)
    return _coefficients(translator * rotor, _MOTOR_BLADES)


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


def test_posenet_beta_is_position_distance_plus_beta_times_quaternion_distance():
    t_pred, t = jnp.array([1.0, 2.0, 2.0]), jnp.zeros(3)
    # q is normalised inside: (2, 0, 0, 0) -> (1, 0, 0, 0); q_pred is not.
    assert float(losses.posenet_beta(t_pred, jnp.array([1.0, 0, 0, 0]), t, jnp.array([2.0, 0, 0, 0]), 100.0)) == (
        pytest.approx(3.0)
    )
    value = losses.posenet_beta(t_pred, jnp.array([0.0, 2.0, 0, 0]), t, jnp.array([1.0, 0, 0, 0]), 10.0)
    assert float(value) == pytest.approx(3.0 + 10.0 * np.sqrt(5.0))


def test_homoscedastic_weights_each_distance_by_its_learned_log_variance():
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
def test_make_loss_selects_by_config_name_and_reads_its_weights_from_the_config(name, make_config):
    config = make_config(loss=name)
    config.beta, config.homoscedastic_init_s_t, config.homoscedastic_init_s_q = 123.0, 0.25, -1.5
    loss = losses.make_loss(config)
    assert (loss.name, loss.lam, loss.beta, loss.init_s_t, loss.init_s_q) == (name, LAM, 123.0, 0.25, -1.5)
    assert set(loss.init_params()) == ({"s_t", "s_q"} if name == "homoscedastic" else set())
    if name == "homoscedastic":
        assert float(loss.init_params()["s_t"]) == 0.25 and float(loss.init_params()["s_q"]) == -1.5


_T = np.array([1.0, -2.0, 0.5])
_Q = np.array([np.cos(0.2), 0.0, 0.0, np.sin(0.2)])


def _pose_batch():
    """One frame at ``_T``, ``_Q`` with its label motor from :func:`_reference_motor`."""
    return {"motor": jnp.asarray(_reference_motor(_T, _Q, LAM)[None], jnp.float32),
            "target_position": jnp.asarray(_T[None], jnp.float32), "orientation": jnp.asarray(_Q[None], jnp.float32)}


@pytest.mark.slow
def test_pose_loss_on_motor_output_reads_the_pose_out_of_the_motor(make_config):
    batch = _pose_batch()
    loss = losses.make_loss(make_config(loss="posenet_beta"))
    exact = cga.Motor(batch["motor"])
    value, parts = loss({}, exact, batch)
    np.testing.assert_allclose(value, 0.0, atol=1e-5)
    shifted = cga.Motor(jnp.asarray(_reference_motor(_T + np.array([0.0, 0.3, 0.4]), _Q, LAM)[None], jnp.float32))
    value, parts = loss({}, shifted, batch)
    np.testing.assert_allclose(parts["position"], 0.5, rtol=1e-4)
    np.testing.assert_allclose(parts["orientation"], 0.0, atol=1e-5)


@pytest.mark.slow
def test_motor_loss_on_pose_output_encodes_the_pose_as_a_motor(make_config):
    batch = _pose_batch()
    loss = losses.make_loss(make_config(loss="motor_mse"))
    value, parts = loss({}, (batch["target_position"], 3.0 * batch["orientation"]), batch)
    np.testing.assert_allclose(value, 0.0, atol=1e-7)  # the quaternion is normalised before encoding
    value, _ = loss({}, (batch["target_position"], -batch["orientation"]), batch)
    assert float(value[0]) > 0.1  # -q gives -M: a motor MSE sees the sign ...
    sign_free = losses.make_loss(make_config(loss="motor_mse_sign_invariant"))
    np.testing.assert_allclose(sign_free({}, (batch["target_position"], -batch["orientation"]), batch)[0], 0.0,
                               atol=1e-7)  # ... the sign-invariant one does not
