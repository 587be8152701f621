"""Fixtures shared by the whole test suite."""

from __future__ import annotations

import os
import pathlib
import tempfile

import jax
import pytest

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
FIXTURES = REPO_ROOT / "tests" / "fixtures"


# Process-wide JAX options that experiments.core.runtime.configure_jax sets for a run.
_RUN_OPTIONS = ("jax_disable_most_optimizations", "jax_compilation_cache_dir",
                "jax_persistent_cache_min_compile_time_secs", "jax_persistent_cache_min_entry_size_bytes")


def pytest_collection_modifyitems(config, items):
    """Grouped (long) tests first: under pytest-xdist their worker starts on them at once, and the short
    tests fill the other worker meanwhile. The sort is stable, so the order is otherwise unchanged."""
    items.sort(key=lambda item: item.get_closest_marker("xdist_group") is None)


@pytest.fixture(autouse=True)
def _restore_run_options():
    """Undoes the JAX options a test's in-process training run set, so that no later test in the same
    process compiles with them (``make test`` runs two worker processes in no fixed order)."""
    saved = {name: _option(name) for name in _RUN_OPTIONS}
    yield
    for name, value in saved.items():
        if _option(name) != value:
            jax.config.update(name, value)


def _option(name: str):
    # Options with a context manager are attributes of jax.config; the others are read with read().
    return getattr(jax.config, name) if hasattr(jax.config, name) else jax.config.read(name)


@pytest.fixture
def x64():
    """Runs the test with 64-bit JAX types enabled (restored afterwards)."""
    with jax.enable_x64(True):
        yield


@pytest.fixture(scope="session")
def fixtures_dir() -> pathlib.Path:
    """``tests/fixtures``: small real files kept in the repository."""
    return FIXTURES


@pytest.fixture(scope="session", autouse=True)
def _session_tempdir(tmp_path_factory):
    """Points ``tempfile`` (and, through ``TMPDIR``, child processes) at a pytest-managed directory.

    TFDS creates an empty ``/tmp/tmp*tfds`` directory every time a builder is constructed over a data dir
    that is not prepared yet (``DatasetInfo.initialize_from_bucket``) and never removes it; the suite
    constructs ~150 such builders. Under pytest's base temp they are pruned with the other old runs.
    """
    root = tmp_path_factory.mktemp("tempfile")
    saved_tempdir, saved_env = tempfile.tempdir, os.environ.get("TMPDIR")
    tempfile.tempdir = str(root)
    os.environ["TMPDIR"] = str(root)
    yield root
    tempfile.tempdir = saved_tempdir
    if saved_env is None:
        os.environ.pop("TMPDIR", None)
    else:
        os.environ["TMPDIR"] = saved_env
