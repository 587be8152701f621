"""Checkpoint files: a process killed (SIGKILL) in the middle of a write leaves a readable latest
checkpoint; relative workdirs work."""

from __future__ import annotations

import pytest

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np

from experiments.core import checkpointing

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

# The child keeps writing checkpoints whose arrays are filled with their step number; 16 MiB each so a
# write takes long enough to be interrupted.
CHILD = textwrap.dedent(
    """
    import sys, numpy as np
    from experiments.core import checkpointing
    ckpt = checkpointing.Checkpointer(sys.argv[1], keep=2)
    step = 0
    while True:
        step += 1
        state = {"w": np.full((4, 1024, 1024), step, np.float32), "step": np.asarray(step)}
        ckpt.save(step, state, {"step": step})
        ckpt.wait()
        if step == 1:
            print("saved", flush=True)
    """
)


def _tmp_dirs(directory: str) -> list[str]:
    try:
        return [n for n in os.listdir(directory) if "tmp" in n]
    except FileNotFoundError:
        return []


@pytest.mark.slow
def test_kill_during_checkpoint_write_leaves_readable_latest(tmp_path):
    workdir = str(tmp_path / "run")
    ckdir = os.path.join(workdir, checkpointing.LATEST_DIR)
    env = dict(os.environ, PYTHONPATH=REPO, JAX_PLATFORMS="cpu")
    proc = subprocess.Popen([sys.executable, "-c", CHILD, workdir], cwd=REPO, env=env, stdout=subprocess.PIPE)
    try:
        assert proc.stdout.readline().strip() == b"saved"
        deadline = time.monotonic() + 60
        seen_tmp = []
        while time.monotonic() < deadline and not seen_tmp:
            seen_tmp = _tmp_dirs(ckdir)
        assert seen_tmp, "never observed a checkpoint write in progress"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    # The write was interrupted: its temporary directory is still there.
    assert _tmp_dirs(ckdir), "the kill did not interrupt a write"

    ckpt = checkpointing.Checkpointer(workdir, keep=2, asynchronous=False)
    step = ckpt.latest_step()
    assert step is not None and step >= 1
    template = {"w": np.zeros((4, 1024, 1024), np.float32), "step": np.asarray(0)}
    state, meta, restored_step = ckpt.restore(template, "latest")
    assert restored_step == step and meta == {"step": step}
    np.testing.assert_array_equal(np.asarray(state["w"]), np.full((4, 1024, 1024), step, np.float32))
    # The next run can keep checkpointing in the same directory.
    ckpt.save(step + 1, template, {"step": step + 1})
    ckpt.wait()
    assert ckpt.latest_step() == step + 1
    ckpt.close()


def test_relative_workdir_saves_and_restores(tmp_path, monkeypatch):
    # orbax rejects relative paths; `make demo` passes --workdir=runs/demo.
    monkeypatch.chdir(tmp_path)
    ckpt = checkpointing.Checkpointer(os.path.join("runs", "demo"), keep=2, asynchronous=False)
    state = {"w": np.arange(6, dtype=np.float32).reshape(2, 3), "step": np.asarray(3)}
    ckpt.save(3, state, {"step": 3}, best=True)
    ckpt.wait()
    restored, meta, step = ckpt.restore({"w": np.zeros((2, 3), np.float32), "step": np.asarray(0)}, "best")
    ckpt.close()
    assert step == 3 and meta == {"step": 3}
    np.testing.assert_array_equal(np.asarray(restored["w"]), state["w"])
    assert os.path.isdir(tmp_path / "runs" / "demo" / checkpointing.LATEST_DIR / "3")


def test_the_best_copy_is_complete_on_disk_before_the_latest_write_starts(tmp_path):
    # A kill can finish the latest write and not the best one only if both were in flight together; the
    # resumed run then starts after that step and never rewrites its best copy (CI saw best_step None).
    workdir = str(tmp_path / "run")
    ckpt = checkpointing.Checkpointer(workdir, keep=2, asynchronous=True)
    best_dir = os.path.join(workdir, checkpointing.BEST_DIR, "5")
    seen = []
    original = ckpt._latest.save

    def latest_save(step, *args, **kwargs):
        seen.append((step, os.path.isdir(best_dir), _tmp_dirs(os.path.dirname(best_dir))))
        return original(step, *args, **kwargs)

    ckpt._latest.save = latest_save
    state = {"w": np.full((4, 1024, 1024), 5, np.float32), "step": np.asarray(5)}  # 16 MiB: a write takes time
    ckpt.save(5, state, {"step": 5}, best=True)
    ckpt.close()
    assert seen == [(5, True, [])], f"latest write started while the best one was {seen}"
    reopened = checkpointing.Checkpointer(workdir, keep=2, asynchronous=False)
    assert reopened.best_step() == 5 and reopened.latest_step() == 5
    reopened.close()
