"""The suite's own isolation (tests/conftest.py): no fixture leaves process-wide JAX options behind."""

from __future__ import annotations

import jax
import pytest


@pytest.fixture(scope="module")
def leaky_shared_fixture():
    """Sets an option the way an in-process training run does (``experiments.core.runtime``)."""
    jax.config.update("jax_disable_most_optimizations", True)
    return "trained"


def test_a_shared_fixture_cannot_leave_jax_options_behind(leaky_shared_fixture):
    assert leaky_shared_fixture == "trained"
    assert not jax.config.read("jax_disable_most_optimizations")
