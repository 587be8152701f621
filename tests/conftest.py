"""Fixtures shared by the whole test suite."""

from __future__ import annotations

import pathlib

import jax
import pytest

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
FIXTURES = REPO_ROOT / "tests" / "fixtures"


@pytest.fixture
def x64():
    """Runs the test with 64-bit JAX types enabled (restored afterwards)."""
    with jax.enable_x64(True):
        yield


@pytest.fixture(scope="session")
def fixtures_dir() -> pathlib.Path:
    """``tests/fixtures``: small real files kept in the repository."""
    return FIXTURES
