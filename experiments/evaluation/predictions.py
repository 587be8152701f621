"""The evaluated frames' predictions: restored runs (``experiments.inference.run``) over every frame of a
dataset split, their views and members combined (``experiments.inference.estimate``), each sequence
smoothed.

:func:`scene_of` reads what the evaluation needs of a run's dataset (its units, its training frames) and
checks that the dataset's training statistics are still the run's normalisation; :func:`predict_split`
runs ``posenet.steps.eval_step`` (the loss and the point error too) over padded batches, padding masked
out and nothing dropped; :func:`predict` does it for every view and member and returns the combined
motors with every uncertainty estimator's sigmas. Positions stay in the run's target space here;
``experiments.evaluation.pipeline`` decodes them.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Sequence

import jax
import numpy as np

from datasets import frames, streams
from experiments.core import rundir, sharding
from experiments.inference import estimate
from experiments.inference.localizer import check_tta
from posenet import steps


@dataclasses.dataclass(frozen=True)
class Scene:
    """What evaluation needs of a run's dataset: ``units`` of its positions (``"metres"`` unless a user's
    scene has no metric scale) and ``train``, its training frames (``datasets.frames.PoseTable``: world
    positions (N, 3), quaternions (N, 4) ``(w, x, y, z)``), for the mean-pose baseline."""

    units: str
    train: Any


def scene_of(run) -> Scene:
    """The dataset side of ``run`` (an ``experiments.inference.run.Run``).

    Raises:
      ValueError: the dataset's training statistics no longer match the run's ``position_normalization.json``.
    """
    units = str(frames.prepare(run.config).info.metadata.get("units", "metres"))
    train = frames.select_frames(run.config, "train", all_sequences=True)
    rundir.check_normalization(run.workdir, streams.training_normalization(run.config, train))
    return Scene(units, train)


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


def predict(runs: Sequence, split: str, tta: int, sequence_smoothing: int) -> tuple[dict, dict, Any, float]:
    """``(pred, sigmas, batches, seconds)`` for every frame of ``split``: :func:`predict_split`'s arrays of
    the first run's plain view; with ``tta > 1``, members or smoothing, its ``pred_motor``,
    ``pred_position``, ``pred_orientation`` replaced by the combined motors (``estimate.combine``) smoothed
    over ``sequence_smoothing`` frames of each sequence; ``sigmas``, estimator name -> ``estimate.SIGMAS``
    (N,) (``"ensemble"`` with members, else ``"tta"`` for ``tta > 1`` and ``"learned"`` for a learned
    variance); the split's padded batches; the seconds it took."""
    check_tta(tta)
    run = runs[0]
    batches, table = streams.make_eval_dataset(run.config, split, run.normalization, num_workers=0)
    view_batches = [batches] + [streams.make_eval_dataset(run.config, split, run.normalization, view=v, num_workers=0)[0]
                                for v in range(1, tta)]
    t0 = time.perf_counter()
    pred, members = None, []
    for member in runs:
        repl = sharding.replicated(member.mesh)
        p_eval = jax.jit(steps.eval_step, in_shardings=(repl, sharding.batch_sharded(member.mesh)))
        views = []
        for k, view in enumerate(view_batches):
            out = predict_split(p_eval, member.state, view, member.mesh)
            pred = out if pred is None else pred
            views.append(out["pred_motor"])
        members.append(np.stack(views))
    motors, sigmas = estimate.combine(members, run.lam, run.normalization.scale, pred.get("pred_log_variance"))
    if tta > 1 or sequence_smoothing > 1 or len(runs) > 1:
        smoothed = estimate.smooth(motors, sequence_smoothing, table.sequence)
        position, orientation = estimate.decode(smoothed, run.lam)
        pred.update(pred_motor=smoothed, pred_position=position, pred_orientation=orientation)
    return pred, sigmas, batches, time.perf_counter() - t0
