"""Training loop: ``train_and_evaluate(config, workdir)``.

One global batch per step, sharded over a 1-D ``data`` mesh of all devices (all processes); the train
state replicated and donated. Metrics stay on the devices until they are logged (every
``config.log_every_steps`` and before every checkpoint), then the losses are checked for finiteness.
Validation every ``config.eval_every_epochs`` epochs drives early stopping and the best checkpoint.
Everything needed to continue exactly is checkpointed: params, batch stats, optimiser state, step, RNG,
the training iterator's position and the early-stopping bookkeeping; rerunning the same command resumes.
"""

from __future__ import annotations

import json
import logging as pylogging
import os
import time
from typing import Any, Iterable

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from absl import logging
from clu import metric_writers

from experiments import checkpointing, data as data_lib, sharding
from posenet import host_memory, train as posenet_train

CONFIG_FILE = "config.json"
NORMALIZATION_FILE = "position_normalization.json"


class NonFiniteLossError(RuntimeError):
    """Raised when a training loss is NaN or infinite; the message names the step."""


class _DropOrbaxInfo(pylogging.Filter):
    """Keeps orbax's per-save INFO chatter out of the run's log (warnings and errors still pass)."""

    def filter(self, record: pylogging.LogRecord) -> bool:
        return record.levelno >= pylogging.WARNING or "orbax" not in record.pathname


def configure_logging() -> None:
    """Installs :class:`_DropOrbaxInfo` on the absl logger (once)."""
    logger = pylogging.getLogger("absl")
    if not any(isinstance(f, _DropOrbaxInfo) for f in logger.filters):
        logger.addFilter(_DropOrbaxInfo())


def configure_jax(config: ml_collections.ConfigDict) -> None:
    """Applies the config's process settings: compilation (persistent cache, fewer optimisations) and
    ``keep_freed_host_memory`` (:func:`posenet.host_memory.keep_freed_memory`; idempotent)."""
    if config.get("keep_freed_host_memory"):
        host_memory.keep_freed_memory()
    if config.get("compilation_cache_dir"):
        jax.config.update("jax_compilation_cache_dir", os.path.expanduser(config.compilation_cache_dir))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    if config.get("disable_most_optimizations"):
        jax.config.update("jax_disable_most_optimizations", True)


def resolve_config(config: ml_collections.ConfigDict, steps_per_epoch: int) -> ml_collections.ConfigDict:
    """Returns a copy with derived values filled in (``optimizer.decay_steps == 0`` -> one epoch)."""
    config = ml_collections.ConfigDict(config.to_dict())
    if config.optimizer.decay_steps <= 0:
        config.optimizer.decay_steps = steps_per_epoch
    return config


def total_train_steps(config: ml_collections.ConfigDict, steps_per_epoch: int) -> int:
    """``config.num_train_steps`` if positive, else ``num_epochs * steps_per_epoch``."""
    if config.num_train_steps and config.num_train_steps > 0:
        return int(config.num_train_steps)
    return int(config.num_epochs) * steps_per_epoch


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
        keys = host[0].keys()
        return {k: float(np.mean([np.asarray(m[k], np.float64) for m in host])) for k in keys}


def check_finite(steps: list[int], losses: Iterable[Any]) -> None:
    """Raises NonFiniteLossError naming the first of ``steps`` whose loss is not finite."""
    for step, loss in zip(steps, losses):
        value = np.asarray(loss)
        if not np.all(np.isfinite(value)):
            raise NonFiniteLossError(f"non-finite training loss {value} at step {step}")


def validation_loss(p_eval, state, batches: Iterable[dict], mesh) -> float:
    """Mean per-frame loss over a padded, masked split (padding frames excluded).

    ``p_eval`` is the jitted ``posenet.train.eval_step`` (the same executable the evaluation uses).
    """
    total, count = 0.0, 0.0
    for batch in batches:
        out = sharding.to_host(p_eval(state, sharding.global_batch(batch, mesh)))
        mask = sharding.to_host(sharding.global_batch({"mask": batch["mask"]}, mesh))["mask"]
        total += float(np.sum(np.asarray(out["loss"], np.float64) * mask))
        count += float(np.sum(mask))
    if count == 0:
        raise ValueError("the validation split is empty: check config.validation_fraction / validation_sequences")
    return total / count


def save_run_files(workdir: str, config: ml_collections.ConfigDict, normalization: Any) -> None:
    """Writes ``config.json`` and ``position_normalization.json`` (process 0 only)."""
    if jax.process_index() != 0:
        return
    path = os.path.join(workdir, CONFIG_FILE)
    text = config.to_json_best_effort(indent=2)
    if os.path.exists(path):
        with open(path) as f:
            if json.load(f) != json.loads(text):
                logging.warning("%s: the config differs from the one this workdir was started with; "
                                "resuming with the new one (the old file is overwritten)", path)
    with open(path, "w") as f:
        f.write(text)
    with open(os.path.join(workdir, NORMALIZATION_FILE), "w") as f:
        json.dump(normalization.to_dict(), f, indent=2)


def load_run_config(workdir: str) -> ml_collections.ConfigDict:
    """Reads the ``config.json`` a training run wrote into ``workdir``."""
    path = os.path.join(workdir, CONFIG_FILE)
    if not os.path.exists(path):
        raise ValueError(f"{path} does not exist: is {workdir} the workdir of an experiments.train run?")
    with open(path) as f:
        return ml_collections.ConfigDict(json.load(f))


def template_state(config: ml_collections.ConfigDict):
    """A train state with the run's structure, randomly initialised (no pretrained weights are read):
    the target that checkpoints are restored into."""
    cfg = ml_collections.ConfigDict(config.to_dict())
    cfg.model.pretrained_weights = ""
    return posenet_train.create_train_state(
        jax.random.PRNGKey(cfg.seed), cfg, (1, cfg.image_size, cfg.image_size, 3)
    )


class _Progress:
    """tqdm progress bar (process 0, optional) with step, epoch, loss, images/s and ETA."""

    def __init__(self, enabled: bool, total: int, initial: int):
        self._bar = None
        if enabled and jax.process_index() == 0:
            from tqdm import tqdm

            self._bar = tqdm(total=total, initial=initial, unit="step", dynamic_ncols=True, smoothing=0.1)

    def update(self, n: int = 1) -> None:
        if self._bar is not None:
            self._bar.update(n)

    def describe(self, epoch: int, loss: float, images_per_s: float) -> None:
        if self._bar is not None:
            self._bar.set_postfix(epoch=epoch, loss=f"{loss:.4g}", img_s=f"{images_per_s:.1f}", refresh=False)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def train_and_evaluate(config: ml_collections.ConfigDict, workdir: str):
    """Trains (or resumes training) in ``workdir`` and returns the final train state.

    The returned state holds the best-validation weights when ``config.restore_best`` (the paper's
    early stopping, with the best weights restored), else the last step's.

    Raises:
      NonFiniteLossError: a training loss became NaN/inf (the last good checkpoint is kept).
      ValueError: bad config values (batch not divisible by the device count, empty splits ...).
    """
    workdir = os.path.abspath(workdir)  # relative workdirs (make demo's runs/demo) work everywhere below
    configure_jax(config)
    configure_logging()
    os.makedirs(workdir, exist_ok=True)
    mesh = sharding.make_mesh()
    sharding.check_batch_size(config.batch_size, "batch_size")
    sharding.check_batch_size(config.eval_batch_size, "eval_batch_size")
    data = data_lib.build(config)
    config = resolve_config(config, data.steps_per_epoch)
    save_run_files(workdir, config, data.normalization)
    num_steps = total_train_steps(config, data.steps_per_epoch)

    repl = sharding.replicated(mesh)
    batch_sh = sharding.batch_sharded(mesh)
    rng = jax.random.PRNGKey(config.seed)
    state = posenet_train.create_train_state(rng, config, (1, config.image_size, config.image_size, 3))
    state = jax.device_put(state, repl)

    ckpt = checkpointing.Checkpointer(workdir, config.checkpoint_keep)
    meta = {
        "epoch": 0,
        "best_val_loss": None,
        "best_step": None,
        "evals_without_improvement": 0,
        "finished": False,
    }
    restored = ckpt.restore(state, "latest")
    train_iter = data.train_iterator()
    if restored is not None:
        state, meta, step = restored
        data_lib.set_iterator_state(train_iter, meta["data_iterator"])
        logging.info("resumed from step %d (epoch %d) in %s", step, meta["epoch"], workdir)
    step = int(jax.device_get(state.step))

    p_train = jax.jit(
        posenet_train.train_step, in_shardings=(repl, batch_sh), out_shardings=(repl, repl), donate_argnums=0
    )
    p_eval = jax.jit(posenet_train.eval_step, in_shardings=(repl, batch_sh))
    writer = metric_writers.create_default_writer(workdir, just_logging=jax.process_index() > 0)
    if step == 0:
        writer.write_hparams(_flatten(config.to_dict()))

    buffer = MetricsBuffer()
    progress = _Progress(bool(config.progress_bar), num_steps, step)
    t_last, steps_since = time.perf_counter(), 0

    def flush(step: int) -> dict:
        nonlocal t_last, steps_since
        means = buffer.flush()
        if means:
            now = time.perf_counter()
            ips = steps_since * config.batch_size / max(now - t_last, 1e-9)
            t_last, steps_since = now, 0
            means["images_per_s"] = ips
            writer.write_scalars(step, {f"train/{k}": v for k, v in means.items()})
            progress.describe(step // data.steps_per_epoch, means["loss"], ips)
        return means

    def save(step: int, best: bool) -> None:
        meta["data_iterator"] = data_lib.get_iterator_state(train_iter)
        ckpt.save(step, state, dict(meta), best=best)

    try:
        while step < num_steps and not meta["finished"]:
            batch = next(train_iter)
            state, metrics = p_train(state, sharding.global_batch(batch, mesh))
            step += 1
            steps_since += 1
            buffer.append(step, metrics)
            progress.update()
            end_of_epoch = step % data.steps_per_epoch == 0
            last = step == num_steps
            if step % config.log_every_steps == 0 or end_of_epoch or last:
                flush(step)
            if end_of_epoch:
                meta["epoch"] = step // data.steps_per_epoch
            improved = False
            evaluated = (config.eval_every_epochs > 0 and end_of_epoch
                         and meta["epoch"] % config.eval_every_epochs == 0)
            if evaluated:
                val_loss = validation_loss(p_eval, state, data.eval_batches("validation"), mesh)
                writer.write_scalars(step, {"validation/loss": val_loss})
                best = meta["best_val_loss"]
                improved = best is None or val_loss < best
                if improved:
                    meta.update(best_val_loss=val_loss, best_step=step, evals_without_improvement=0)
                else:
                    meta["evals_without_improvement"] += 1
                logging.info(
                    "step %d epoch %d: validation loss %.6g (best %.6g at step %s)",
                    step, meta["epoch"], val_loss, meta["best_val_loss"], meta["best_step"],
                )
                if meta["evals_without_improvement"] >= config.early_stopping_patience:
                    logging.info("early stopping at step %d: %d evaluations without improvement",
                                 step, meta["evals_without_improvement"])
                    meta["finished"] = True
            if last:
                meta["finished"] = True
            periodic = config.checkpoint_every_steps and step % config.checkpoint_every_steps == 0
            if end_of_epoch or periodic or meta["finished"]:
                flush(step)  # losses up to this step are checked before they are checkpointed
                save(step, best=improved)
    finally:
        progress.close()
        ckpt.wait()
        writer.flush()

    if config.restore_best and ckpt.best_step() is not None:
        state, _, best_step = ckpt.restore(state, "best")
        logging.info("restored the best-validation weights of step %d", best_step)
    ckpt.close()
    writer.close()
    return state


def _flatten(d: dict, prefix: str = "") -> dict:
    """Flattens a nested dict into ``a.b`` keys with scalar/str values (for hparams)."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        elif isinstance(v, (int, float, str, bool)):
            out[key] = v
        else:
            out[key] = str(v)
    return out
