"""posenet.forward and its kernels (posenet.cpu.folded: folded BatchNorm; Eigen, Winograd and
matrix-product kernels) against posenet.steps.inference_step."""

from __future__ import annotations

import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from posenet import forward
from posenet.cpu import folded
from posenet.inception import InceptionV3
from posenet.steps import create_train_state
from posenet.steps import inference_step as _inference_step

inference_step = jax.jit(_inference_step)  # the reference, compiled once per network


def _lax_conv(x, kernel, padding):
    """The reference: ``lax.conv`` at full precision, on the host's float64 values."""
    return np.asarray(jax.lax.conv_general_dilated(x, kernel, (1, 1), padding, precision="highest",
                                                   dimension_numbers=("NHWC", "HWIO", "NHWC")))


def test_folded_batchnorm_is_conv_then_inference_batchnorm():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(2, 6, 6, 3)).astype(np.float32)
    kernel = rng.normal(size=(3, 3, 3, 4)).astype(np.float32)
    bias, mean, var = rng.normal(size=4), rng.normal(size=4), rng.uniform(0.2, 3.0, 4)
    expected = (_lax_conv(x, kernel, "SAME") - mean) / np.sqrt(var + 1e-3) + bias
    k, b = folded.fold_batchnorm(kernel, bias, mean, var)
    np.testing.assert_allclose(_lax_conv(x, k, "SAME") + b, expected, rtol=1e-4, atol=1e-4)


def test_recorded_layers_are_inception_v3s_94_convolutions():
    layers = folded.record_layers()
    assert [layer.index for layer in layers] == list(range(94))
    assert sum(layer.pooled for layer in layers) == 9  # mixed0-2, mixed4-7, mixed9-10
    assert sum((layer.kh, layer.kw) in ((1, 7), (7, 1)) for layer in layers) == 4 * 6 + 2  # mixed4-7: six each; mixed8: two


def _random_statistics(state, seed=5):
    """Non-trivial running statistics and BatchNorm offsets, so that folding them is tested."""
    rng = np.random.default_rng(seed)

    def stats(path, leaf):
        if path[-1].key == "mean":
            return jnp.asarray(rng.normal(0.0, 0.3, leaf.shape), jnp.float32)
        return jnp.asarray(rng.uniform(0.3, 2.0, leaf.shape), jnp.float32)

    def offsets(path, leaf):
        return jnp.asarray(rng.normal(0.0, 0.1, leaf.shape), jnp.float32) if path[-1].key == "bias" else leaf

    return state.replace(batch_stats=jax.tree_util.tree_map_with_path(stats, state.batch_stats),
                         params=jax.tree_util.tree_map_with_path(offsets, state.params))


@pytest.fixture(name="state_of")
def _state_of_fixture(make_config):
    """``state_of(head, dtype=, width=, conv_impl=, **optimizer)``: a train state with random statistics."""

    def state_of(head, dtype="float32", width=0.125, size=75, conv_impl="matmul", outputs="auto",
                 uncertainty="none", **optimizer):
        config = make_config(head=head, width=width, **optimizer)
        config.model.update(dtype=dtype, conv_impl=conv_impl, outputs=outputs, uncertainty=uncertainty)
        return _random_statistics(create_train_state(jax.random.key(0), config, (1, size, size, 3)))

    return state_of


def _images(size=75, batch=2):
    return np.random.default_rng(6).uniform(-1, 1, (batch, size, size, 3)).astype(np.float32)


def _assert_same_predictions(got, expected, tol, keys=("pred_motor", "pred_position", "pred_orientation")):
    assert set(got) == set(keys)
    for key, value in expected.items():
        np.testing.assert_allclose(np.asarray(got[key]), np.asarray(value), rtol=tol, atol=tol, err_msg=key)


@pytest.mark.slow
def test_fast_inference_equals_inference_step_in_float32_with_winograd(monkeypatch, fast_compile, state_of):
    """The paper head; the pooled head is checked with the other kernels and the baseline head with the EMA."""
    monkeypatch.setattr(folded, "WINOGRAD_MIN_CHANNELS", 1)  # every 3x3 stride-1 layer, even narrow
    state, images = state_of("paper"), _images()
    fn = forward.make_inference_fn(state, convolutions="winograd")
    _assert_same_predictions(fn(images), inference_step(state, images), 1e-4)


@pytest.mark.slow
@pytest.mark.parametrize("convolutions", ["eigen", "matmul", "xla"])  # "auto" (eigen): the EMA test
def test_fast_inference_equals_inference_step_with_every_kernel_choice(fast_compile, state_of, convolutions):
    state, images = state_of("pooled", conv_impl="xla"), _images()
    fn = forward.make_inference_fn(state, convolutions=convolutions)
    _assert_same_predictions(fn(images), inference_step(state, images), 1e-4)


@pytest.mark.slow
def test_fast_inference_equals_inference_step_for_the_baseline_trunk_with_a_motor_output(fast_compile, state_of):
    state, images = state_of("baseline", conv_impl="xla", outputs="motor"), _images()
    assert state.apply_fn.__self__.outputs == "motor"
    fn = forward.make_inference_fn(state, convolutions="matmul")
    _assert_same_predictions(fn(images), inference_step(state, images), 1e-4)


@pytest.mark.slow
def test_fast_inference_carries_the_learned_variance(fast_compile, state_of):
    state, images = state_of("baseline", conv_impl="xla", outputs="motor", uncertainty="motor_variance"), _images()
    fn = forward.make_inference_fn(state, convolutions="eigen")
    expected = inference_step(state, images)
    assert expected["pred_log_variance"].shape == (2, 8)
    _assert_same_predictions(fn(images), expected, 1e-4, keys=("pred_motor", "pred_position", "pred_orientation",
                                                                 "pred_log_variance"))


@pytest.mark.slow
def test_a_refused_xla_option_falls_back_to_the_defaults_with_a_warning(monkeypatch, fast_compile, state_of,
                                                                        caplog):
    monkeypatch.setattr(folded, "EIGEN_COMPILER_OPTIONS", (("xla_cpu_no_such_option_anywhere", "1"),))
    state, images = state_of("pooled", conv_impl="xla"), _images()
    fn = forward.make_inference_fn(state, convolutions="eigen")
    with caplog.at_level(logging.WARNING):
        got = fn(images)
        again = fn(images)
    _assert_same_predictions(got, inference_step(state, images), 1e-4)
    np.testing.assert_array_equal(np.asarray(again["pred_motor"]), np.asarray(got["pred_motor"]))
    warnings = [r for r in caplog.records if "refused the XLA options" in r.getMessage()]
    assert len(warnings) == 1 and "xla_cpu_no_such_option_anywhere" in warnings[0].getMessage()


def test_auto_kernels_are_eigen_in_float32_and_matrix_products_in_bfloat16_on_cpu():
    assert folded.resolve_convolutions("auto", jnp.float32, "cpu") == "eigen"
    assert folded.resolve_convolutions("auto", jnp.bfloat16, "cpu") == "matmul"
    assert folded.resolve_convolutions("auto", jnp.float32, "gpu") == "xla"
    assert folded.resolve_convolutions("winograd", jnp.float32, "gpu") == "winograd"


@pytest.mark.parametrize("convolutions, dtype, backend, message", [
    ("eigen", jnp.bfloat16, "cpu", "computes in float32; the network's dtype is bfloat16"),
    ("winograd", jnp.bfloat16, "cpu", "computes in float32"),
    ("eigen", jnp.float32, "gpu", "selects XLA:CPU kernels; the backend is 'gpu'"),
    ("fastest", jnp.float32, "cpu", "convolutions must be one of"),
])
def test_unavailable_kernel_choices_are_refused_by_name(convolutions, dtype, backend, message):
    with pytest.raises(ValueError, match=message):
        folded.resolve_convolutions(convolutions, dtype, backend)


@pytest.mark.slow
def test_eigen_plan_keeps_ynnpack_for_products_only_and_the_others_use_the_defaults(state_of):
    params = state_of("pooled").params["backbone"]
    backbone = InceptionV3(width=0.125)
    eigen = folded.make_plan(backbone, params, "eigen", "cpu")
    assert eigen.jit_options == {"xla_cpu_experimental_ynn_fusion_type": "LIBRARY_FUSION_TYPE_INDIVIDUAL_DOT"}
    assert (eigen.conv_impl, eigen.use_winograd) == ("xla", False)
    winograd_plan = folded.make_plan(backbone, params, "winograd", "cpu")
    assert winograd_plan.jit_options is None
    assert (winograd_plan.conv_impl, winograd_plan.use_winograd) == ("matmul", True)


@pytest.mark.slow
def test_fast_inference_reads_the_moving_average(fast_compile, state_of):
    state = state_of("baseline", ema_decay=0.9)
    rng = np.random.default_rng(7)
    ema = jax.tree_util.tree_map(lambda p: p * (1.0 + 0.1 * rng.normal(size=p.shape)).astype(np.float32),
                                 state.params)
    state, images = state.replace(ema_params=ema), _images()
    got, expected = forward.make_inference_fn(state)(images), inference_step(state, images)
    _assert_same_predictions(got, expected, 1e-4)
    plain = inference_step(state.replace(ema_decay=0.0), images)
    assert np.abs(np.asarray(got["pred_motor"]) - np.asarray(plain["pred_motor"])).max() > 1e-3


@pytest.mark.slow
def test_bfloat16_fast_inference_is_as_close_to_float32_as_the_bfloat16_reference(fast_compile, state_of):
    """bfloat16 rounds differently once BatchNorm is folded, so the check is: the fast bfloat16 motor is
    no farther from the float32 reference than twice the bfloat16 reference's own distance to it."""
    images = _images()
    exact = inference_step(state_of("paper"), images)["pred_motor"]
    state = state_of("paper", dtype="bfloat16")
    reference = inference_step(state, images)["pred_motor"]
    got = forward.make_inference_fn(state)(images)["pred_motor"]
    own_error = np.abs(np.asarray(reference) - np.asarray(exact)).max()
    assert 0 < own_error < 0.05
    assert np.abs(np.asarray(got) - np.asarray(exact)).max() <= 2 * own_error


@pytest.mark.slow
def test_fast_inference_equals_inference_step_at_width_one(fast_compile, state_of):
    state, images = state_of("paper", width=1.0, conv_impl="auto"), _images(batch=1)
    _assert_same_predictions(forward.make_inference_fn(state)(images), inference_step(state, images), 1e-4)
