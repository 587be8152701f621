"""Training sessions, the kept partial batch and ``init_from_workdir`` in the training loop (tiny scene).

Sessions are Keras ``fit`` calls on one model: everything carries over, so three sessions of one epoch
are bitwise one run of three epochs when early stopping never fires, and early stopping counts only the
last session's validations."""

from __future__ import annotations

import json
import logging
import os

import jax
import numpy as np
import pytest

from conftest import make_config
from experiments.core import rundir
from experiments.training import loop

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("tiny_scene")]  # trains the tiny scene

# 16 training frames (the cap applies after the validation split): 2 full batches an epoch.
SMALL = dict(max_train_frames=16, restore_best=False, checkpoint_every_steps=0)


def _take(iterator, n):
    return [next(iterator) for _ in range(n)]


def _leaves(state) -> list[np.ndarray]:
    return [np.asarray(x) for x in jax.tree.leaves((state.params, state.batch_stats, state.opt_state))]


def test_three_sessions_are_the_uninterrupted_run_of_their_epochs(tiny_env, uninterrupted, tmp_path):
    """The ``uninterrupted`` fixture is 3 epochs in one session; the same config as 3 sessions of 1 epoch
    ends (its latest checkpoint, step 12) bitwise where it ended."""
    sessions = str(tmp_path / "sessions")
    loop.train_and_evaluate(make_config(tiny_env, training_sessions=3, num_epochs=1), sessions)
    latest = [rundir.restore(d, rundir.template_state(rundir.read_config(d)), "latest", 10)
              for d in (sessions, uninterrupted)]
    assert latest[0][2] == latest[1][2] == 12
    for a, b in zip(_leaves(latest[0][0]), _leaves(latest[1][0])):  # weights, statistics, Adam's moments
        np.testing.assert_array_equal(a, b)


def test_early_stopping_counts_only_the_last_sessions_validations(tiny_env, tmp_path, monkeypatch):
    asked, values = [], iter([5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0])

    def validation_measures(eval_step, state, batches, mesh, normalization):
        asked.append(int(jax.device_get(state.step)))
        return {"loss": next(values), "median_position_m": 1.0, "median_rotation_deg": 1.0}

    monkeypatch.setattr(loop, "validation_measures", validation_measures)
    config = make_config(tiny_env, training_sessions=2, num_epochs=3, early_stopping_patience=1, **SMALL)
    final = loop.train_and_evaluate(config, str(tmp_path / "run"))
    # 2 steps an epoch. Session 1 (steps 1-6) validates at 2, 4, 6 with rising losses and does not stop; session 2's first validation (step 8)
    # is its best, the next (step 10) does not improve: patience 1 stops there.
    assert asked == [2, 4, 6, 8, 10] and int(final.step) == 10


def test_the_trainer_counts_the_kept_partial_batch_in_every_epoch(tiny_env):
    kept = loop.prepare_inputs(make_config(tiny_env, max_train_frames=12, keep_partial_batch=True))
    dropped = loop.prepare_inputs(make_config(tiny_env, max_train_frames=12))
    assert (kept.steps_per_epoch, dropped.steps_per_epoch) == (2, 1)  # 12 frames, batch 8: 8 + 4, or 8
    assert [len(b["image"]) for b in _take(iter(kept.train), 4)] == [8, 4, 8, 4]


def test_init_from_workdir_starts_from_the_other_runs_evaluated_weights(tiny_env, uninterrupted, caplog):
    template = rundir.template_state(make_config(tiny_env, loss="motor_mse_sign_invariant"))
    with caplog.at_level(logging.INFO):
        started = rundir.initial_weights(template, uninterrupted)
    source = rundir.read_config(uninterrupted)
    restored, _, _, _ = rundir.restore(uninterrupted, rundir.template_state(source), source.eval_checkpoint, 10)
    for a, b in zip(jax.tree.leaves(started.eval_variables), jax.tree.leaves(restored.eval_variables)):
        np.testing.assert_array_equal(a, b)
    assert int(started.step) == 0 and uninterrupted in caplog.text
    with pytest.raises(ValueError, match=r"init_from_workdir = .*does not fit this run's: .*ConvBN_0"):
        rundir.initial_weights(rundir.template_state(make_config(tiny_env, **{"model.width": 0.2})), uninterrupted)
    with pytest.raises(ValueError, match="no such run directory"):
        rundir.initial_weights(template, os.path.join(uninterrupted, "nope"))


def test_a_run_directory_from_before_a_config_field_existed_still_loads(uninterrupted, tmp_path, caplog):
    saved = json.load(open(os.path.join(uninterrupted, rundir.CONFIG_FILE)))
    del saved["training_sessions"], saved["model"]["dropout"]
    os.makedirs(tmp_path / "old")
    json.dump(saved, open(tmp_path / "old" / rundir.CONFIG_FILE, "w"))
    with caplog.at_level(logging.INFO):
        config = rundir.read_config(str(tmp_path / "old"))
    assert config.training_sessions == 1 and config.model.dropout == 0.0
    assert "training_sessions=1" in caplog.text and "model.dropout=0.0" in caplog.text
