"""Training loop: ``train_and_evaluate(config, workdir)``, each step's work in order on one page.

One global batch per step, sharded over a 1-D ``data`` mesh of all devices (all processes); the train
state replicated and donated. Metrics stay on the devices until they are logged (:class:`Schedule`),
then the losses are checked for finiteness. Validation every ``config.eval_every_epochs`` epochs writes
the curve and drives early stopping and the best checkpoint.

Training sessions (``config.training_sessions = S``, the paper's three) are S calls of Keras' ``fit`` on
one compiled model: weights, BatchNorm statistics, Adam's moments, the step (the learning-rate schedule
goes on) and the data stream carry over; early stopping counts in the last session only.
``config.init_from_workdir``: a fresh run starts from another run's weights
(:func:`experiments.core.rundir.initial_weights`) with a new optimiser state, as Kendall and Cipolla fine-tune
the reprojection loss. Everything needed to continue exactly is checkpointed (params, batch stats,
optimiser state, step, RNG, the data iterator's position, the early-stopping bookkeeping): rerunning the
same command resumes.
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
from clu import metric_writers
from flax.training import early_stopping

from datasets import frames, streams, targets
from experiments.core import checkpointing
from experiments.core import config_check
from experiments.training import progress_bar
from experiments.core import rundir
from experiments.core import runtime
from experiments.core import sharding
from posenet import metrics
from posenet import steps as posenet_steps  # a local "steps" counts steps here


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


def prepare_inputs(config: ml_collections.ConfigDict) -> Inputs:
    """Prepares ``config.dataset`` (process 0 first) and builds this process's streams."""
    sharding.in_process_order(lambda: frames.prepare(config))
    train, steps_per_epoch = streams.training_epoch(config)
    normalization = streams.training_normalization(config, train)
    steps = int(config.training_sessions) * total_train_steps(config, steps_per_epoch)
    epochs = max(int(config.num_epochs), math.ceil(steps / steps_per_epoch))
    dataset, _ = streams.make_train_dataset(config, normalization, num_epochs=epochs)
    return Inputs(config, normalization, steps_per_epoch, dataset)


def checkpoint_steps(num_steps: int, steps_per_epoch: int, every_steps: int, validations: set[int]) -> set[int]:
    """The steps (1-based) after which a run checkpoints: every epoch end when ``every_steps`` is 0; else
    every ``every_steps`` steps and after each validation (early stopping and the best weights need it),
    so that a scene of a few steps an epoch is not checkpointed every few steps. Always the last step."""
    if not every_steps:
        return set(range(steps_per_epoch, num_steps + 1, steps_per_epoch)) | {num_steps}
    return set(range(every_steps, num_steps + 1, every_steps)) | set(validations) | {num_steps}


@dataclasses.dataclass(frozen=True)
class Schedule:
    """When the loop does what, in 1-based steps (the step just taken).

    ``num_steps``: all sessions together; ``session_steps``: one session's; ``epoch_ends``; ``log_every``
    (``config.log_every_steps``; metrics are also logged at every epoch end); ``validations`` (every
    ``config.eval_every_epochs`` epochs, none when 0); ``checkpoints`` (:func:`checkpoint_steps`).
    """

    num_steps: int
    session_steps: int
    steps_per_epoch: int
    sessions: int
    log_every: int
    epoch_ends: frozenset
    validations: frozenset
    checkpoints: frozenset

    @classmethod
    def of(cls, config: ml_collections.ConfigDict, steps_per_epoch: int) -> "Schedule":
        session_steps = total_train_steps(config, steps_per_epoch)
        num_steps = int(config.training_sessions) * session_steps
        epoch_ends = set(range(steps_per_epoch, num_steps + 1, steps_per_epoch)) | {num_steps}
        every = int(config.eval_every_epochs)
        validations = ({e * steps_per_epoch for e in range(every, num_steps // steps_per_epoch + 1, every)}
                       if every else set())
        checkpoints = checkpoint_steps(num_steps, steps_per_epoch, int(config.checkpoint_every_steps), validations)
        return cls(num_steps, session_steps, steps_per_epoch, int(config.training_sessions),
                   int(config.log_every_steps), frozenset(epoch_ends), frozenset(validations), frozenset(checkpoints))

    def logs(self, step: int) -> bool:
        return step % self.log_every == 0 or step in self.epoch_ends

    def session(self, step: int) -> int:
        """The training session (0-based) that ``step`` belongs to."""
        return min((step - 1) // self.session_steps, self.sessions - 1)

    def ends_session(self, step: int) -> bool:
        """``step`` ends a session other than the last."""
        return step % self.session_steps == 0 and step < self.num_steps


class TrainMetrics:
    """Per-step training metrics kept on device until :meth:`write` fetches, checks, averages and writes
    them (``train/<name>`` scalars, with ``images_per_s`` since the last write) and updates the bar."""

    def __init__(self, writer, batch_size: int, bar: progress_bar.ProgressBar, step: int):
        self.writer, self.batch_size, self.bar = writer, batch_size, bar
        self._steps: list[int] = []
        self._metrics: list[dict] = []
        self._since = (time.perf_counter(), step)  # (time, step) of the last metrics written

    def append(self, step: int, measured: dict) -> None:
        self._steps.append(step)
        self._metrics.append(measured)
        self.bar.update()

    def write(self, step: int, epoch: int) -> None:
        """Writes the means of the buffered steps (nothing when none are buffered).

        Raises:
          NonFiniteLossError: naming the first step whose ``loss`` is NaN or infinite.
        """
        if not self._steps:
            return
        host = sharding.to_host(self._metrics)
        steps, self._steps, self._metrics = self._steps, [], []
        check_finite(steps, [m["loss"] for m in host])
        means = {k: float(np.mean([np.asarray(m[k], np.float64) for m in host])) for k in host[0]}
        (start, start_step), now = self._since, time.perf_counter()
        means["images_per_s"] = (step - start_step) * self.batch_size / max(now - start, 1e-9)
        self._since = (now, step)
        self.writer.write_scalars(step, {f"train/{k}": v for k, v in means.items()})
        self.bar.describe(epoch, means["loss"], means["images_per_s"])


def check_finite(steps: list[int], losses: Iterable[Any]) -> None:
    """Raises NonFiniteLossError naming the first of ``steps`` whose loss is not finite."""
    for step, loss in zip(steps, losses):
        value = np.asarray(loss)
        if not np.all(np.isfinite(value)):
            raise NonFiniteLossError(f"non-finite training loss {value} at step {step}")


def validation_measures(eval_step, state, batches: Iterable[dict], mesh,
                        normalization: targets.PositionNormalization) -> dict[str, float]:
    """The validation split's mean per-frame loss and standard median errors (padding frames excluded).

    ``eval_step`` is the jitted ``posenet.steps.eval_step`` (the same executable the evaluation uses).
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

    def validated(self, step: int, loss: float, counts: bool) -> None:
        """Early-stopping bookkeeping of a validation loss; ``counts`` False (an earlier training session)
        only logs it. Sets ``finished`` when patience runs out."""
        if not counts:
            logging.info("step %d epoch %d (an earlier training session, no early stopping): validation loss %.6g",
                         step, self.epoch, loss)
            return
        self.stopper = self.stopper.update(loss)
        if self.stopper.has_improved:
            self.best_step = step
        logging.info("step %d epoch %d: validation loss %.6g (best %.6g at step %s)", step, self.epoch, loss,
                     self.stopper.best_metric, self.best_step)
        if self.stopper.should_stop:
            logging.info("early stopping at step %d: %d evaluations without improvement", step,
                         self.stopper.patience_count)
            self.finished = True


def measure_validation(eval_step, state, inputs: Inputs, mesh, config, writer, workdir: str, step: int,
                       epoch: int) -> float:
    """Measures the validation split (and ``config.monitor_train_frames`` training frames), writes the
    ``validation/``, ``train_eval/`` scalars and a line of the run's validation curve; returns the loss."""
    measures = validation_measures(eval_step, state, inputs.validation, mesh, inputs.normalization)
    scalars = {f"validation/{k}": v for k, v in measures.items()}
    if config.monitor_train_frames:
        on_train = validation_measures(eval_step, state, inputs.train_monitor, mesh, inputs.normalization)
        measures.update({f"train_{k}": v for k, v in on_train.items()})
        scalars.update({f"train_eval/{k}": v for k, v in on_train.items()})
    writer.write_scalars(step, scalars)
    rundir.append_validation(workdir, dict(step=step, epoch=epoch, **measures))
    return measures["loss"]


def create_or_restore(config, workdir: str, mesh, inputs: Inputs, checkpointer) -> tuple[Any, Progress, Any]:
    """``(state, progress, iterator)``: the run's latest checkpoint and data position when it has one,
    else a fresh state (from ``config.init_from_workdir``'s weights when set) at the stream's start."""
    repl = sharding.replicated(mesh)
    state = posenet_steps.create_train_state(
        jax.random.PRNGKey(config.seed), config, (1, config.image_size, config.image_size, 3))
    state = jax.device_put(state, repl)
    iterator = iter(inputs.train)
    restored = checkpointer.restore(state, "latest")
    if restored is not None:
        state, meta, step = restored
        iterator.set_state(meta["data_iterator"])
        progress = Progress.start(config.early_stopping_patience, meta)
        logging.info("resumed from step %d (epoch %d) in %s", step, progress.epoch, workdir)
        return state, progress, iterator
    if config.init_from_workdir:
        state = jax.device_put(rundir.initial_weights(state, config.init_from_workdir), repl)
    return state, Progress.start(config.early_stopping_patience), iterator


def create_writer(config, workdir: str, step: int):
    """clu's default writer (TensorBoard and the log); a fresh run also writes the config as hparams."""
    writer = metric_writers.create_default_writer(workdir, just_logging=jax.process_index() > 0)
    if step == 0:
        writer.write_hparams({k: v if isinstance(v, (int, float, str, bool)) else str(v)
                              for k, v in config_check.flatten(config).items()})
    return writer


def compiled_steps(mesh) -> tuple[Any, Any]:
    """The jitted train step (state donated) and eval step, batches sharded over ``mesh``."""
    repl, batch_sh = sharding.replicated(mesh), sharding.batch_sharded(mesh)
    train_step = jax.jit(posenet_steps.train_step, in_shardings=(repl, batch_sh), out_shardings=(repl, repl),
                         donate_argnums=0)
    return train_step, jax.jit(posenet_steps.eval_step, in_shardings=(repl, batch_sh))


def final_state(config, state, checkpointer, workdir: str):
    """The best-validation weights when ``config.restore_best`` and a best checkpoint exists, else
    ``state`` (the last step's); closes the checkpointer."""
    if config.restore_best and checkpointer.best_step() is not None:
        state, _, best_step = checkpointer.restore(state, "best")
        logging.info("restored the best-validation weights of step %d from %s", best_step, workdir)
    checkpointer.close()
    return state


def setup(config: ml_collections.ConfigDict, workdir: str):
    """Checks the config, configures JAX, prepares the data and writes the run files; returns
    ``(config, workdir, mesh, inputs)`` with the config resolved and ``workdir`` absolute."""
    config_check.check(config)
    workdir = os.path.abspath(workdir)  # relative workdirs (make demo's runs/demo) work everywhere below
    runtime.configure(config)
    os.makedirs(workdir, exist_ok=True)
    mesh = sharding.make_mesh()
    sharding.check_batch_size(config.batch_size, "batch_size")
    sharding.check_batch_size(config.eval_batch_size, "eval_batch_size")
    inputs = prepare_inputs(config)
    config = resolve_config(config, inputs.steps_per_epoch)
    rundir.write_run_files(workdir, config, inputs.normalization, frames.stored_image_format(config))
    return config, workdir, mesh, inputs


def train_and_evaluate(config: ml_collections.ConfigDict, workdir: str):
    """Trains (or resumes training) in ``workdir`` and returns the final train state: the best-validation
    weights when ``config.restore_best`` (the paper's early stopping), else the last step's.

    Raises:
      NonFiniteLossError: a training loss became NaN/inf (the last good checkpoint is kept).
      ValueError: an invalid config (see ``experiments.core.config_check``), a batch not divisible by the
        device count, empty splits ...
    """
    config, workdir, mesh, inputs = setup(config, workdir)
    schedule = Schedule.of(config, inputs.steps_per_epoch)
    train_step, eval_step = compiled_steps(mesh)
    checkpointer = checkpointing.Checkpointer(workdir, config.checkpoint_keep)
    state, progress, iterator = create_or_restore(config, workdir, mesh, inputs, checkpointer)
    step = int(jax.device_get(state.step))
    writer = create_writer(config, workdir, step)
    bar = progress_bar.ProgressBar(config.progress_bar, schedule.num_steps, step)
    train_metrics = TrainMetrics(writer, int(config.batch_size), bar, step)
    try:
        while step < schedule.num_steps and not progress.finished:
            state, measured = train_step(state, sharding.global_batch(next(iterator), mesh))
            step += 1
            train_metrics.append(step, measured)
            progress.epoch, progress.finished = step // schedule.steps_per_epoch, step == schedule.num_steps
            if schedule.ends_session(step):
                logging.info("training session %d of %d finished at step %d", step // schedule.session_steps,
                             schedule.sessions, step)
            if schedule.logs(step):
                train_metrics.write(step, progress.epoch)
            if step in schedule.validations:
                loss = measure_validation(eval_step, state, inputs, mesh, config, writer, workdir, step,
                                          progress.epoch)
                progress.validated(step, loss, counts=schedule.session(step) == schedule.sessions - 1)
            if step in schedule.checkpoints:
                train_metrics.write(step, progress.epoch)  # the losses are checked before they are saved
                meta = dict(progress.to_meta(), data_iterator=iterator.get_state())
                checkpointer.save(step, state, meta, best=progress.best_step == step)
    finally:
        bar.close()
        checkpointer.wait()
        writer.flush()
    state = final_state(config, state, checkpointer, workdir)
    writer.close()
    return state
