"""posenet.cpu.conv: convolution as matrix products equals lax.conv (values and both gradients), and the
``conv_impl`` policy."""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from posenet.cpu.conv import MAX_ROW_SHIFT_OVERHEAD, MatmulConv, conv2d_as_matmul, conv_geometry, resolve_conv_impl

CASES = [((1, 1), (1, 1), "SAME"), ((3, 3), (1, 1), "SAME"), ((3, 3), (2, 2), "VALID"),
         ((3, 3), (1, 1), "VALID"), ((1, 7), (1, 1), "SAME"), ((7, 1), (1, 1), "SAME"), ((5, 5), (1, 1), "SAME")]
# Every stride-1 case in both forms: im2col of the whole kernel, and the row-shift form (shift_rows).
FORM_CASES = [
    pytest.param(k, s, p, shift, id=f"{k[0]}x{k[1]}-s{s[0]}-{p}-{'shift_rows' if shift else 'im2col'}")
    for k, s, p in CASES for shift in ((False, True) if s == (1, 1) else (False,))
]


def _reference(x, kernel, strides, padding):
    return jax.lax.conv_general_dilated(x, kernel, strides, padding, dimension_numbers=("NHWC", "HWIO", "NHWC"),
                                        precision=jax.lax.Precision.HIGHEST)


def _inputs(kernel_size, seed=0, shape=(2, 11, 10, 4), c_out=6):
    rng = np.random.default_rng(seed)
    x = jnp.asarray(rng.normal(size=shape), jnp.float32)
    kernel = jnp.asarray(rng.normal(size=(*kernel_size, shape[-1], c_out)), jnp.float32)
    return x, kernel


@pytest.mark.slow
@pytest.mark.parametrize("kernel_size,strides,padding,shift_rows", FORM_CASES)
def test_matmul_convolution_and_its_gradients_equal_lax_conv(kernel_size, strides, padding, shift_rows):
    x, kernel = _inputs(kernel_size)
    geom = conv_geometry(x.shape[1:3], kernel_size, strides, padding, shift_rows=shift_rows)
    assert geom.shift_rows == shift_rows
    ours = conv2d_as_matmul(x, kernel, geom)
    ref = _reference(x, kernel, strides, padding)
    assert ours.shape == ref.shape and ours.dtype == jnp.float32
    np.testing.assert_allclose(ours, ref, rtol=1e-5, atol=1e-5)
    # A non-uniform cotangent, so that every tap and every output pixel is weighted differently.
    cotangent = jnp.asarray(np.random.default_rng(1).normal(size=ref.shape), jnp.float32)
    _, vjp_ours = jax.vjp(lambda a, b: conv2d_as_matmul(a, b, geom), x, kernel)
    _, vjp_ref = jax.vjp(lambda a, b: _reference(a, b, strides, padding), x, kernel)
    for g_ours, g_ref in zip(vjp_ours(cotangent), vjp_ref(cotangent)):
        assert g_ours.shape == g_ref.shape and g_ours.dtype == g_ref.dtype
        np.testing.assert_allclose(g_ours, g_ref, rtol=1e-4, atol=1e-4)


def test_stride_two_gradient_reaches_only_sampled_pixels():
    # 3x3 stride 2 "VALID" on a 8x8 input samples rows/cols 0..6: row and column 7 get no gradient.
    x, kernel = _inputs((3, 3), shape=(1, 8, 8, 2), c_out=3)
    geom = conv_geometry(x.shape[1:3], (3, 3), (2, 2), "VALID")
    dx = jax.grad(lambda a: jnp.sum(conv2d_as_matmul(a, kernel, geom)))(x)
    assert np.all(np.asarray(dx)[:, 7, :, :] == 0) and np.all(np.asarray(dx)[:, :, 7, :] == 0)
    assert np.all(np.asarray(dx)[:, :7, :7, :] != 0)


@pytest.mark.slow
def test_bfloat16_operands_accumulate_in_float32():
    x, kernel = _inputs((3, 3), shape=(2, 9, 9, 16), c_out=8)
    geom = conv_geometry(x.shape[1:3], (3, 3), (1, 1), "SAME", jnp.bfloat16)
    ours = conv2d_as_matmul(x, kernel, geom)
    assert ours.dtype == jnp.float32
    # Exactly the float32 convolution of the bfloat16-rounded operands (products of two bf16 are exact in f32).
    ref = _reference(x.astype(jnp.bfloat16).astype(jnp.float32), kernel.astype(jnp.bfloat16).astype(jnp.float32),
                     (1, 1), "SAME")
    np.testing.assert_allclose(ours, ref, rtol=1e-5, atol=1e-4)
    dx, dk = jax.grad(lambda a, b: jnp.sum(conv2d_as_matmul(a, b, geom) ** 2), argnums=(0, 1))(x, kernel)
    dx_ref, dk_ref = jax.grad(lambda a, b: jnp.sum(_reference(a, b, (1, 1), "SAME") ** 2), argnums=(0, 1))(x, kernel)
    assert dx.dtype == jnp.float32 and dk.dtype == jnp.float32
    for g, r in ((dx, dx_ref), (dk, dk_ref)):
        assert float(jnp.linalg.norm(g - r) / jnp.linalg.norm(r)) < 2e-2  # bfloat16 has an 8-bit mantissa


def _round_bf16(a):
    return a.astype(jnp.bfloat16).astype(jnp.float32)


@pytest.mark.slow
# The filter-gradient product has K = kh*kw*c_in rows and c_out columns (row-shift form: kw*c_in and
# kh*c_out). c_out = 2 puts the columns below the rows in every im2col case and most row-shift ones: the
# transposed product (g^T patches)^T. c_out = 40 puts them at or above for the 1x1, 3x3 and 7-tap
# kernels and every row-shift case: the plain patches^T g.
@pytest.mark.parametrize("c_out", [2, 40])
@pytest.mark.parametrize("kernel_size,strides,padding,shift_rows", FORM_CASES)
def test_bfloat16_operands_give_the_float32_convolution_of_the_rounded_operands(
    kernel_size, strides, padding, shift_rows, c_out
):
    # With bfloat16 operands every product is exact in float32, so the result and both gradients equal the
    # float32 convolution of the rounded input, kernel and cotangent up to summation order.
    x, kernel = _inputs(kernel_size, seed=3, c_out=c_out)
    geom = conv_geometry(x.shape[1:3], kernel_size, strides, padding, jnp.bfloat16, shift_rows=shift_rows)
    x_r, kernel_r = _round_bf16(x), _round_bf16(kernel)
    out, vjp_ours = jax.jit(lambda a, b: jax.vjp(lambda u, v: conv2d_as_matmul(u, v, geom), a, b))(x, kernel)
    ref, vjp_ref = jax.vjp(lambda a, b: _reference(a, b, strides, padding), x_r, kernel_r)
    np.testing.assert_allclose(out, ref, rtol=1e-5, atol=1e-4)
    cotangent = _round_bf16(jnp.asarray(np.random.default_rng(4).normal(size=ref.shape), jnp.float32))
    for g_ours, g_ref in zip(jax.jit(vjp_ours)(cotangent), vjp_ref(cotangent)):
        assert g_ours.shape == g_ref.shape and g_ours.dtype == jnp.float32
        np.testing.assert_allclose(g_ours, g_ref, rtol=1e-5, atol=1e-4)


def test_matmul_convolution_is_jit_and_vmap_friendly():
    x, kernel = _inputs((3, 3))
    geom = conv_geometry(x.shape[1:3], (3, 3), (1, 1), "SAME")
    f = jax.jit(conv2d_as_matmul, static_argnums=2)
    np.testing.assert_allclose(f(x, kernel, geom), conv2d_as_matmul(x, kernel, geom), rtol=1e-6, atol=1e-6)
    stacked = jax.vmap(lambda k: conv2d_as_matmul(x, k, geom))(jnp.stack([kernel, 2 * kernel]))
    np.testing.assert_allclose(stacked[1], 2 * stacked[0], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("kwargs,message", [
    (dict(input_hw=(8, 8), kernel_size=(3, 3), strides=(2, 2), padding="SAME"), "SAME padding with stride 1"),
    (dict(input_hw=(8, 8), kernel_size=(3, 3), strides=(1, 1), padding="FULL"), "padding must be"),
    (dict(input_hw=(2, 8), kernel_size=(3, 3), strides=(1, 1), padding="VALID"), "smaller than the 3x3 kernel"),
])
def test_bad_geometry_is_rejected_with_a_clear_message(kwargs, message):
    with pytest.raises(ValueError, match=message):
        conv_geometry(**kwargs)


@pytest.mark.parametrize("input_hw,kernel_size,strides,padding,expected", [
    ((25, 25), (3, 3), (1, 1), "SAME", True),     # 2 extra rows on 25: 8 %
    ((25, 25), (5, 5), (1, 1), "SAME", True),     # 4 on 25: 16 %
    ((111, 111), (3, 3), (1, 1), "VALID", True),  # 2 on 109
    ((5, 5), (3, 3), (1, 1), "SAME", False),      # 2 on 5: 40 %
    ((12, 12), (3, 3), (1, 1), "VALID", True),    # 2 on 10: exactly the 20 % allowed
    ((11, 11), (3, 3), (1, 1), "VALID", False),   # 2 on 9: 22 %
    ((12, 12), (1, 7), (1, 1), "SAME", False),    # one row: nothing to shift
    ((12, 12), (7, 1), (1, 1), "SAME", False),    # one column: the whole kernel would be output shifts
    ((111, 111), (3, 3), (2, 2), "VALID", False),
])
def test_row_shift_form_is_chosen_where_it_adds_at_most_a_fifth_of_the_products(
    input_hw, kernel_size, strides, padding, expected
):
    assert MAX_ROW_SHIFT_OVERHEAD == 0.2
    assert conv_geometry(input_hw, kernel_size, strides, padding).shift_rows == expected


def test_row_shift_form_needs_stride_one():
    with pytest.raises(ValueError, match="shift_rows needs stride 1"):
        conv_geometry((9, 9), (3, 3), (2, 2), "VALID", shift_rows=True)


def test_input_of_another_size_than_the_geometry_is_rejected():
    x, kernel = _inputs((3, 3))
    geom = conv_geometry((12, 12), (3, 3), (1, 1), "SAME")
    with pytest.raises(ValueError, match="differs from the geometry"):
        conv2d_as_matmul(x, kernel, geom)


@pytest.mark.slow
@pytest.mark.parametrize("kernel,strides,padding", [((1, 1), (1, 1), "SAME"), ((3, 3), (2, 2), "VALID"),
                                                    ((1, 7), (1, 1), "SAME"), ((5, 5), (1, 1), "SAME")])
def test_matmul_conv_layer_equals_flax_conv_with_the_same_kernel(kernel, strides, padding):
    x = jnp.asarray(np.random.default_rng(1).normal(size=(2, 11, 10, 4)), jnp.float32)
    ours = MatmulConv(6, kernel, strides, padding)
    variables = ours.init(jax.random.key(0), x)
    ref = nn.Conv(6, kernel, strides=strides, padding=padding, use_bias=False)
    np.testing.assert_allclose(ours.apply(variables, x), ref.apply(variables, x), rtol=1e-5, atol=1e-5)


def test_auto_conv_impl_is_matmul_on_cpu_for_wide_or_bfloat16_networks_and_xla_elsewhere():
    assert resolve_conv_impl("auto", 1.0, "cpu") == "matmul" and resolve_conv_impl("auto", 0.5, "cpu") == "matmul"
    assert resolve_conv_impl("auto", 0.25, "cpu") == "xla"  # narrow networks: im2col costs more than it saves
    assert resolve_conv_impl("auto", 0.25, "cpu", "bfloat16") == "matmul"  # lax.conv upcasts bfloat16 on CPU
    assert resolve_conv_impl("auto", 0.25, "gpu", "bfloat16") == "xla"
    assert resolve_conv_impl("auto", 1.0, "gpu") == "xla" and resolve_conv_impl("auto", 1.0, "tpu") == "xla"
    assert resolve_conv_impl("xla", 1.0, "cpu") == "xla" and resolve_conv_impl("matmul", 0.25, "gpu") == "matmul"
    with pytest.raises(ValueError, match="conv_impl must be one of"):
        resolve_conv_impl("cudnn", 1.0, "cpu")
