"""The loss study's grids and run configs: which trials a method gets, how a run is named after its
settings, its training budget, its config, and the selection on validation.

Runs are keyed by their settings, not by their place in a grid (:func:`settings_key`): a trial is
``<scene>/<method>/trial_<key>``, the final runs of a setting ``<scene>/<method>/final_<key>/seed_<k>``; a
fine-tune's key ends with ``_from_<its start's key>`` (:func:`run_key`). The trial with the lowest
:func:`validation_score` is selected (:func:`select`, which reads nothing but validation results).
"""

from __future__ import annotations

import itertools
import os

import ml_collections
import numpy as np

from experiments.evaluation import baselines

FACTORS = {"lam_factor": "lam", "beta_factor": "beta"}  # grid fields that multiply a scene's own value
SHORT_NAMES = {"optimizer.learning_rate": "lr", "lam_factor": "lam_x", "beta_factor": "beta_x",
               "homoscedastic_init_s_q": "s_q"}  # in run keys; other fields by their last part


def balanced_beta(position: np.ndarray, orientation: np.ndarray) -> dict:
    """The ``beta`` at which PoseNet's two terms are equal for the mean pose of training baselines.

    ``beta = median_i ||t_i - t_mean|| / median_i d(q_i, q_mean)``, ``d`` the sign-invariant quaternion
    distance ``min(||q - q_mean||, ||q + q_mean||)``, the mean pose that of ``experiments.evaluation.baselines.mean_pose``.
    PoseNet asks that beta keep the expected position and orientation errors about equal; this is that
    balance before training (at the end, rotations fall further, so a larger beta balances them).

    Args:
      position: ``(N, 3)`` camera centres in the regressed space (metres for ``"center"``).
      orientation: ``(N, 4)`` unit quaternions ``(w, x, y, z)``.

    Returns:
      ``{"beta", "median_position", "median_quaternion_distance"}``.
    """
    t_mean, q_mean = baselines.mean_pose(position, orientation)
    q = np.asarray(orientation, np.float64)
    spread = float(np.median(np.linalg.norm(np.asarray(position, np.float64) - t_mean, axis=-1)))
    turn = float(np.median(np.minimum(np.linalg.norm(q - q_mean, axis=-1), np.linalg.norm(q + q_mean, axis=-1))))
    if not (spread > 0 and turn > 0):
        raise ValueError(f"balanced_beta: the training poses do not vary (median distances {spread}, {turn})")
    return {"beta": spread / turn, "median_position": spread, "median_quaternion_distance": turn}


def trials(study, method: str) -> list[dict]:
    """The method's tuning grid, one ``{field: value}`` per trial (``optimizer.learning_rate`` crossed
    with its own field; a method without ``learning_rates`` tunes its own field alone)."""
    entry = study.methods[method]
    own = [(entry.grid.field, v) for v in entry.grid.choices]
    if not entry.learning_rates:
        return [dict([pair]) for pair in own]
    return [{"optimizer.learning_rate": float(lr), field: value}
            for lr, (field, value) in itertools.product(entry.learning_rates, own)]


def check_order(study) -> list[str]:
    """``study.order``: every method once, each fine-tune after the method it starts from."""
    names = list(study.order)
    if sorted(names) != sorted(study.methods):
        raise ValueError(f"study.order {names} must list every method of study.methods {sorted(study.methods)} once")
    for i, name in enumerate(names):
        start = study.methods[name].init_from
        if start and start not in names[:i]:
            raise ValueError(f"study method {name!r} fine-tunes {start!r}, which must come before it in study.order")
    return names


def _ordered(settings: dict) -> list[tuple[str, object]]:
    """The learning rate first, then the other fields by name."""
    rate = [(k, v) for k, v in settings.items() if k == "optimizer.learning_rate"]
    return rate + sorted((k, v) for k, v in settings.items() if k != "optimizer.learning_rate")


def settings_key(settings: dict) -> str:
    """A run's settings as a directory name: ``{"optimizer.learning_rate": 0.003, "lam_factor": 0.1}`` ->
    ``"lr0.003_lam_x0.1"`` (:data:`SHORT_NAMES`, values in ``%g``; the learning rate first)."""
    if not settings:
        raise ValueError("settings_key: no settings")
    parts = []
    for field, value in _ordered(settings):
        name = SHORT_NAMES.get(field, field.split(".")[-1])
        parts.append(f"{name}{float(value):g}" if isinstance(value, (int, float)) else f"{name}{value}")
    return "_".join(parts)


def run_key(settings: dict, start_key: str = "") -> str:
    """The key of a run: its :func:`settings_key`, and for a fine-tune ``_from_<start_key>`` (the key of the
    setting it starts from), so that a fine-tune of another start is another run."""
    return settings_key(settings) + (f"_from_{start_key}" if start_key else "")


def trial_name(key: str) -> str:
    """A tuning trial's directory under ``<scene>/<method>``."""
    return f"trial_{key}"


def final_name(key: str, seed: int) -> str:
    """A final run's directory under ``<scene>/<method>``: ``final_<key>/seed_<k>``."""
    return os.path.join(f"final_{key}", f"seed_{int(seed)}")


def selected_interior(study, method: str, settings: dict) -> bool:
    """True when the selected ``settings`` lie inside the method's grid on every axis (neither its smallest
    nor its largest value; an axis of fewer than three values has no inside)."""
    entry = study.methods[method]
    axes = {entry.grid.field: [float(v) for v in entry.grid.choices]}
    if entry.learning_rates:
        axes["optimizer.learning_rate"] = [float(v) for v in entry.learning_rates]
    for field, values in axes.items():
        value = float(settings[field])
        if len(values) < 3 or value in (min(values), max(values)):
            return False
    return True


def steps_of(study, scene: str, method: str, final: bool) -> int:
    """Training steps of one run of ``method`` on ``scene``: the method's ``steps``, or, for a final run
    (``final``) of a method trained from scratch, the scene's ``final_steps`` where it sets one (trials
    are then tuned at the shorter budget, the same for every method)."""
    entry = study.methods[method]
    final_steps = int(study.scenes[scene].final_steps)
    if final and final_steps and not entry.init_from:
        return final_steps
    return int(entry.steps)


def total_steps(study, scene: str, method: str, final: bool) -> int:
    """Steps behind a run's model: its own (:func:`steps_of`) plus those of the run it fine-tunes."""
    entry = study.methods[method]
    start = total_steps(study, scene, entry.init_from, final) if entry.init_from else 0
    return steps_of(study, scene, method, final) + start


def legacy_start_steps(study, method: str) -> int | None:
    """The start's steps of a fine-tune record written before ``start_steps`` was recorded (2026-12-22):
    then every start had its own method's ``steps``. None for a method trained from scratch."""
    entry = study.methods[method]
    if not entry.init_from:
        return None
    return int(study.methods[entry.init_from].steps) + (legacy_start_steps(study, entry.init_from) or 0)


def run_config(study, scene: str, method: str, settings: dict, seed: int, scene_lam: float,
               init_from: str = "", scene_beta: float | None = None, final: bool = False) -> ml_collections.ConfigDict:
    """The run config of one trial or final run (``final``): ``study.base`` with the scene, the method's
    loss, last layer and steps (:func:`steps_of`), ``settings`` (``lam_factor`` multiplies ``scene_lam``,
    ``beta_factor`` ``scene_beta``), the seed and the start."""
    entry, where = study.methods[method], study.scenes[scene]
    config = ml_collections.ConfigDict(study.base.to_dict())
    config.dataset = where.dataset
    config.lambda_analysis.depths = tuple(where.depths)
    if where.validation_sequences:
        config.validation_mode = "sequences"
        config.validation_sequences = tuple(where.validation_sequences)
    config.loss = entry.loss
    config.model.outputs = entry.outputs
    steps = steps_of(study, scene, method, final)
    config.num_train_steps = steps
    config.optimizer.decay_steps = max(1, round(float(study.decay_fraction) * steps))
    config.monitor_train_frames = int(entry.monitor_train_frames)
    config.eval_every_epochs = int(entry.eval_every_epochs)
    config.lam = float(scene_lam)
    for field, value in settings.items():
        if field == "lam_factor":
            config.lam = float(scene_lam) * float(value)
            continue
        if field == "beta_factor":
            if scene_beta is None:
                raise ValueError(f"study method {method!r}: beta_factor needs the scene's balanced beta")
            config.beta = float(scene_beta) * float(value)
            continue
        *parents, leaf = field.split(".")
        target = config
        for part in parents:
            target = target[part]
        target[leaf] = value
    config.seed = int(seed)
    config.init_from_workdir = init_from
    return config


def validation_score(results: dict) -> float:
    """``median_pos / mean_pose_pos + median_rot / mean_pose_rot`` of a validation ``results.json``
    (standard medians, each divided by the mean-pose baseline's on the same frames; lower is better)."""
    if results.get("split") != "validation":
        raise ValueError(f"validation_score: expected validation results, got split {results.get('split')!r}")
    s, b = results["standard"], results["mean_pose_baseline"]
    return s["median_position_m"] / b["median_position_m"] + s["median_rotation_deg"] / b["median_rotation_deg"]


def select(records: list[dict]) -> int:
    """Index of the selected trial: the lowest ``validation.score`` of the trial records (their
    ``study_run.json``); only the ``validation`` block of each is read. A non-finite score (a diverged
    trial) is never selected; the first of equal scores is."""
    scores = np.array([r["validation"]["score"] for r in records], np.float64)
    if not len(scores) or not np.any(np.isfinite(scores)):
        raise ValueError(f"study selection: no finite validation scores among {len(scores)} trials")
    return int(np.argmin(np.where(np.isfinite(scores), scores, np.inf)))
