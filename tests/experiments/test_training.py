"""Training runs on the tiny scene: exact resume after SIGKILL, NaN stop, 4 devices, 2 processes, reports.

All runs share one config (tests/experiments/tiny_config.py: 12 steps of batch 8) and one persistent
compilation cache, so only the first run of each device layout compiles.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import textwrap

import jax
import numpy as np
import pytest

import wrapped_stream
from conftest import BACKGROUND_STEPS, dump, make_config, run_child, subprocess_env
from experiments.core import checkpointing
from experiments.evaluation import pipeline
from experiments.core import rundir
from experiments.training import loop

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("tiny_scene")]  # trains the tiny scene


@pytest.fixture(scope="module", autouse=True)
def _multi_device_runs_start_first(background_runs):
    """Starts the background runs with the module, so that they compile while the other tests run."""

TOTAL_STEPS = 12

# Child: trains with the JSON config of argv[1] in argv[2] and SIGKILLs itself when asked for batch argv[3]
# (mid-epoch, possibly while an asynchronous checkpoint write is in flight).
KILL_CHILD = textwrap.dedent(
    """
    import json, os, signal, sys
    import ml_collections
    import tiny_config  # registers tiny_pose_scene
    import wrapped_stream
    from experiments.training import loop

    kill_at = int(sys.argv[3])

    def kill_at_batch(n, batch):
        if n == kill_at:
            os.kill(os.getpid(), signal.SIGKILL)
        return batch

    wrapped_stream.wrap_training_stream(loop, kill_at_batch)
    loop.train_and_evaluate(ml_collections.ConfigDict(json.loads(sys.argv[1])), sys.argv[2])
    """
)


def _checkpoint(workdir: str, step: int | str):
    """``(state tree as numpy, meta)`` of a checkpoint of ``workdir``."""
    config = rundir.read_config(workdir)
    ckpt = checkpointing.Checkpointer(workdir, keep=config.checkpoint_keep, asynchronous=False)
    state, meta, _ = ckpt.restore(rundir.template_state(config), step)
    ckpt.close()
    return jax.tree.map(np.asarray, checkpointing.state_to_tree(state)), meta


def _max_abs_diff(a, b) -> float:
    return max(float(np.max(np.abs(x.astype(np.float64) - y.astype(np.float64))))
               for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)) if x.size)


def test_killed_then_resumed_run_is_bitwise_identical_to_uninterrupted(tiny_env, uninterrupted, tmp_path):
    workdir = str(tmp_path / "killed")
    config = make_config(tiny_env)
    proc = run_child(KILL_CHILD, [dump(config), workdir, "8"], subprocess_env())
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-4000:]
    killed_at = checkpointing.Checkpointer(workdir, keep=10).latest_step()
    assert killed_at in (4, 6), f"latest checkpoint after the kill: {killed_at}"

    loop.train_and_evaluate(config, workdir)  # the same command again resumes

    resumed, resumed_meta = _checkpoint(workdir, TOTAL_STEPS)
    reference, reference_meta = _checkpoint(uninterrupted, TOTAL_STEPS)
    assert jax.tree.structure(resumed) == jax.tree.structure(reference)
    assert jax.tree.structure(resumed["ema_params"]) == jax.tree.structure(resumed["params"])  # EMA resumed too
    for path, a in jax.tree_util.tree_leaves_with_path(resumed):
        b = reference
        for key in path:
            b = b[key.key]
        assert a.dtype == b.dtype and np.array_equal(a, b), f"differs at {jax.tree_util.keystr(path)}"
    assert resumed_meta == reference_meta
    assert int(resumed["step"]) == TOTAL_STEPS
    best = checkpointing.Checkpointer(workdir, keep=10)
    assert best.best_step() == reference_meta["best_step"]


def test_end_to_end_train_then_evaluate_writes_reports(uninterrupted):
    results = pipeline.evaluate(uninterrupted)
    with open(os.path.join(uninterrupted, "results.json")) as f:
        saved = json.load(f)
    assert saved["dataset"] == "tiny_pose_scene" and saved["num_test_frames"] == 12
    assert saved["checkpoint_step"] == checkpointing.Checkpointer(uninterrupted, keep=10).best_step()
    for kind in ("standard", "paper", "mean_pose_baseline"):
        for key in ("median_position_m", "median_rotation_deg"):
            assert np.isfinite(saved[kind][key]) and saved[kind][key] >= 0, (kind, key)
    assert {"mean_position_m", "mean_rotation_deg", "within_10m_10deg", "p95_position_m"} <= set(saved["standard"])
    with open(os.path.join(uninterrupted, "predictions.csv")) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 12 and len({r["image_path"] for r in rows}) == 12
    errors = np.array([float(r["position_error_m"]) for r in rows])
    np.testing.assert_allclose(np.median(errors), saved["standard"]["median_position_m"], rtol=1e-4)
    table = open(os.path.join(uninterrupted, "table1_row.md")).read()
    assert table == results["table_markdown"] and "| tiny_pose_scene |" in table
    figures = sorted(os.listdir(os.path.join(uninterrupted, "figures")))
    assert len(figures) == 6 and all(f.endswith(".png") for f in figures) and "point_cloud.png" in figures
    assert saved["point_cloud"]["frames"] == 12 and saved["point_cloud"]["median_m2"] >= 0  # the tiny scene has points
    events = [f for f in os.listdir(uninterrupted) if f.startswith("events.out.tfevents")]
    assert events, "no TensorBoard event file"


def test_training_frames_can_be_evaluated_like_the_test_set(uninterrupted, tmp_path):
    from datasets import frames

    # 48 frames, 25 % held out for validation: the 36 training frames, every one once, with their own poses.
    out = str(tmp_path / "train_eval")
    results = pipeline.evaluate(uninterrupted, split="train", output_dir=out)
    assert results["split"] == "train" and results["num_test_frames"] == 36
    train = frames.select_frames(rundir.read_config(uninterrupted), "train")
    position = dict(zip(train.image_path, train.position))
    with open(os.path.join(out, "predictions.csv")) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 36 and {r["image_path"] for r in rows} == set(position)
    for r in rows:
        gt = [float(r[k]) for k in ("gt_x", "gt_y", "gt_z")]
        np.testing.assert_allclose(gt, position[r["image_path"]], rtol=1e-5, atol=1e-5)
    assert not os.path.exists(os.path.join(out, "checkpoints"))  # the run itself is untouched


def test_the_validation_curve_holds_each_validation_and_its_last_point_is_the_evaluation(uninterrupted, tmp_path):
    """Every validation (each epoch: steps 4, 8, 12) is one line of validation_curve.jsonl with the loss
    and the standard median errors; the last one equals evaluating the last weights on validation."""
    curve = rundir.read_validation_curve(uninterrupted)
    assert [r["step"] for r in curve] == [4, 8, 12] and [r["epoch"] for r in curve] == [1, 2, 3]
    results = pipeline.evaluate(uninterrupted, checkpoint="latest", split="validation",
                                  output_dir=str(tmp_path / "validation"))
    last = curve[-1]
    np.testing.assert_allclose(last["median_position_m"], results["standard"]["median_position_m"], rtol=1e-5)
    np.testing.assert_allclose(last["median_rotation_deg"], results["standard"]["median_rotation_deg"], rtol=1e-4)
    np.testing.assert_allclose(last["loss"], results["mean_eval_loss"], rtol=1e-5)


def test_a_validation_curve_line_that_is_not_a_record_names_the_file_and_line(tmp_path):
    (tmp_path / rundir.VALIDATION_CURVE_FILE).write_text('{"step": 2, "loss": 1.0}\nnot json\n')
    with pytest.raises(ValueError, match=r"validation_curve.jsonl, line 2"):
        rundir.read_validation_curve(str(tmp_path))


def test_nonfinite_loss_stops_naming_the_step_and_keeps_the_last_good_checkpoint(tiny_env, tmp_path, monkeypatch):
    def poison_fifth(n, batch):
        return dict(batch, image=np.full_like(batch["image"], np.nan)) if n == 5 else batch

    wrapped_stream.wrap_training_stream(loop, poison_fifth, monkeypatch)
    workdir = str(tmp_path / "nan")
    with pytest.raises(loop.NonFiniteLossError, match="at step 5"):
        loop.train_and_evaluate(make_config(tiny_env), workdir)
    ckpt = checkpointing.Checkpointer(workdir, keep=10)
    assert ckpt.latest_step() == 4
    state, _ = _checkpoint(workdir, "latest")
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(state) if x.dtype.kind == "f")


def _logged(workdir: str, tag: str) -> dict[int, float]:
    """``{step: value}`` of a scalar in the TensorBoard event files of ``workdir``."""
    import tensorflow as tf

    values = {}
    for name in sorted(os.listdir(workdir)):
        if name.startswith("events.out.tfevents"):
            for event in tf.compat.v1.train.summary_iterator(os.path.join(workdir, name)):
                for v in event.summary.value:
                    if v.tag == tag:
                        values[event.step] = float(tf.make_ndarray(v.tensor))
    return values


def _assert_same_training(workdir: str, reference: str) -> None:
    """The run in ``workdir`` computed what the 1-device ``reference`` run computed.

    Step 1 starts from the same parameters on the same global batch, so its loss (forward pass with
    BatchNorm statistics over the global batch) agrees to float32 round-off accumulated over ~95
    BatchNorm layers (observed 1.6e-5 to 2.2e-5 relative; a wrong batch or per-device statistics move it
    by percents). Its gradient is checked through the logged global gradient norm, which a missing
    or doubled all-reduce, or a loss averaged per device, would change by a factor: at this tiny width
    and 75x75 input the last Inception blocks normalise 1x1 maps over 8 frames, so round-off alone moves
    it by up to ~1 % (observed 0.14 % between 1 and 4 devices). Later losses are not compared: Adam's
    first update is nearly ``lr * sign(g)``, so the round-off flips the sign of near-zero gradient
    components and the step-2 loss of two correct runs differs by up to ~20 %.
    """
    loss, ref = _logged(workdir, "train/loss"), _logged(reference, "train/loss")
    assert sorted(loss) == list(range(1, BACKGROUND_STEPS + 1)), loss
    np.testing.assert_allclose(loss[1], ref[1], rtol=1e-4)
    grad_norm, ref_grad_norm = _logged(workdir, "train/grad_norm"), _logged(reference, "train/grad_norm")
    np.testing.assert_allclose(grad_norm[1], ref_grad_norm[1], rtol=3e-2)
    params, _ = _checkpoint(workdir, BACKGROUND_STEPS)
    one, _ = _checkpoint(reference, BACKGROUND_STEPS)
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(params))
    assert jax.tree.structure(params) == jax.tree.structure(one)


def test_four_cpu_devices_match_one_device(background_runs, uninterrupted):
    proc, workdir = background_runs["four_devices"]
    out, err = proc.communicate(timeout=400)
    assert proc.returncode == 0 and "devices 4" in out, err[-4000:]
    _assert_same_training(workdir, uninterrupted)


def test_two_process_distributed_run_trains_and_writes_one_checkpoint(background_runs, uninterrupted):
    procs, workdir = background_runs["distributed"]
    for p in procs:
        _, err = p.communicate(timeout=400)
        assert p.returncode == 0, err[-4000:]
    ckpt = checkpointing.Checkpointer(workdir, keep=10)
    assert ckpt.all_steps() == [BACKGROUND_STEPS]
    _, meta = _checkpoint(workdir, BACKGROUND_STEPS)
    assert meta["finished"]
    _assert_same_training(workdir, uninterrupted)


def test_other_splits_default_to_their_own_directory_and_leave_the_test_reports_alone(uninterrupted):
    test_results = os.path.join(uninterrupted, "results.json")
    before = open(test_results).read() if os.path.exists(test_results) else None
    results = pipeline.evaluate(uninterrupted, split="validation")
    out = os.path.join(uninterrupted, "eval_validation")
    assert pipeline.default_output_dir(uninterrupted, "validation") == out
    assert results["split"] == "validation" and results["num_test_frames"] == 12  # 25 % of 48 frames
    with open(os.path.join(out, "results.json")) as f:
        assert json.load(f)["split"] == "validation"
    assert os.path.exists(os.path.join(out, "predictions.csv"))
    after = open(test_results).read() if os.path.exists(test_results) else None
    assert after == before
