"""The Cayley table and the multivector products of G(4,0), checked against the clifford library."""

from __future__ import annotations

import clifford
import jax.numpy as jnp
import numpy as np
import pytest

import cga
from cga import algebra

LAYOUT, _ = clifford.Cl(4)


def _to_ours(mv: clifford.MultiVector) -> np.ndarray:
    """clifford's coefficients re-ordered into our full order (by blade tuple, not by position)."""
    order = [LAYOUT.bladeTupList.index(_tuple(name)) for name in cga.BLADE_NAMES]
    return np.asarray(mv.value)[order]


def _tuple(name: str) -> tuple[int, ...]:
    return () if name == "1" else tuple(int(c) for c in name[1:])


def _from_ours(x: np.ndarray) -> clifford.MultiVector:
    value = np.zeros(16)
    for k, name in enumerate(cga.BLADE_NAMES):
        value[LAYOUT.bladeTupList.index(_tuple(name))] = x[k]
    return clifford.MultiVector(LAYOUT, value)


def test_blade_orders_are_the_documented_conventions():
    assert cga.BLADE_NAMES == (
        "1", "e1", "e2", "e3", "e4", "e12", "e13", "e14", "e23", "e24", "e34",
        "e123", "e124", "e134", "e234", "e1234",
    )
    assert cga.MOTOR_BLADE_NAMES == ("1", "e12", "e13", "e14", "e23", "e24", "e34", "e1234")


def test_cayley_table_matches_clifford_blade_by_blade():
    basis = np.eye(16)
    for i in range(16):
        for j in range(16):
            expected = _to_ours(_from_ours(basis[i]) * _from_ours(basis[j]))
            np.testing.assert_array_equal(cga.CAYLEY_TABLE[i, j], expected, err_msg=f"{i} {j}")


def test_every_basis_vector_squares_to_plus_one():
    for k in range(1, 5):
        assert cga.CAYLEY_TABLE[k, k, 0] == 1 and np.count_nonzero(cga.CAYLEY_TABLE[k, k]) == 1


def test_geometric_product_matches_clifford_on_random_multivectors(x64):
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 20, 16))
    ours = np.asarray(cga.geometric_product(jnp.asarray(a), jnp.asarray(b)))
    for k in range(20):
        np.testing.assert_allclose(ours[k], _to_ours(_from_ours(a[k]) * _from_ours(b[k])), atol=1e-12)


def test_bilinear_equals_dense_einsum_over_the_table(x64):
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(2, 7, 16))
    dense = np.einsum("ni,nj,ijk->nk", a, b, cga.CAYLEY_TABLE.astype(np.float64))
    np.testing.assert_allclose(np.asarray(cga.geometric_product(a, b)), dense, atol=1e-12)
    e = np.asarray(algebra.EVEN_INDICES)
    dense_even = np.einsum("ni,nj,ijk->nk", a[:, e], b[:, e], cga.EVEN_CAYLEY_TABLE.astype(np.float64))
    np.testing.assert_allclose(np.asarray(algebra.even_product(a[:, e], b[:, e])), dense_even, atol=1e-12)


def test_geometric_product_is_associative(x64):
    rng = np.random.default_rng(2)
    a, b, c = (jnp.asarray(x) for x in rng.normal(size=(3, 10, 16)))
    left = cga.geometric_product(cga.geometric_product(a, b), c)
    right = cga.geometric_product(a, cga.geometric_product(b, c))
    np.testing.assert_allclose(np.asarray(left), np.asarray(right), atol=1e-11)


def test_product_broadcasts_batch_axes(x64):
    rng = np.random.default_rng(3)
    a = rng.normal(size=(3, 1, 16))
    b = rng.normal(size=(1, 4, 16))
    out = cga.geometric_product(a, b)
    assert out.shape == (3, 4, 16)
    np.testing.assert_allclose(np.asarray(out[2, 3]), np.asarray(cga.geometric_product(a[2, 0], b[0, 3])), atol=1e-12)


def test_reverse_matches_clifford_and_reverses_products(x64):
    rng = np.random.default_rng(4)
    a, b = rng.normal(size=(2, 16))
    np.testing.assert_allclose(np.asarray(cga.reverse(a)), _to_ours(~_from_ours(a)), atol=1e-15)
    lhs = cga.reverse(cga.geometric_product(a, b))
    rhs = cga.geometric_product(cga.reverse(b), cga.reverse(a))
    np.testing.assert_allclose(np.asarray(lhs), np.asarray(rhs), atol=1e-12)


def test_grade_matches_clifford_and_parts_sum_to_the_whole(x64):
    rng = np.random.default_rng(5)
    a = rng.normal(size=16)
    for k in range(5):
        np.testing.assert_allclose(np.asarray(cga.grade(a, k)), _to_ours(_from_ours(a)(k)), atol=1e-15)
    np.testing.assert_allclose(sum(np.asarray(cga.grade(a, k)) for k in range(5)), a)
    with pytest.raises(ValueError, match="grade k must be one of 0..4"):
        cga.grade(a, 5)


def test_pseudoscalar_squares_to_one_and_commutes_with_even_elements():
    # The fact behind the exact motor projection: (1 +- e1234)/2 are central idempotents of the even part.
    table = cga.CAYLEY_TABLE
    i4 = cga.BLADE_NAMES.index("e1234")
    assert table[i4, i4, 0] == 1
    for k in algebra.EVEN_INDICES:
        np.testing.assert_array_equal(table[i4, k], table[k, i4])
    for k in algebra.ODD_INDICES:
        np.testing.assert_array_equal(table[i4, k], -table[k, i4])


def test_even_table_is_the_full_table_restricted_to_motor_blades():
    e = list(algebra.EVEN_INDICES)
    np.testing.assert_array_equal(cga.EVEN_CAYLEY_TABLE, cga.CAYLEY_TABLE[np.ix_(e, e, e)])
    assert not np.any(np.delete(cga.CAYLEY_TABLE[np.ix_(e, e)], e, axis=-1))


def test_sub_table_refuses_to_truncate_a_product():
    with pytest.raises(ValueError, match="leaves the output blades"):
        algebra.sub_table(algebra.EVEN_INDICES, algebra.VECTOR_INDICES, algebra.VECTOR_INDICES)


def test_products_keep_float32():
    a = jnp.ones((2, 16), jnp.float32)
    assert cga.geometric_product(a, a).dtype == jnp.float32
    assert cga.reverse(a).dtype == jnp.float32


def test_products_keep_float64(x64):
    a = jnp.ones((2, 16), jnp.float64)
    assert cga.geometric_product(a, a).dtype == jnp.float64
