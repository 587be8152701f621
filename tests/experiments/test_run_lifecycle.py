"""What happens around training: early stopping, best weights, resuming, evaluating by checkpoint, the
demo's exit status, ``train --evaluate``, and the baselines' configs end to end (tiny scene)."""

from __future__ import annotations

import json
import logging
import os
import sys

import jax
import numpy as np
import pytest

from conftest import REPO, copy_run, make_config, subprocess_env, config_flags
from experiments import demo
from experiments.core import checkpointing
from experiments.evaluation import pipeline
from experiments.core import rundir
from experiments.training import loop

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("tiny_scene")]  # trains the tiny scene

# The run all these tests start from (see stopped_early).
STOPPED = dict(max_train_frames=16, num_epochs=5, early_stopping_patience=2, checkpoint_every_steps=0)



def _params(state) -> list[np.ndarray]:
    return [np.asarray(x) for x in jax.tree.leaves(state.ema_params)]


@pytest.fixture(scope="module")
def stopped_early(tiny_env, tmp_path_factory):
    """A run of up to 5 epochs of 2 steps (16 training frames) whose validation losses are 3, 1, 2, 4, 0.5
    with patience 2: ``(workdir, steps validated at, returned state)``."""
    monkeypatch = pytest.MonkeyPatch()
    asked, values = [], iter([3.0, 1.0, 2.0, 4.0, 0.5])

    def validation_measures(eval_step, state, batches, mesh, normalization):
        asked.append(int(jax.device_get(state.step)))
        return {"loss": next(values), "median_position_m": 1.0, "median_rotation_deg": 1.0}

    monkeypatch.setattr(loop, "validation_measures", validation_measures)
    workdir = str(tmp_path_factory.mktemp("stopped") / "run")
    config = make_config(tiny_env, **STOPPED)
    try:
        final = loop.train_and_evaluate(config, workdir)
    finally:
        monkeypatch.undo()
    return workdir, asked, final


def test_early_stopping_fires_after_patience_evaluations_without_improvement(stopped_early):
    workdir, asked, _ = stopped_early
    # Keras semantics (the paper's patience): the best loss is at epoch 2 (step 4); epochs 3 and 4 do not
    # improve on it, so the run stops at epoch 4 of 5 and the fifth validation (0.5) never runs.
    assert asked == [2, 4, 6, 8]
    ckpt = checkpointing.Checkpointer(workdir, keep=10)
    assert ckpt.latest_step() == 8 and ckpt.best_step() == 4
    _, meta, _ = ckpt.restore(rundir.template_state(rundir.read_config(workdir)), "latest")
    assert meta["finished"] and meta["evals_without_improvement"] == 2 and meta["best_val_loss"] == 1.0


def test_restore_best_returns_the_best_validation_weights_not_the_last(stopped_early):
    workdir, _, final = stopped_early
    config = rundir.read_config(workdir)
    ckpt = checkpointing.Checkpointer(workdir, keep=10)
    best, _, best_step = ckpt.restore(rundir.template_state(config), "best")
    last, _, last_step = ckpt.restore(rundir.template_state(config), "latest")
    assert (best_step, last_step) == (4, 8) and int(final.step) == 4
    for a, b in zip(_params(final), _params(best)):
        np.testing.assert_array_equal(a, b)
    assert any(not np.array_equal(a, b) for a, b in zip(_params(final), _params(last)))


def test_resuming_with_another_config_warns_naming_the_file(tiny_env, stopped_early, tmp_path):
    workdir = copy_run(stopped_early[0], tmp_path / "run")
    records = []
    handler = logging.Handler()
    handler.emit = records.append
    logging.getLogger("absl").addHandler(handler)
    try:
        again = loop.train_and_evaluate(make_config(tiny_env, **STOPPED, log_every_steps=3), workdir)
    finally:
        logging.getLogger("absl").removeHandler(handler)
    warnings = [r.getMessage() for r in records if r.levelno == logging.WARNING]
    assert any(f"{workdir}/config.json: the config differs from the one this workdir was started with" in w
               for w in warnings)
    assert int(again.step) == 4 and rundir.read_config(workdir).log_every_steps == 3


def test_evaluate_refuses_a_run_whose_normalisation_no_longer_matches_the_data(stopped_early, tmp_path):
    workdir = copy_run(stopped_early[0], tmp_path / "run")
    path = os.path.join(workdir, rundir.NORMALIZATION_FILE)
    with open(path) as f:
        saved = json.load(f)
    saved["mean"][0] += 0.5
    with open(path, "w") as f:
        json.dump(saved, f)
    with pytest.raises(ValueError, match=r"position_normalization.json \(mean .*\) differs from the training "
                                         r"split's statistics .*was the dataset rebuilt"):
        pipeline.evaluate(workdir)


def test_evaluating_best_falls_back_to_the_latest_checkpoint_when_there_is_no_best(stopped_early, tmp_path,
                                                                                   caplog):
    workdir = copy_run(stopped_early[0], tmp_path / "run")
    import shutil

    shutil.rmtree(os.path.join(workdir, checkpointing.BEST_DIR))
    with caplog.at_level(logging.WARNING):
        results = pipeline.evaluate(workdir, checkpoint="best", output_dir=str(tmp_path / "out"))
    assert results["checkpoint_step"] == 8 and results["checkpoint"] == "latest"
    assert "has no best-validation checkpoint (trained without validation): using the latest" in caplog.text


def test_evaluate_restores_the_checkpoint_of_a_given_step(stopped_early, tmp_path):
    workdir = stopped_early[0]
    results = pipeline.evaluate(workdir, checkpoint=2, output_dir=str(tmp_path / "step2"))
    assert results["checkpoint_step"] == 2 and results["checkpoint"] == "2"
    later = pipeline.evaluate(workdir, checkpoint="6", output_dir=str(tmp_path / "step6"))
    assert later["checkpoint_step"] == 6 and later["mean_eval_loss"] != results["mean_eval_loss"]
    with pytest.raises(ValueError, match=r"no checkpoint at step 5 in .*latest steps \[2, 4, 6, 8\], best step 4"):
        pipeline.evaluate(workdir, checkpoint=5, output_dir=str(tmp_path / "step5"))


def test_demo_exits_non_zero_when_its_bar_is_not_met(tiny_env, stopped_early, tmp_path, capsys):
    workdir = copy_run(stopped_early[0], tmp_path / "demo")
    assert demo.run(make_config(tiny_env, **STOPPED), workdir, min_position_ratio=1e6, min_rotation_ratio=0.0) == 1
    out = capsys.readouterr().out
    assert "demo bar: NOT MET" in out and "(need >= 1e+06x)" in out


def test_train_with_evaluate_flag_writes_the_test_reports(tiny_env, stopped_early, tmp_path):
    import subprocess

    workdir = copy_run(stopped_early[0], tmp_path / "run")
    if os.path.exists(os.path.join(workdir, "results.json")):  # another test may have evaluated the run
        os.remove(os.path.join(workdir, "results.json"))
    proc = subprocess.run([sys.executable, "-m", "experiments.train", *config_flags(tiny_env, **STOPPED),
                           f"--workdir={workdir}", "--evaluate"], cwd=REPO, env=subprocess_env(),
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert "| tiny_pose_scene |" in proc.stdout
    with open(os.path.join(workdir, "results.json")) as f:
        assert json.load(f)["num_test_frames"] == 12


@pytest.mark.parametrize("baseline", ["posenet_beta", "homoscedastic"])
def test_baseline_configs_train_and_evaluate(tiny_env, tmp_path, baseline):
    import importlib

    config = importlib.import_module(f"configs.{baseline}").get_config("shop")
    tiny = make_config(tiny_env, num_train_steps=2, eval_every_epochs=0, checkpoint_every_steps=0)
    for field in ("dataset", "data_dir", "compilation_cache_dir", "lam", "position_normalization", "image_size",
                  "batch_size", "eval_batch_size", "num_train_steps", "eval_every_epochs", "num_workers",
                  "validation_fraction", "log_every_steps", "progress_bar", "disable_most_optimizations",
                  "checkpoint_every_steps"):
        config[field] = tiny[field]
    config.model.width = tiny.model.width
    config.model.pretrained_weights = ""
    workdir = str(tmp_path / baseline)
    loop.train_and_evaluate(config, workdir)
    results = pipeline.evaluate(workdir)
    assert results["loss"] == baseline and rundir.read_config(workdir).model.head == "baseline"
    assert results["num_test_frames"] == 12 and np.isfinite(results["standard"]["median_position_m"])
    assert np.isfinite(results["mean_eval_loss"]) and np.isfinite(results["paper"]["median_rotation_deg"])
