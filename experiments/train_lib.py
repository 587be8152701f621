"""Training loop: ``train_and_evaluate(config, workdir)``.

One global batch per step, sharded over a 1-D ``data`` mesh of all devices (all processes); the train
state replicated and donated. Metrics stay on the devices until they are logged (every
``config.log_every_steps``, at the end of every epoch and before every checkpoint), then the losses are
checked for finiteness. Validation every ``config.eval_every_epochs`` epochs drives early stopping
(``flax.training.early_stopping``) and the best checkpoint. The periodic work is done by clu's periodic
actions.

Training sessions (``config.training_sessions = S``, the paper's three): the run is S sessions of
``total_train_steps`` steps each, one after another, as S calls of Keras' ``fit`` on one compiled model:
the weights, BatchNorm statistics, Adam's moments, the step count (so the learning-rate schedule goes on
where it was) and the data stream (new permutations) all carry over; only the early-stopping callback is
new, and it is attached to the last session only: validation is computed and logged in every session,
but only the last one's losses count for early stopping and the best checkpoint. The results are those
of the weights after the last session (or its best-validation ones with ``config.restore_best``). Keras
was the reference where the paper is silent: it keeps the optimiser's state between ``fit`` calls.

``config.init_from_workdir``: a fresh run (no checkpoint of its own yet) starts from another run's
weights (its ``config.eval_checkpoint``: parameters, BatchNorm statistics, the EMA), with a new
optimiser state and step 0, as Kendall and Cipolla fine-tune the reprojection loss from a trained model. Everything needed to continue exactly is checkpointed: params, batch stats, optimiser state,
step, RNG, the training iterator's position and the early-stopping bookkeeping; rerunning the same
command resumes.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from typing import Any, Iterable

import jax
import ml_collections
import numpy as np
from absl import logging
from clu import metric_writers, periodic_actions
from flax.training import early_stopping

from datasets import frames, streams, targets
from experiments import checkpointing, config_check, rundir, runtime, sharding
from posenet import metrics, train as posenet_train


class NonFiniteLossError(RuntimeError):
    """Raised when a training loss is NaN or infinite; the message names the step."""


def resolve_config(config: ml_collections.ConfigDict, steps_per_epoch: int) -> ml_collections.ConfigDict:
    """Returns a copy with derived values filled in (``optimizer.decay_steps == 0`` -> one epoch)."""
    config = ml_collections.ConfigDict(config.to_dict())
    if config.optimizer.decay_steps <= 0:
        config.optimizer.decay_steps = steps_per_epoch
    return config


def total_train_steps(config: ml_collections.ConfigDict, steps_per_epoch: int) -> int:
    """Steps of one training session: ``config.num_train_steps`` if positive, else
    ``num_epochs * steps_per_epoch``."""
    if config.num_train_steps > 0:
        return int(config.num_train_steps)
    return int(config.num_epochs) * steps_per_epoch


@dataclasses.dataclass
class Inputs:
    """The data of one run, for this process.

    Attributes:
      normalization: position normalisation of the training frames (target space <-> metres).
      steps_per_epoch: global batches per epoch (``datasets.streams.steps_in_epoch``: the remainder of each
        epoch dropped, or kept as a partial batch with ``config.keep_partial_batch``).
      train: the training stream (``datasets.streams.make_train_dataset``), long enough for every step.
      validation: the padded validation stream, built on first use (read in this process).
    """

    config: ml_collections.ConfigDict
    normalization: targets.PositionNormalization
    steps_per_epoch: int
    train: Any
    _validation: Any = None
    _train_monitor: Any = None

    @property
    def validation(self):
        if self._validation is None:
            self._validation, _ = streams.make_eval_dataset(self.config, "validation", self.normalization,
                                                            num_workers=0)
        return self._validation

    @property
    def train_monitor(self):
        """``config.monitor_train_frames`` evenly spaced training frames as padded evaluation batches."""
        if self._train_monitor is None:
            config = ml_collections.ConfigDict(self.config.to_dict())
            config.max_train_frames = int(self.config.monitor_train_frames)
            self._train_monitor, _ = streams.make_eval_dataset(config, "train", self.normalization, num_workers=0)
        return self._train_monitor


def checkpoint_steps(num_steps: int, steps_per_epoch: int, every_steps: int, validations: set[int]) -> set[int]:
    """The steps (1-based) after which a run checkpoints: every epoch end when ``every_steps`` is 0; else
    every ``every_steps`` steps and after each validation (early stopping and the best weights need it),
    so that a scene of a few steps an epoch is not checkpointed every few steps. Always the last step."""
    if not every_steps:
        return set(range(steps_per_epoch, num_steps + 1, steps_per_epoch)) | {num_steps}
    return set(range(every_steps, num_steps + 1, every_steps)) | set(validations) | {num_steps}


def prepare_inputs(config: ml_collections.ConfigDict) -> Inputs:
    """Prepares ``config.dataset`` (process 0 first) and builds this process's streams."""
    sharding.in_process_order(lambda: frames.prepare(config))
    train = frames.select_frames(config, "train")
    steps_per_epoch = streams.steps_in_epoch(len(train), int(config.batch_size), config.keep_partial_batch)
    if len(train) < int(config.batch_size):
        raise ValueError(f"{config.dataset}: {len(train)} training frames, fewer than one batch of "
                         f"config.batch_size={config.batch_size}")
    normalization = targets.PositionNormalization.from_positions(train.position, config.position_normalization)
    steps = int(config.training_sessions) * total_train_steps(config, steps_per_epoch)
    epochs = max(int(config.num_epochs), math.ceil(steps / steps_per_epoch))
    dataset, _ = streams.make_train_dataset(config, normalization, num_epochs=epochs)
    return Inputs(config, normalization, steps_per_epoch, dataset)


class MetricsBuffer:
    """Per-step training metrics kept on device until :meth:`flush`."""

    def __init__(self):
        self._steps: list[int] = []
        self._metrics: list[dict] = []

    def append(self, step: int, metrics: dict) -> None:
        self._steps.append(step)
        self._metrics.append(metrics)

    def __len__(self) -> int:
        return len(self._steps)

    def flush(self) -> dict[str, float]:
        """Fetches, checks and averages the buffered metrics.

        Returns:
          The mean of every scalar over the buffered steps (empty dict when nothing is buffered).

        Raises:
          NonFiniteLossError: naming the first step whose ``loss`` is NaN or infinite.
        """
        if not self._steps:
            return {}
        host = sharding.to_host(self._metrics)
        steps, self._steps, self._metrics = self._steps, [], []
        check_finite(steps, [m["loss"] for m in host])
        return {k: float(np.mean([np.asarray(m[k], np.float64) for m in host])) for k in host[0]}


def check_finite(steps: list[int], losses: Iterable[Any]) -> None:
    """Raises NonFiniteLossError naming the first of ``steps`` whose loss is not finite."""
    for step, loss in zip(steps, losses):
        value = np.asarray(loss)
        if not np.all(np.isfinite(value)):
            raise NonFiniteLossError(f"non-finite training loss {value} at step {step}")


def validation_measures(eval_step, state, batches: Iterable[dict], mesh,
                        normalization: targets.PositionNormalization) -> dict[str, float]:
    """The validation split's mean per-frame loss and standard median errors (padding frames excluded).

    ``eval_step`` is the jitted ``posenet.train.eval_step`` (the same executable the evaluation uses).
    Returns ``{"loss", "median_position_m", "median_rotation_deg"}``: positions decoded to world metres
    with ``normalization``, errors ``||t^ - t||_2`` and ``2 arccos|<q^, q>|`` (``posenet.metrics``).
    """
    losses, positions, rotations = [], [], []
    for batch in batches:
        out = sharding.to_host(eval_step(state, sharding.global_batch(batch, mesh)))
        real = np.asarray(sharding.to_host(sharding.global_batch({"mask": batch["mask"]}, mesh))["mask"]) > 0
        losses.append(np.asarray(out["loss"], np.float64)[real])
        predicted = normalization.decode(np.asarray(out["pred_position"], np.float64)[real])
        positions.append(np.asarray(metrics.position_error(predicted, np.asarray(batch["position"], np.float64)[real])))
        rotations.append(np.asarray(metrics.rotation_error(np.asarray(out["pred_orientation"], np.float64)[real],
                                                           np.asarray(batch["orientation"], np.float64)[real])))
    if not losses or not sum(len(x) for x in losses):
        raise ValueError("the validation split is empty: check config.validation_fraction / validation_sequences")
    return {"loss": float(np.mean(np.concatenate(losses))),
            "median_position_m": float(np.median(np.concatenate(positions))),
            "median_rotation_deg": float(np.median(np.concatenate(rotations)))}


@dataclasses.dataclass
class Progress:
    """The loop's bookkeeping besides the train state, checkpointed as JSON with it.

    ``stopper`` is flax's ``EarlyStopping``. It stops on the first non-improving update after
    ``patience`` of them; Keras (and so the paper's "patience 20") stops on the ``patience``-th, so it is
    built with ``patience - 1``.
    """

    stopper: early_stopping.EarlyStopping
    epoch: int = 0
    best_step: int | None = None
    finished: bool = False

    @classmethod
    def start(cls, patience: int, meta: dict | None = None) -> "Progress":
        stopper = early_stopping.EarlyStopping(min_delta=0.0, patience=patience - 1)
        if meta is None:
            return cls(stopper)
        best = meta["best_val_loss"]
        stopper = stopper.replace(best_metric=float("inf") if best is None else float(best),
                                  patience_count=int(meta["evals_without_improvement"]))
        return cls(stopper, int(meta["epoch"]), meta["best_step"], bool(meta["finished"]))

    def to_meta(self) -> dict:
        best = self.stopper.best_metric
        return {"epoch": self.epoch, "best_val_loss": None if math.isinf(best) else float(best),
                "best_step": self.best_step, "evals_without_improvement": int(self.stopper.patience_count),
                "finished": self.finished}


class ProgressBar:
    """tqdm progress bar (process 0, optional) with step, epoch, loss, images/s and ETA."""

    def __init__(self, enabled: bool, total: int, initial: int):
        self._bar = None
        if enabled and jax.process_index() == 0:
            from tqdm import tqdm

            self._bar = tqdm(total=total, initial=initial, unit="step", dynamic_ncols=True, smoothing=0.1)

    def update(self) -> None:
        if self._bar is not None:
            self._bar.update(1)

    def describe(self, epoch: int, loss: float, images_per_s: float) -> None:
        if self._bar is not None:
            self._bar.set_postfix(epoch=epoch, loss=f"{loss:.4g}", img_s=f"{images_per_s:.1f}", refresh=False)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


class _Run:
    """The pieces of one training run: state, compiled steps, checkpoints, metrics and their writer."""

    def __init__(self, config, workdir: str, mesh, inputs: Inputs):
        self.config, self.workdir, self.mesh, self.inputs = config, workdir, mesh, inputs
        self.session_steps = total_train_steps(config, inputs.steps_per_epoch)
        self.num_steps = int(config.training_sessions) * self.session_steps
        repl, batch_sh = sharding.replicated(mesh), sharding.batch_sharded(mesh)
        state = posenet_train.create_train_state(
            jax.random.PRNGKey(config.seed), config, (1, config.image_size, config.image_size, 3))
        self.state = jax.device_put(state, repl)
        self.train_step = jax.jit(posenet_train.train_step, in_shardings=(repl, batch_sh),
                                  out_shardings=(repl, repl), donate_argnums=0)
        self.eval_step = jax.jit(posenet_train.eval_step, in_shardings=(repl, batch_sh))
        self.checkpointer = checkpointing.Checkpointer(workdir, config.checkpoint_keep)
        self.iterator = iter(inputs.train)
        self.progress = Progress.start(config.early_stopping_patience)
        restored = self.checkpointer.restore(self.state, "latest")
        if restored is not None:
            self.state, meta, step = restored
            self.iterator.set_state(meta["data_iterator"])
            self.progress = Progress.start(config.early_stopping_patience, meta)
            logging.info("resumed from step %d (epoch %d) in %s", step, self.progress.epoch, workdir)
        elif config.init_from_workdir:
            self.state = jax.device_put(initial_weights(self.state, config.init_from_workdir), repl)
        self.step = int(jax.device_get(self.state.step))
        self.writer = metric_writers.create_default_writer(workdir, just_logging=jax.process_index() > 0)
        if self.step == 0:
            self.writer.write_hparams({k: v if isinstance(v, (int, float, str, bool)) else str(v)
                                       for k, v in config_check.flatten(config).items()})
        self.metrics = MetricsBuffer()
        self.bar = ProgressBar(config.progress_bar, self.num_steps, self.step)
        self._timer = (time.perf_counter(), self.step)  # (time, step) of the last metrics written

    def periodic_actions(self) -> list[periodic_actions.PeriodicAction]:
        """Called after every step, in this order: log the metrics, validate, checkpoint."""
        spe, config = self.inputs.steps_per_epoch, self.config
        epoch_ends = set(range(spe, self.num_steps + 1, spe)) | {self.num_steps}
        every = config.eval_every_epochs
        validations = {e * spe for e in range(every, self.num_steps // spe + 1, every)} if every else set()
        return [
            periodic_actions.PeriodicCallback(every_steps=config.log_every_steps, on_steps=epoch_ends,
                                              callback_fn=lambda step, t: self.log(step)),
            periodic_actions.PeriodicCallback(on_steps=validations, callback_fn=lambda step, t: self.validate(step)),
            periodic_actions.PeriodicCallback(on_steps=checkpoint_steps(self.num_steps, spe, config.checkpoint_every_steps,
                                                                        validations),
                                              callback_fn=lambda step, t: self.save(step)),
        ]

    def session(self, step: int) -> int:
        """The training session (0-based) that step ``step`` (1-based, the step just taken) belongs to."""
        return min((step - 1) // self.session_steps, int(self.config.training_sessions) - 1)

    def train_one_step(self) -> None:
        batch = sharding.global_batch(next(self.iterator), self.mesh)
        self.state, metrics = self.train_step(self.state, batch)
        self.step += 1
        self.metrics.append(self.step, metrics)
        self.bar.update()
        self.progress.epoch = self.step // self.inputs.steps_per_epoch
        self.progress.finished = self.step == self.num_steps
        if self.step % self.session_steps == 0 and not self.progress.finished:
            logging.info("training session %d of %d finished at step %d", self.step // self.session_steps,
                         self.config.training_sessions, self.step)

    def log(self, step: int) -> None:
        """Fetches the buffered metrics, checks the losses and writes their means."""
        means = self.metrics.flush()
        if means:
            (start, start_step), now = self._timer, time.perf_counter()
            means["images_per_s"] = (self.step - start_step) * self.config.batch_size / max(now - start, 1e-9)
            self._timer = (now, self.step)
            self.writer.write_scalars(step, {f"train/{k}": v for k, v in means.items()})
            self.bar.describe(self.progress.epoch, means["loss"], means["images_per_s"])

    def validate(self, step: int) -> None:
        """Validation loss -> early stopping, best step, and ``finished`` when patience runs out; the loss
        and the median errors are also written as scalars and to the run's validation curve
        (``rundir.VALIDATION_CURVE_FILE``)."""
        measures = validation_measures(self.eval_step, self.state, self.inputs.validation, self.mesh,
                                       self.inputs.normalization)
        loss = measures["loss"]
        scalars = {f"validation/{k}": v for k, v in measures.items()}
        if self.config.monitor_train_frames:
            on_train = validation_measures(self.eval_step, self.state, self.inputs.train_monitor, self.mesh,
                                           self.inputs.normalization)
            measures.update({f"train_{k}": v for k, v in on_train.items()})
            scalars.update({f"train_eval/{k}": v for k, v in on_train.items()})
        self.writer.write_scalars(step, scalars)
        rundir.append_validation(self.workdir, dict(step=step, epoch=self.progress.epoch, **measures))
        progress = self.progress
        if self.session(step) < int(self.config.training_sessions) - 1:
            logging.info("step %d epoch %d (session %d of %d, no early stopping): validation loss %.6g", step,
                         progress.epoch, self.session(step) + 1, self.config.training_sessions, loss)
            return
        progress.stopper = progress.stopper.update(loss)
        if progress.stopper.has_improved:
            progress.best_step = step
        logging.info("step %d epoch %d: validation loss %.6g (best %.6g at step %s)", step, progress.epoch, loss,
                     progress.stopper.best_metric, progress.best_step)
        if progress.stopper.should_stop:
            logging.info("early stopping at step %d: %d evaluations without improvement", step,
                         progress.stopper.patience_count)
            progress.finished = True

    def save(self, step: int) -> None:
        """Checkpoints the state (also as the best one when this step improved the validation loss)."""
        self.log(step)  # losses up to this step are checked before they are checkpointed
        meta = dict(self.progress.to_meta(), data_iterator=self.iterator.get_state())
        self.checkpointer.save(step, self.state, meta, best=self.progress.best_step == step)

    def close(self) -> None:
        self.bar.close()
        self.checkpointer.wait()
        self.writer.flush()

    def final_state(self):
        """The best-validation weights when ``config.restore_best`` and a best checkpoint exists, else the
        last step's."""
        if self.config.restore_best and self.checkpointer.best_step() is not None:
            self.state, _, best_step = self.checkpointer.restore(self.state, "best")
            logging.info("restored the best-validation weights of step %d from %s", best_step, self.workdir)
        self.checkpointer.close()
        self.writer.close()
        return self.state


def initial_weights(state, source: str):
    """``state`` starting from the weights the run in ``source`` evaluates (its ``config.eval_checkpoint``;
    the EMA parameters when it kept them) and its BatchNorm statistics; this run's EMA (if on) starts there
    too. Optimiser state, step, RNG and loss parameters stay ``state``'s.

    Raises:
      ValueError: ``source`` is not a run directory, has no such checkpoint, or its network differs
        (names the run, its model config and the first parameter that differs).
    """
    source = os.path.abspath(os.fspath(source))
    if not os.path.isdir(source):
        raise ValueError(f"config.init_from_workdir = {source!r}: no such run directory")
    other = rundir.read_config(source)
    restored, _, step, kind = rundir.restore(source, rundir.template_state(other), other.eval_checkpoint,
                                             other.checkpoint_keep)
    weights = restored.eval_variables
    ours = {"params": state.params, "batch_stats": state.batch_stats}
    mine = jax.tree_util.tree_flatten_with_path(ours)[0]
    found = jax.tree_util.tree_flatten_with_path(dict(weights))[0]
    if len(mine) != len(found) or any(pa != pb or a.shape != b.shape for (pa, a), (pb, b) in zip(mine, found)):
        where = next((f"{jax.tree_util.keystr(pa)} {tuple(a.shape)} here, {jax.tree_util.keystr(pb)} "
                      f"{tuple(b.shape)} there" for (pa, a), (pb, b) in zip(mine, found)
                      if pa != pb or a.shape != b.shape), f"{len(mine)} arrays here, {len(found)} there")
        raise ValueError(f"config.init_from_workdir = {source!r}: its network (model {other.model.to_dict()}) does "
                         f"not fit this run's: {where}")
    params = jax.tree.map(lambda a, b: np.asarray(b, a.dtype), state.params, weights["params"])
    batch_stats = jax.tree.map(lambda a, b: np.asarray(b, a.dtype), state.batch_stats, weights["batch_stats"])
    logging.info("initialised the weights from the %s checkpoint (step %d) of %s", kind, step, source)
    return state.replace(params=params, batch_stats=batch_stats,
                         ema_params=params if state.ema_decay > 0 else state.ema_params)


def train_and_evaluate(config: ml_collections.ConfigDict, workdir: str):
    """Trains (or resumes training) in ``workdir`` and returns the final train state.

    The returned state holds the best-validation weights when ``config.restore_best`` (the paper's
    early stopping, with the best weights restored), else the last step's.

    Raises:
      NonFiniteLossError: a training loss became NaN/inf (the last good checkpoint is kept).
      ValueError: an invalid config (see ``experiments.config_check``), a batch not divisible by the
        device count, empty splits ...
    """
    config_check.validate(config)
    workdir = os.path.abspath(workdir)  # relative workdirs (make demo's runs/demo) work everywhere below
    runtime.configure(config)
    os.makedirs(workdir, exist_ok=True)
    mesh = sharding.make_mesh()
    sharding.check_batch_size(config.batch_size, "batch_size")
    sharding.check_batch_size(config.eval_batch_size, "eval_batch_size")
    inputs = prepare_inputs(config)
    config = resolve_config(config, inputs.steps_per_epoch)
    rundir.write_run_files(workdir, config, inputs.normalization, frames.stored_image_format(config))
    run = _Run(config, workdir, mesh, inputs)
    actions = run.periodic_actions()
    try:
        while run.step < run.num_steps and not run.progress.finished:
            run.train_one_step()
            for action in actions:
                action(run.step)
    finally:
        run.close()
    return run.final_state()
