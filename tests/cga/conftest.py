"""Fixtures of the ``cga`` tests: the dtype every sampled test runs in and its seeded :class:`Sampler`.

``cga_testing`` (the shared sampler, the ``batch_shapes`` decorator and the independent references) is
imported by the test modules as a top-level module: this folder goes on ``sys.path`` (the tests run with
``--import-mode=importlib`` and have no ``__init__.py``).
"""

from __future__ import annotations

import os
import sys
import zlib

import jax
import numpy as np
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import cga_testing  # noqa: E402


@pytest.fixture(params=cga_testing.DTYPES, ids=[np.dtype(d).name for d in cga_testing.DTYPES])
def dtype(request):
    """float32 (64-bit JAX types off, as in training) or float64 (64-bit types on for this test)."""
    dtype = np.dtype(request.param)
    with jax.enable_x64(dtype == np.float64):
        yield dtype


#: Added to every seed: ``CGA_TEST_SEED=7 pytest tests/cga`` reruns the suite on other random inputs.
SEED_OFFSET = int(os.environ.get("CGA_TEST_SEED", "0"))


@pytest.fixture
def sample(request, dtype) -> cga_testing.Sampler:
    """A :class:`cga_testing.Sampler` in ``dtype``, seeded from the test's node id (stable across runs) plus
    ``CGA_TEST_SEED``; a failing test's ``Sampler(seed=...)`` is in its report."""
    return cga_testing.Sampler(zlib.crc32(request.node.nodeid.encode()) + SEED_OFFSET, dtype)
