"""Every benchmark's ``--quick`` smoke run: ``python -m benchmarks.<name> --quick`` from the repository root.

Each must exit with status 0 and print, as its last line, one JSON object with exactly the keys of the
full run (``make bench``, default flags; see each module's docstring) and finite, positive throughput
figures (``train_step --quick`` skips the Keras side, so only its Flax figure).
The runs are slow (importing JAX or TensorFlow, compiling Inception v3, numba compiling clifford's
product), so they are marked ``slow``.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import subprocess
import sys

import pytest

from benchmarks import refine

REPO = pathlib.Path(__file__).resolve().parents[2]
TIMEOUT_S = 900  # per benchmark; a busy 2-core machine needed 15 s to 5 min for each
OUTPUT_TAIL_CHARS = 3000  # of stdout and stderr shown when a run fails

pytestmark = pytest.mark.slow  # each run takes 10 to 90 s of CPU time

# benchmark -> (keys of its last line, the keys among them that are throughput figures)
EXPECTED = {
    "motor_ops": (
        {"compose_per_s", "from_pose_per_s", "to_pose_per_s", "clifford_compose_per_s", "numpy_compose_per_s",
         "n", "device", "platform"},
        {"compose_per_s", "from_pose_per_s", "to_pose_per_s", "clifford_compose_per_s", "numpy_compose_per_s"},
    ),
    "input_pipeline": (
        {"images_per_s", "batches_per_s", "workers", "batch_size", "image_size", "color_jitter", "timed_batches",
         "frames_prepared", "prepare_s"},
        {"images_per_s", "batches_per_s"},
    ),
    "train_step": (  # --quick skips the Keras side: its figures are null
        {"flax_images_per_s", "keras_images_per_s", "ratio", "batch", "resolution", "device", "flax_dtype",
         "flax_conv_impl", "keras_policy", "xla_flags", "keep_freed_memory", "flax_compile_s", "keras_build_s"},
        {"flax_images_per_s"},
    ),
    "refine": (
        set(refine.KEYS),
        {"network_seconds_per_query", "regressed_refine_seconds_per_query", "retrieval_refine_seconds_per_query",
         "mean_pose_refine_seconds_per_query", "map_frames", "map_points"},
    ),
    "localize": (
        {"flax_images_per_s", "keras_images_per_s", "ratio", "batch", "dtype", "device", "resolution",
         "keras_dtype", "rounds", "xla_flags", "keep_freed_memory", "flax_compile_s", "keras_build_s", "path",
         "convolutions", "flax_best_round_images_per_s", "keras_best_round_images_per_s", "ratio_best_rounds"},
        {"flax_images_per_s", "keras_images_per_s", "flax_best_round_images_per_s",
         "keras_best_round_images_per_s"},
    ),
}


@pytest.fixture(scope="module")
def bench_env(tmp_path_factory) -> dict:
    """Child environment: repo importable, CPU only, no inherited XLA flags, one compilation cache for
    the module (``train_step`` and ``localize`` initialise the same network)."""
    env = dict(os.environ, PYTHONPATH=str(REPO), JAX_PLATFORMS="cpu",
               JAX_COMPILATION_CACHE_DIR=str(tmp_path_factory.mktemp("xla_cache")))
    env.pop("XLA_FLAGS", None)
    return env


def run_quick(name: str, env: dict) -> dict:
    """Runs ``benchmarks.<name> --quick``; asserts status 0 and returns its last stdout line, parsed."""
    proc = subprocess.run([sys.executable, "-m", f"benchmarks.{name}", "--quick"], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=TIMEOUT_S)
    tail = f"stdout:\n{proc.stdout[-OUTPUT_TAIL_CHARS:]}\nstderr:\n{proc.stderr[-OUTPUT_TAIL_CHARS:]}"
    assert proc.returncode == 0, f"{name} --quick exited {proc.returncode}\n{tail}"
    lines = proc.stdout.strip().splitlines()
    assert lines, f"{name} --quick printed nothing\n{tail}"
    return json.loads(lines[-1])


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_quick_run_prints_the_documented_json(name, bench_env):
    keys, throughput = EXPECTED[name]
    result = run_quick(name, bench_env)
    assert set(result) == keys
    for key in sorted(throughput):
        value = result[key]
        assert isinstance(value, (int, float)) and math.isfinite(value) and value > 0, (key, value)
