"""Fixtures shared by the whole test suite."""

from __future__ import annotations

import os
import pathlib
import tempfile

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
