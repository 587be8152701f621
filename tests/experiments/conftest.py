"""Session fixtures of the experiments tests: the tiny dataset and one shared XLA compilation cache.

Training runs here (in-process and in subprocesses) use the same tiny config, so after the first
compilation the others load the executables from the persistent cache instead of compiling again. The
training tests form one xdist group (``tiny_scene``), so that under ``make test``'s two workers they
share one dataset, one cache and one compilation, on one worker, while the other tests fill the other.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, HERE)


# Child: trains the JSON config argv[1] in workdir argv[2] on 4 forced CPU devices.
FOUR_DEVICES_CHILD = """
import json, sys, jax, ml_collections
import tiny_config
from experiments.training import loop
assert jax.device_count() == 4, jax.devices()
loop.train_and_evaluate(ml_collections.ConfigDict(json.loads(sys.argv[1])), sys.argv[2])
print("devices", jax.device_count())
"""

BACKGROUND_STEPS = 2


@pytest.fixture(scope="session")
def tiny_env(tmp_path_factory):
    """``{"data_dir", "cache_dir"}``: the prepared tiny_pose_scene and this session's compilation cache."""
    import tiny_config
    from datasets import frames

    root = tmp_path_factory.mktemp("experiments")
    env = {"data_dir": str(root / "tfds"), "cache_dir": str(root / "xla_cache")}
    config = tiny_config.get_config()
    config.data_dir = env["data_dir"]
    frames.prepare(config)
    return env


@pytest.fixture(scope="session")
def background_runs(tiny_env, tmp_path_factory):
    """The 4-device and the 2-process runs (``BACKGROUND_STEPS`` steps each), started in the background
    when first asked for, so that their compilations overlap with the in-process runs; their tests wait
    for them. Yields ``{"four_devices": (Popen, workdir), "distributed": ([Popen] * 2, workdir)}``."""
    root = tmp_path_factory.mktemp("background")
    four_dir = str(root / "four_devices")
    four_config = make_config(tiny_env, num_train_steps=BACKGROUND_STEPS)
    four = subprocess.Popen(
        [sys.executable, "-c", FOUR_DEVICES_CHILD, dump(four_config), four_dir], cwd=REPO,
        env=subprocess_env(XLA_FLAGS="--xla_force_host_platform_device_count=4"),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    dist_dir = str(root / "distributed")
    port = free_port()
    flags = config_flags(tiny_env, num_train_steps=BACKGROUND_STEPS, checkpoint_every_steps=0)
    dist = [
        subprocess.Popen(
            [sys.executable, "-m", "experiments.train", *flags, f"--workdir={dist_dir}",
             f"--coordinator_address=localhost:{port}", "--num_processes=2", f"--process_id={i}"],
            cwd=REPO, env=subprocess_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for i in range(2)
    ]
    yield {"four_devices": (four, four_dir), "distributed": (dist, dist_dir)}
    for proc in [four, *dist]:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.fixture(scope="session")
def uninterrupted(tiny_env, tmp_path_factory):
    """Absolute workdir of one uninterrupted 12-step run of the tiny config, trained with a relative
    ``--workdir`` (as ``make demo`` passes ``runs/demo``). Tests that change it work on a copy."""
    from experiments.training import loop

    parent = tmp_path_factory.mktemp("uninterrupted")
    cwd = os.getcwd()
    os.chdir(parent)
    try:
        loop.train_and_evaluate(make_config(tiny_env), "run")
    finally:
        os.chdir(cwd)
    return str(parent / "run")


STORED_RUNS = os.path.join(REPO, "tests", "fixtures", "predictions", "runs")


@pytest.fixture(scope="session")
def stored_runs(tiny_env, tmp_path_factory):
    """The three stored tiny runs of ``tests/fixtures/predictions`` (width 0.03, 12 steps: ``a`` and ``b``,
    seeds 0 and 1 of one config, and ``learned``, with a learned motor variance), copied, their
    ``data_dir`` the session's tiny dataset (the same frames): trained runs without training them."""
    root = tmp_path_factory.mktemp("stored_runs")
    for name in ("a", "b", "learned"):
        target = root / name
        shutil.copytree(os.path.join(STORED_RUNS, name), target)
        path = target / "config.json"
        config = json.loads(path.read_text())
        config.update(data_dir=tiny_env["data_dir"], compilation_cache_dir=tiny_env["cache_dir"])
        path.write_text(json.dumps(config))
    return root


def copy_run(workdir: str, target) -> str:
    """A copy of the run directory ``workdir`` at ``target`` (returned as str)."""
    shutil.copytree(workdir, target)
    return str(target)


def make_config(env, **overrides):
    """The tiny config with the session's data and cache dirs and ``overrides`` (dotted keys)."""
    import tiny_config

    config = tiny_config.get_config()
    config.data_dir = env["data_dir"]
    config.compilation_cache_dir = env["cache_dir"]
    for key, value in overrides.items():
        node = config
        *path, last = key.split(".")
        for p in path:
            node = node[p]
        node[last] = value
    return config


def config_flags(env, **overrides) -> list[str]:
    """Command-line flags selecting the same config as :func:`make_config` for ``experiments.train``."""
    flags = [f"--config={os.path.join(HERE, 'tiny_config.py')}", f"--config.data_dir={env['data_dir']}",
             f"--config.compilation_cache_dir={env['cache_dir']}"]
    flags += [f"--config.{k}={v}" for k, v in overrides.items()]
    return flags


def subprocess_env(**extra) -> dict:
    """Environment for child Python processes: repo importable, CPU only, extra variables."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([REPO, HERE]), JAX_PLATFORMS="cpu")
    env.pop("XLA_FLAGS", None)
    env.update(extra)
    return env


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def run_child(code: str, args: list[str], env: dict, timeout: float = 240) -> subprocess.CompletedProcess:
    """Runs ``python -c code args...`` from the repo root and returns the finished process."""
    return subprocess.run([sys.executable, "-c", code, *args], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=timeout)


def dump(config) -> str:
    return json.dumps(config.to_dict())
