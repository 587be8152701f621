"""The evaluated frames' predictions: a run restored for evaluation, the network over padded batches,
test-time views, an ensemble of runs, and the sequence smoother (the first steps of
``experiments.evaluation.pipeline.evaluate``).

:func:`restore_members` restores each workdir (:class:`RestoredRun`); :func:`predict` runs the network over
every frame of a split (:func:`predict_split`: padding masked out, nothing dropped), averages views
(:func:`view_average`) and members on the motor manifold, smooths each sequence
(:func:`smooth_and_decode`), and returns each uncertainty estimator's per-frame sigmas (metres, degrees).
Positions stay in the run's target space here; ``experiments.evaluation.pipeline`` decodes them.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

import cga
from datasets import frames, streams, targets
from experiments.core import config_check
from experiments.inference import ensemble
from experiments.inference import localizer
from experiments.core import rundir
from experiments.core import runtime
from experiments.core import sharding
from posenet import train as posenet_train, uncertainty


@dataclasses.dataclass(frozen=True)
class RestoredRun:
    """A restored run, as :func:`evaluate` uses it.

    Attributes:
      workdir: the run directory (absolute). config: its validated config.
      units: the scene's position units (``"metres"`` unless a user's scene has no metric scale).
      train: the ``datasets.frames.PoseTable`` of its training frames (world positions (N, 3), quaternions
        (N, 4) ``(w, x, y, z)``): the normalisation statistics and the mean-pose baseline.
      norm: the run's position normalisation (``datasets.streams.training_normalization``).
      mesh, state: the device mesh and the restored train state, replicated on it.
      step, checkpoint: the restored step and which checkpoint it is (``"latest"`` after a "best" fallback).
    """

    workdir: str
    config: Any
    units: str
    train: Any
    norm: targets.PositionNormalization
    mesh: Any
    state: Any
    step: int
    checkpoint: str


def restore_run(workdir: str, config, checkpoint: str | int | None) -> RestoredRun:
    """Restores ``checkpoint`` (default ``config.eval_checkpoint``) of ``workdir`` (absolute), whose
    validated ``config`` it is, on this process's devices.

    Raises:
      ValueError: no such checkpoint, or the dataset's training statistics no longer match the run's
        ``position_normalization.json``.
    """
    mesh = sharding.make_mesh()
    units = str(frames.prepare(config).info.metadata.get("units", "metres"))
    train = frames.select_frames(config, "train")
    norm = streams.training_normalization(config, train)
    rundir.check_normalization(workdir, norm)
    template = jax.device_put(rundir.template_state(config), sharding.replicated(mesh))
    which = checkpoint if checkpoint is not None else config.eval_checkpoint
    state, _, step, which = rundir.restore(workdir, template, which, config.checkpoint_keep)
    return RestoredRun(workdir, config, units, train, norm, mesh, state, int(step), str(which))


def predict(run: RestoredRun, split: str, tta: int, sequence_smoothing: int,
            members: Sequence[RestoredRun] = ()) -> tuple[dict, dict, Any, float]:
    """``(pred, sigmas, batches, seconds)``: :func:`predict_split`'s arrays of every frame of ``split``,
    their motors averaged over ``tta`` views, over the ensemble of ``run`` and ``members`` when there are
    members, and smoothed over ``sequence_smoothing`` frames of each sequence; ``sigmas``, estimator name
    -> ``experiments.inference.localizer.SIGMAS`` (N,) (``"ensemble"`` with members, else ``"tta"`` for ``tta > 1``
    and ``"learned"`` for a learned variance); the split's padded batches; the seconds it took."""
    batches, table = streams.make_eval_dataset(run.config, split, run.norm, num_workers=0)
    repl = sharding.replicated(run.mesh)
    p_eval = jax.jit(posenet_train.eval_step, in_shardings=(repl, sharding.batch_sharded(run.mesh)))

    def averaged(member: RestoredRun, first: dict) -> tuple[np.ndarray, dict]:
        network = lambda view_batches: predict_split(p_eval, member.state, view_batches, member.mesh)  # noqa: E731
        return view_average(member, split, tta, first["pred_motor"], network)

    t0 = time.perf_counter()
    pred = predict_split(p_eval, run.state, batches, run.mesh)
    sigmas = {}
    if "pred_log_variance" in pred and not members:
        sigmas["learned"] = localizer.learned_sigmas(pred["pred_motor"], pred["pred_log_variance"],
                                                     float(run.config.lam), run.norm.scale)
    motors, view_sigmas = averaged(run, pred)
    if members:
        others = [averaged(m, predict_split(p_eval, m.state, batches, m.mesh))[0] for m in members]
        motors, sigmas["ensemble"] = _spread(np.stack([motors] + others), run)
    elif view_sigmas:
        sigmas["tta"] = view_sigmas
    if tta > 1 or sequence_smoothing > 1 or members:
        pred.update(smooth_and_decode(run.config, table, motors, sequence_smoothing))
    return pred, sigmas, batches, time.perf_counter() - t0


def restore_members(workdirs: Sequence[str], checkpoint) -> list[RestoredRun]:
    """Each workdir's validated config restored (:func:`restore_run`); the runtime configured by the first;
    the others checked to agree with it (``experiments.inference.ensemble.check_agree``)."""
    runs = []
    for workdir in workdirs:
        config = rundir.read_config(workdir)
        config_check.validate(config)
        if not runs:
            runtime.configure(config)
        runs.append(restore_run(workdir, config, checkpoint))
        if len(runs) > 1:
            first = runs[0]
            ensemble.check_agree(first.workdir, first.config, first.norm, workdir, config, runs[-1].norm)
    return runs


def predict_split(p_eval, state, batches, mesh) -> dict[str, np.ndarray]:
    """Runs ``p_eval`` over padded batches; returns the real frames' arrays (host), in batch order.

    Besides the predictions and labels: ``point_sq_error`` when ``p_eval`` gives it, and the batches'
    ``points`` (N, K, 3) and ``points_valid`` (N, K) when the dataset has them (for Figure 8 and for the
    point-cloud error of averaged motors), and ``pred_log_variance`` (N, 8) from a learned variance."""
    keep = {"pred_motor", "pred_position", "pred_orientation", "loss"}
    collected: dict[str, list] = {}
    for batch in batches:
        out = sharding.to_host(p_eval(state, sharding.global_batch(batch, mesh)))
        real = np.asarray(batch["mask"]) > 0
        for key in keep | ({"point_sq_error", "pred_log_variance"} & set(out)):
            collected.setdefault(key, []).append(np.asarray(out[key])[real])
        labels = ("position", "orientation", "target_position", "motor", "points", "points_valid")
        for key in (k for k in labels if k in batch):
            collected.setdefault(key, []).append(np.asarray(batch[key])[real])
        collected.setdefault("image_path", []).append(np.asarray(batch["image_path"], dtype=object)[real])
    return {k: np.concatenate(v) for k, v in collected.items()}


def view_average(run: RestoredRun, split: str, tta: int, motors: np.ndarray, predict) -> tuple[np.ndarray, dict]:
    """``(motors (N, 8), sigmas)``: the ``cga.mean`` of ``tta`` views' motors (view 0's are ``motors``;
    ``predict(batches)`` runs the network over another view's batches) and their spread, the ``"tta"``
    estimator (``experiments.inference.localizer.SIGMAS`` (N,), metres and degrees; empty for ``tta == 1``)."""
    localizer.check_tta(tta)
    if tta == 1:
        return motors, {}
    views = [motors] + [predict(streams.make_eval_dataset(run.config, split, run.norm, view=v, num_workers=0)[0])
                        ["pred_motor"] for v in range(1, tta)]
    return _spread(np.stack(views), run)


def _spread(motors: np.ndarray, run: RestoredRun) -> tuple[np.ndarray, dict]:
    """``(K, N, 8)`` motors -> their mean ``(N, 8)`` and RMS spread (metres: times the run's scale)."""
    mean, position_sigma, rotation_sigma = uncertainty.ensemble_pose(jnp.asarray(motors, jnp.float32),
                                                                     float(run.config.lam))
    return np.asarray(mean), {"position_sigma_m": np.asarray(position_sigma, np.float64) * run.norm.scale,
                              "rotation_sigma_deg": np.asarray(rotation_sigma, np.float64)}


def smooth_and_decode(config, table, motors: np.ndarray, window: int) -> dict[str, np.ndarray]:
    """``pred_motor``, ``pred_position``, ``pred_orientation`` (target space) of ``motors`` (N, 8) after
    smoothing each sequence of ``table`` over ``window`` frames (``experiments.inference.localizer.smooth_sequence``)."""
    smoothed = np.array(motors)
    starts = np.flatnonzero(np.r_[True, table.sequence[1:] != table.sequence[:-1]])
    for start, stop in zip(starts, np.r_[starts[1:], len(motors)]):
        smoothed[start:stop] = localizer.smooth_sequence(motors[start:stop], window)
    position, orientation = cga.pose_from_motor(jnp.asarray(smoothed, jnp.float32), float(config.lam))
    return {"pred_motor": smoothed, "pred_position": np.asarray(position), "pred_orientation": np.asarray(orientation)}
