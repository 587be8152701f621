"""A run directory's own files, shared by training and evaluation: config, normalisation, checkpoints,
and the weights another run starts from (:func:`initial_weights`, the warm start).

Layout of ``workdir`` (besides TensorBoard events and the evaluation reports)::

    config.json                   the resolved config the run trains with
    position_normalization.json   the map from world metres to the regressed positions
    input_format.json             how the dataset stores frames (short side, JPEG quality), for photos
    validation_curve.jsonl        one line per validation: step, epoch, loss, median errors (m, deg)
    checkpoints/, checkpoints_best/   see :mod:`experiments.core.checkpointing`
"""

from __future__ import annotations

import json
import os
from typing import Any

import jax
import ml_collections
import numpy as np
from absl import logging

from configs import default
from datasets import targets
from experiments.core import checkpointing
from posenet import steps

CONFIG_FILE = "config.json"
NORMALIZATION_FILE = "position_normalization.json"
INPUT_FORMAT_FILE = "input_format.json"
VALIDATION_CURVE_FILE = "validation_curve.jsonl"


def write_run_files(workdir: str, config: ml_collections.ConfigDict,
                    normalization: targets.PositionNormalization, input_format: dict[str, int]) -> None:
    """Writes ``config.json``, ``position_normalization.json`` and ``input_format.json`` (process 0 only;
    ``input_format``: ``datasets.frames.stored_image_format``).

    A resumed run whose config differs from the one the workdir was started with logs a warning naming
    the file, and the new config replaces the old one.
    """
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
    with open(os.path.join(workdir, INPUT_FORMAT_FILE), "w") as f:
        json.dump(input_format, f, indent=2)


def append_validation(workdir: str, record: dict) -> None:
    """Appends one validation's ``record`` (``step``, ``epoch``, ``loss``, ``median_position_m``,
    ``median_rotation_deg``) to ``workdir/validation_curve.jsonl`` (process 0 only)."""
    if jax.process_index() != 0:
        return
    with open(os.path.join(workdir, VALIDATION_CURVE_FILE), "a") as f:
        f.write(json.dumps(record) + "\n")


def read_validation_curve(workdir: str) -> list[dict]:
    """The run's validations in step order, one per step (a step validated again after a resume keeps
    its last record); ``[]`` when the run never validated."""
    path = os.path.join(workdir, VALIDATION_CURVE_FILE)
    if not os.path.exists(path):
        return []
    by_step = {}
    with open(path) as f:
        for number, line in enumerate(f, 1):
            if line.strip():
                try:
                    record = json.loads(line)
                    by_step[int(record["step"])] = record
                except (ValueError, KeyError) as error:
                    raise ValueError(f"{path}, line {number}: not a validation record ({error})") from error
    return [by_step[s] for s in sorted(by_step)]


def _run_file(workdir: str, name: str) -> str:
    path = os.path.join(workdir, name)
    if not os.path.exists(path):
        raise ValueError(f"{path} does not exist: is {workdir} the workdir of an experiments.train run?")
    return path


def read_normalization(workdir: str) -> targets.PositionNormalization:
    """The run's ``position_normalization.json``."""
    with open(_run_file(workdir, NORMALIZATION_FILE)) as f:
        return targets.PositionNormalization.from_dict(f.read())


def read_input_format(workdir: str) -> dict[str, int]:
    """The run's ``input_format.json``: ``{"short_side", "jpeg_quality"}`` of its dataset's stored frames."""
    with open(_run_file(workdir, INPUT_FORMAT_FILE)) as f:
        data = json.load(f)
    return {"short_side": int(data["short_side"]), "jpeg_quality": int(data["jpeg_quality"])}


def read_config(workdir: str) -> ml_collections.ConfigDict:
    """The ``config.json`` a training run wrote into ``workdir``.

    A field added to ``configs/default.py`` after the run was trained is filled with its default (every
    such field defaults to the behaviour from before it existed) and logged; unknown fields are left for
    ``experiments.core.config_check`` to refuse.
    """
    path = _run_file(workdir, CONFIG_FILE)
    with open(path) as f:
        saved = json.load(f)
    filled = []

    def fill(into: dict, defaults: dict, prefix: str) -> None:
        for key, value in defaults.items():
            if isinstance(value, dict) and isinstance(into.get(key), dict):
                fill(into[key], value, f"{prefix}{key}.")
            elif key not in into:
                into[key] = value
                filled.append(f"{prefix}{key}={value!r}")

    fill(saved, default.get_config().to_dict(), "")
    config = ml_collections.ConfigDict(saved)
    logging.info("run config: %s", path)
    if filled:
        logging.info("%s predates config fields %s: their defaults are used", path, ", ".join(filled))
    return config


def check_normalization(workdir: str, normalization: targets.PositionNormalization) -> None:
    """Raises ValueError if the run's saved normalisation differs from ``normalization`` (the statistics of
    the training frames now), i.e. the dataset changed since the run was trained."""
    path = os.path.join(workdir, NORMALIZATION_FILE)
    saved = read_normalization(workdir)
    if not saved.matches(normalization):
        raise ValueError(
            f"{path} (mean {saved.mean.tolist()}, scale {saved.scale:g}) differs from the training split's "
            f"statistics (mean {normalization.mean.tolist()}, scale {normalization.scale:g}): was the dataset "
            "rebuilt or its version changed since this run was trained?")


def template_state(config: ml_collections.ConfigDict):
    """A train state with the run's structure, randomly initialised (no pretrained weights are read):
    the target that checkpoints are restored into."""
    cfg = ml_collections.ConfigDict(config.to_dict())
    cfg.model.pretrained_weights = ""
    return steps.create_train_state(jax.random.PRNGKey(cfg.seed), cfg, (1, cfg.image_size, cfg.image_size, 3))


def restore(workdir: str, template: Any, which: str | int, keep: int) -> tuple[Any, dict, int, str]:
    """Restores checkpoint ``which`` ("best", "latest" or a step) of ``workdir`` into ``template``.

    "best" falls back to the latest checkpoint, with a warning, when the run has none (it was trained
    without validation). Logs the checkpoint's path.

    Returns:
      ``(state, meta, step, kind)``: ``kind`` is the checkpoint used, ``"latest"`` after a fallback.

    Raises:
      ValueError: the run has no such checkpoint (the message lists the steps it has).
    """
    ckpt = checkpointing.Checkpointer(workdir, keep)
    try:
        if which == "best" and ckpt.best_step() is None and ckpt.latest_step() is not None:
            logging.warning("%s has no best-validation checkpoint (trained without validation): using the latest",
                            workdir)
            which = "latest"
        restored = ckpt.restore(template, which)
        if restored is None:
            raise ValueError(f"no {which!r} checkpoint in {workdir} (latest steps {ckpt.all_steps()}, best step "
                             f"{ckpt.best_step()})")
    finally:
        ckpt.close()
    state, meta, step = restored
    logging.info("restored the %s checkpoint (step %d) of %s", which, step, workdir)
    return state, meta, step, str(which)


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
    other = read_config(source)
    restored, _, step, kind = restore(source, template_state(other), other.eval_checkpoint, other.checkpoint_keep)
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
