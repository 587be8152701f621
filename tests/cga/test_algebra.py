"""The Cayley table and the multivector products of G(4,0), checked against the clifford library."""

from __future__ import annotations

import numpy as np
import pytest
from cga_testing import (
    FULL_BLADES,
    MOTOR_BLADES,
    LAYOUT,
    assert_close,
    batch_shapes,
    blade_tuple,
    clifford_map,
    clifford_product,
    from_clifford,
    jitted,
    to_clifford,
)

import cga
from cga import algebra


def _blade(name: str) -> np.ndarray:
    """The basis blade ``name`` as a full-order coefficient vector, placed through clifford's own list."""
    return from_clifford(LAYOUT.blades_list[LAYOUT.bladeTupList.index(blade_tuple(name))])


def test_blade_orders_are_the_documented_conventions():
    assert cga.BLADE_NAMES == FULL_BLADES
    assert cga.MOTOR_BLADE_NAMES == MOTOR_BLADES


@pytest.mark.slow
def test_cayley_table_matches_clifford_blade_by_blade():
    for i, a in enumerate(FULL_BLADES):
        for j, b in enumerate(FULL_BLADES):
            expected = from_clifford(to_clifford(_blade(a)) * to_clifford(_blade(b)))
            np.testing.assert_array_equal(cga.CAYLEY_TABLE[i, j], expected, err_msg=f"{a} * {b}")


@pytest.mark.slow
def test_even_cayley_table_matches_clifford_on_the_motor_blades():
    # The motor-order table, looked up by blade name; and the product of two even blades is even.
    even = [FULL_BLADES.index(n) for n in MOTOR_BLADES]
    odd = [k for k in range(16) if k not in even]
    for i, a in enumerate(MOTOR_BLADES):
        for j, b in enumerate(MOTOR_BLADES):
            product = from_clifford(to_clifford(_blade(a)) * to_clifford(_blade(b)))
            np.testing.assert_array_equal(product[odd], 0)
            np.testing.assert_array_equal(cga.EVEN_CAYLEY_TABLE[i, j], product[even], err_msg=f"{a} * {b}")


def test_every_basis_vector_squares_to_plus_one():
    for k in range(1, 5):
        expected = np.eye(16)[0]
        np.testing.assert_array_equal(cga.CAYLEY_TABLE[k, k], expected, err_msg=FULL_BLADES[k])


def test_pseudoscalar_squares_to_one_commutes_with_even_and_anticommutes_with_odd_blades():
    # The fact behind the exact motor projection: (1 +- e1234)/2 are central idempotents of the even part.
    table = cga.CAYLEY_TABLE
    i4 = FULL_BLADES.index("e1234")
    np.testing.assert_array_equal(table[i4, i4], np.eye(16)[0])
    for k, name in enumerate(FULL_BLADES):
        sign = 1 if name == "1" or len(name[1:]) % 2 == 0 else -1
        np.testing.assert_array_equal(table[i4, k], sign * table[k, i4], err_msg=name)


@batch_shapes()
def test_geometric_product_matches_clifford(sample, batch_shape):
    a, b = sample.multivector(batch_shape), sample.multivector(batch_shape)
    assert_close(jitted(cga.geometric_product)(a, b), clifford_product(a, b), sample.dtype)


def test_geometric_product_broadcasts_batch_axes(sample):
    a, b = sample.multivector((3, 1)), sample.multivector((1, 4))
    out = jitted(cga.geometric_product)(a, b)
    assert_close(out, clifford_product(a, b), sample.dtype)  # (3, 4, 16), each pair by clifford


@batch_shapes()
def test_geometric_product_is_associative(sample, batch_shape):
    a, b, c = (sample.multivector(batch_shape) for _ in range(3))
    gp = jitted(cga.geometric_product)
    assert_close(gp(gp(a, b), c), np.asarray(gp(a, gp(b, c)), np.float64), sample.dtype, ulps=256)


@batch_shapes()
def test_reverse_matches_clifford(sample, batch_shape):
    a = sample.multivector(batch_shape)
    assert_close(jitted(cga.reverse)(a), clifford_map(lambda x: ~x, a), sample.dtype, ulps=0)


@batch_shapes()
def test_reverse_of_a_product_is_the_product_of_the_reverses_swapped(sample, batch_shape):
    a, b = sample.multivector(batch_shape), sample.multivector(batch_shape)
    gp, rev = jitted(cga.geometric_product), jitted(cga.reverse)
    assert_close(rev(gp(a, b)), np.asarray(gp(rev(b), rev(a)), np.float64), sample.dtype)


@batch_shapes()
def test_grade_matches_clifford_and_the_grades_sum_to_the_whole(sample, batch_shape):
    a = sample.multivector(batch_shape)
    parts = [cga.grade(a, k) for k in range(5)]
    for k, part in enumerate(parts):
        assert_close(part, clifford_map(lambda x, k=k: x(k), a), sample.dtype, ulps=0)
    assert_close(sum(np.asarray(p) for p in parts), a, sample.dtype, ulps=0)


@pytest.mark.parametrize("k", [-1, 5, 1.5])
def test_grade_rejects_grades_outside_0_to_4(k):
    with pytest.raises(ValueError, match="grade k must be one of 0..4"):
        cga.grade(np.zeros(16), k)


def test_sub_table_refuses_to_truncate_a_product():
    with pytest.raises(ValueError, match="leaves the output blades"):
        algebra.sub_table(algebra.EVEN_INDICES, algebra.VECTOR_INDICES, algebra.VECTOR_INDICES)
