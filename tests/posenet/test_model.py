"""Inception v3 structure and the PoseNet heads (shapes and dtypes via eval_shape: no compilation)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cga
from posenet.compute import MatmulCompute, XlaCompute, make_compute
from posenet.cpu.pooling import avg_pool_3x3_same
from posenet.heads import PoseHead
from posenet.inception import ConvBN, InceptionOps, InceptionV3, scaled_filters
from posenet.keras_layout import inception_v3_graph
from posenet.model import PoseNet, build_posenet, fast_init, outputs_to_pose, pose_head


def _shapes(module, image_shape, **kwargs):
    def run():
        variables = module.init(jax.random.key(0), jnp.zeros(image_shape), train=False)
        return variables, module.apply(variables, jnp.zeros(image_shape), train=False, **kwargs)

    return jax.eval_shape(run)


@pytest.mark.slow
def test_inception_outputs_follow_keras_shapes():
    _, logits = _shapes(InceptionV3(include_top=True, num_classes=7), (2, 299, 299, 3))
    assert logits.shape == (2, 7)
    _, fmap = _shapes(InceptionV3(include_top=False), (2, 299, 299, 3))
    assert fmap.shape == (2, 8, 8, 2048)  # Keras' mixed10 at 299
    _, fmap = _shapes(InceptionV3(include_top=False), (1, 224, 224, 3))
    assert fmap.shape == (1, 5, 5, 2048)
    _, pooled = _shapes(InceptionV3(include_top=False, pooling="max"), (1, 75, 75, 3))
    assert pooled.shape == (1, 2048)


@pytest.mark.slow
def test_inception_has_the_keras_parameter_count():
    # keras.applications.InceptionV3(weights=None).count_params() == 23,851,784 (21,802,784 without top);
    # our BN has beta only as params and mean/var as batch_stats, like Keras' trainable/non-trainable split.
    variables, _ = _shapes(InceptionV3(include_top=True), (1, 299, 299, 3))
    count = sum(int(np.prod(x.shape)) for x in jax.tree_util.tree_leaves(variables))
    assert count == 23_851_784
    nodes, _ = inception_v3_graph(include_top=True)
    assert sum(n.kind == "conv" for n in nodes) == 94


@pytest.mark.slow
def test_width_multiplier_scales_every_layer():
    variables, pooled = _shapes(InceptionV3(include_top=False, pooling="avg", width=0.25), (1, 75, 75, 3))
    assert pooled.shape == (1, 512)
    kernels = {k: v["conv"]["kernel"].shape for k, v in variables["params"].items()}
    assert kernels["ConvBN_0"] == (3, 3, 3, scaled_filters(32, 0.25))
    assert kernels["ConvBN_93"][-1] == scaled_filters(192, 0.25)


@pytest.mark.slow
@pytest.mark.parametrize("conv_impl,product", [("xla", "convolution"), ("matmul", "dot_general")])
def test_bfloat16_computes_in_bfloat16_with_float32_parameters(conv_impl, product):
    model = InceptionV3(include_top=True, dtype="bfloat16", width=0.25, conv_impl=conv_impl)
    variables, out = _shapes(model, (1, 75, 75, 3))
    assert out.dtype == jnp.float32
    assert {x.dtype for x in jax.tree_util.tree_leaves(variables)} == {jnp.dtype("float32")}
    hlo = jax.jit(lambda v, x: model.apply(v, x, train=False)).lower(variables, jnp.zeros((1, 75, 75, 3))).as_text()
    products = [line for line in hlo.splitlines() if f"stablehlo.{product}" in line]
    assert len(products) >= 94  # every convolution
    # The types at the end of each line: "(operand types) -> result type".
    operand_types = [line.rsplit(": (", 1)[1].rsplit("->", 1)[0] for line in products]
    result_types = [line.rsplit("->", 1)[1] for line in products]
    assert sum("xbf16>" in t and "xf32>" not in t for t in operand_types) >= 94  # bfloat16 operands
    # "xla" computes in bfloat16; "matmul" accumulates and returns float32 (mixed precision).
    bf16_results = sum("xbf16>" in t for t in result_types)
    assert bf16_results >= 94 if conv_impl == "xla" else bf16_results <= 1  # (the classifier Dense)


def test_inception_rejects_bad_inputs():
    with pytest.raises(ValueError, match=">= 75"):
        _shapes(InceptionV3(), (1, 64, 64, 3))
    with pytest.raises(ValueError, match="pooling"):
        _shapes(InceptionV3(include_top=False, pooling="sum"), (1, 75, 75, 3))
    with pytest.raises(ValueError, match="model dtype"):
        _shapes(InceptionV3(dtype="float16"), (1, 75, 75, 3))


@pytest.mark.slow
@pytest.mark.parametrize("head", ["paper", "pooled", "baseline"])
def test_heads_output_motor_or_position_and_quaternion(head, make_config):
    model = build_posenet(make_config(head=head, width=0.125, num_classes=1000).model)
    assert model.backbone.include_top == (head == "paper")
    variables, out = _shapes(model, (3, 75, 75, 3))
    if head == "baseline":
        t, q = out
        assert t.shape == (3, 3) and q.shape == (3, 4)
    else:
        assert isinstance(out, cga.Motor) and out.coeffs.shape == (3, 8) and out.coeffs.dtype == jnp.float32
    if head == "paper":  # the authors' head: Dense(2048) on the 1000 logits, then Dense(8)
        assert variables["params"]["hidden"]["kernel"].shape == (1000, 2048)
        assert variables["params"]["motor"]["kernel"].shape == (2048, 8)
    if head == "pooled":
        assert variables["params"]["motor"]["kernel"].shape == (256, 8)


@pytest.mark.slow
@pytest.mark.parametrize("head, outputs, motor", [("baseline", "motor", True), ("pooled", "pose", False),
                                                   ("paper", "pose", False), ("baseline", "auto", False)])
def test_the_last_layer_is_chosen_apart_from_the_trunk(head, outputs, motor, make_config):
    """model.outputs: the same trunk (the baseline's Dense(2048) + ReLU) ends in Dense(8) for the motor
    losses or Dense(3) + Dense(4) for PoseNet's; every other parameter keeps its name and shape."""
    config = make_config(head=head, width=0.125, num_classes=1000)
    config.model.outputs = outputs
    variables, out = _shapes(build_posenet(config.model), (3, 75, 75, 3))
    params = variables["params"]
    if motor:
        assert isinstance(out, cga.Motor) and out.coeffs.shape == (3, 8)
        assert set(params) - {"backbone"} == {"hidden", "motor"} and params["motor"]["kernel"].shape == (2048, 8)
    else:
        t, q = out
        assert t.shape == (3, 3) and q.shape == (3, 4) and "motor" not in params
    auto = make_config(head=head, width=0.125, num_classes=1000)
    trunk = _shapes(build_posenet(auto.model), (3, 75, 75, 3))[0]["params"]
    shared = set(params) & set(trunk)
    assert {"backbone"} <= shared and ("hidden" in shared) == (head != "pooled")
    for name in shared:
        assert jax.tree.map(lambda a: a.shape, params[name]) == jax.tree.map(lambda a: a.shape, trunk[name])


def test_unknown_outputs_are_rejected(make_config):
    config = make_config(head="baseline")
    config.model.outputs = "quaternion"
    with pytest.raises(ValueError, match="outputs must be one of"):
        _shapes(build_posenet(config.model), (1, 75, 75, 3))


def test_unknown_head_is_rejected(make_config):
    with pytest.raises(ValueError, match=r"head must be one of \('paper', 'pooled', 'baseline'\), got 'mlp'"):
        build_posenet(make_config(head="mlp").model)


def test_fast_init_follows_glorot_uniform_and_batchnorm_defaults(tiny_backbone):
    model = PoseNet(backbone=tiny_backbone(features=64), head="pooled")
    v = fast_init(model, jax.random.key(3), (2, 16, 16, 3))
    kernel = np.asarray(v["params"]["backbone"]["Conv_0"]["kernel"])  # (3, 3, 3, 64)
    limit = np.sqrt(6.0 / (27 + 576))
    assert kernel.shape == (3, 3, 3, 64)
    assert np.abs(kernel).max() <= limit and np.abs(kernel).max() > 0.95 * limit
    assert np.std(kernel) == pytest.approx(limit / np.sqrt(3), rel=0.1)
    np.testing.assert_array_equal(v["batch_stats"]["backbone"]["BatchNorm_0"]["var"], 1.0)
    np.testing.assert_array_equal(v["batch_stats"]["backbone"]["BatchNorm_0"]["mean"], 0.0)
    np.testing.assert_array_equal(v["params"]["motor"]["bias"], 0.0)
    other = fast_init(model, jax.random.key(4), (2, 16, 16, 3))
    assert not np.allclose(other["params"]["motor"]["kernel"], v["params"]["motor"]["kernel"])


def test_outputs_to_pose_normalises_and_fixes_sign():
    t, q = outputs_to_pose((jnp.ones((1, 3)), jnp.array([[-2.0, 0.0, 0.0, 0.0]])), 10.0)
    np.testing.assert_allclose(q, [[1.0, 0.0, 0.0, 0.0]])
    m = cga.motor_from_pose(jnp.array([[1.0, 2.0, 3.0]]), jnp.array([[-0.6, 0.0, 0.0, 0.8]]), 10.0)
    t, q = outputs_to_pose(m, 10.0)
    np.testing.assert_allclose(t, [[1.0, 2.0, 3.0]], atol=1e-5)
    np.testing.assert_allclose(q, [[0.6, 0.0, 0.0, -0.8]], atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("conv_impl,head_dtype", [("matmul", jnp.float32), ("xla", jnp.bfloat16)])
def test_bfloat16_dense_layers_compute_in_float32_with_matmul_convolutions(conv_impl, head_dtype, make_config):
    # XLA:CPU would upcast bfloat16 Dense layers after rounding their weights: with matrix-product
    # convolutions (the CPU path) the head and the classifier compute in float32; with lax.conv in dtype.
    config = make_config(head="paper", width=0.125, num_classes=1000)
    config.model.dtype, config.model.conv_impl = "bfloat16", conv_impl
    model = build_posenet(config.model)
    assert model.dtype == head_dtype
    images = jnp.zeros((2, 75, 75, 3))
    variables = jax.eval_shape(lambda: model.init(jax.random.key(0), images, train=False))
    _, state = jax.eval_shape(
        lambda v: model.apply(v, images, train=False, capture_intermediates=True, mutable=["intermediates"]),
        variables,
    )
    logits = state["intermediates"]["backbone"]["predictions"]["__call__"][0]
    assert logits.dtype == head_dtype


@pytest.mark.slow
@pytest.mark.parametrize("conv_impl", ["matmul", "xla"])
def test_pooled_conv_bn_equals_conv_bn_of_the_average_pool(conv_impl):
    # The pool branch computes avg_pool(x) -> 1x1 conv as 1x1 conv -> avg_pool (both linear, the pool's
    # weights channel-independent): same values, same batch statistics, same gradients.
    x = jnp.asarray(np.random.default_rng(5).normal(size=(2, 7, 6, 5)), jnp.float32)
    pooled = ConvBN(4, (1, 1), compute=make_compute(conv_impl), pooled=True)
    plain = ConvBN(4, (1, 1), compute=make_compute(conv_impl))
    variables = plain.init(jax.random.key(0), x, train=False)
    variables = {"params": variables["params"], "batch_stats": variables["batch_stats"]}

    def run(module, inputs, params):
        out, state = module.apply({**variables, "params": params}, inputs, train=True, mutable=["batch_stats"])
        return out, state["batch_stats"]

    out_pooled, stats_pooled = run(pooled, x, variables["params"])
    out_plain, stats_plain = run(plain, avg_pool_3x3_same(x), variables["params"])
    np.testing.assert_allclose(out_pooled, out_plain, rtol=1e-5, atol=1e-5)
    for a, b in zip(jax.tree.leaves(stats_pooled), jax.tree.leaves(stats_plain)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    cot = jnp.asarray(np.random.default_rng(6).normal(size=out_plain.shape), jnp.float32)
    g_pooled = jax.grad(lambda p, v: jnp.sum(run(pooled, v, p)[0] * cot), argnums=(0, 1))(variables["params"], x)
    g_plain = jax.grad(lambda p, v: jnp.sum(run(plain, avg_pool_3x3_same(v), p)[0] * cot), argnums=(0, 1))(
        variables["params"], x
    )
    for a, b in zip(jax.tree.leaves(g_pooled), jax.tree.leaves(g_plain)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)


def test_pooled_conv_bn_needs_a_pointwise_convolution():
    with pytest.raises(ValueError, match="1x1 stride-1"):
        ConvBN(4, (3, 3), pooled=True).init(jax.random.key(0), jnp.zeros((1, 5, 5, 2)), train=False)


@pytest.mark.parametrize("conv_impl, dtype, cls, act_dtype", [
    ("xla", "float32", XlaCompute, jnp.float32), ("xla", "bfloat16", XlaCompute, jnp.bfloat16),
    ("matmul", "float32", MatmulCompute, jnp.float32), ("matmul", "bfloat16", MatmulCompute, jnp.float32),
])
def test_make_compute_is_the_one_choice_of_layers_and_dtypes(conv_impl, dtype, cls, act_dtype):
    compute = make_compute(conv_impl, 0.25, dtype)
    assert type(compute) is cls and compute.conv_impl == conv_impl
    assert compute.dtype == jnp.dtype(dtype) and compute.act_dtype == act_dtype
    assert compute == make_compute(conv_impl, 0.25, dtype) and hash(compute) == hash(make_compute(conv_impl, 0.25, dtype))
    assert type(make_compute("auto", 1.0, "float32", "cpu")) is MatmulCompute
    assert type(make_compute("auto", 1.0, "bfloat16", "gpu")) is XlaCompute


def test_every_implementer_of_the_ops_protocol_has_its_operations():
    from posenet.cpu import folded
    from posenet.inception import _FlaxOps
    from posenet.keras_layout import _GraphOps

    implementers = [_FlaxOps(1.0, make_compute("xla"), False), _GraphOps(1.0), folded._Recorder(),
                    folded.FoldedOps(None, {})]
    assert all(isinstance(ops, InceptionOps) for ops in implementers)


@pytest.mark.slow
@pytest.mark.parametrize("head, outputs", [("paper", "auto"), ("baseline", "auto"), ("baseline", "motor"),
                                           ("pooled", "pose")])
def test_the_pose_head_alone_is_posenets_head(head, outputs, make_config, tiny_backbone):
    """PoseNet's head is a PoseHead sharing its scope: the head's parameters are PoseNet's own, and the
    head applied alone to the backbone's features gives PoseNet's outputs (in training too, dropout
    included)."""
    model = PoseNet(backbone=tiny_backbone(features=12), head=head, outputs=outputs, dropout=0.3)
    images = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (2, 16, 16, 3)), jnp.float32)
    variables = model.init({"params": jax.random.key(0), "dropout": jax.random.key(1)}, images, train=False)
    head_params = {k: v for k, v in variables["params"].items() if k != "backbone"}
    assert "pose_head" not in variables["params"] and head_params
    features = tiny_backbone(features=12).apply({"params": variables["params"]["backbone"],
                                                 "batch_stats": variables["batch_stats"]["backbone"]},
                                                images, train=False)
    alone = pose_head(model)
    assert isinstance(alone, PoseHead) and (alone.head, alone.outputs, alone.dropout) == (head, outputs, 0.3)
    for a, b in zip(jax.tree.leaves(model.apply(variables, images, train=False)),
                    jax.tree.leaves(alone.apply({"params": head_params}, features, train=False))):
        np.testing.assert_array_equal(a, b)
    rngs = {"dropout": jax.random.key(2)}
    trained, _ = model.apply(variables, images, train=True, rngs=rngs, mutable=["batch_stats"])
    features, _ = tiny_backbone(features=12).apply({"params": variables["params"]["backbone"],
                                                    "batch_stats": variables["batch_stats"]["backbone"]},
                                                   images, train=True, mutable=["batch_stats"])
    for a, b in zip(jax.tree.leaves(trained), jax.tree.leaves(alone.apply({"params": head_params}, features,
                                                                          train=True, rngs=rngs))):
        np.testing.assert_array_equal(a, b)
