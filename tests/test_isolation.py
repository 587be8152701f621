"""The suite's own isolation (tests/conftest.py): no fixture leaves process-wide JAX options behind."""

from __future__ import annotations

import jax
import pytest


def _leak():
    """Sets an option the way an in-process training run does (``experiments.core.runtime``)."""
    jax.config.update("jax_disable_most_optimizations", True)
    return "trained"


@pytest.fixture(scope="module")
def leaky_module_fixture():
    return _leak()


@pytest.fixture(scope="session")
def leaky_session_fixture():
    return _leak()


def test_a_module_fixture_cannot_leave_jax_options_behind(leaky_module_fixture):
    assert leaky_module_fixture == "trained"
    assert not jax.config.read("jax_disable_most_optimizations")


def test_a_session_fixture_cannot_leave_jax_options_behind(leaky_session_fixture):
    assert leaky_session_fixture == "trained"
    assert not jax.config.read("jax_disable_most_optimizations")
