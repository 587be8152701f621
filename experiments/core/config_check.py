"""One validation of a whole run config, at the start of every entry point.

``configs/default.py`` writes every default; this module says what each field may hold (type, range,
allowed values) and which combinations are refused, so that a bad value fails at once with a message
that names the field, the value and what is allowed, instead of deep inside a worker process or after
the first epoch. A field missing from the config, or one that ``configs/default.py`` does not define
(a misspelling such as ``lr``), is an error too. ``tests/experiments/test_config_check.py`` keeps
:data:`RULES` and ``configs/default.py`` in step.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Sequence

from flax import traverse_util

from datasets import frames, targets, transforms
from posenet import inception, losses, model
from posenet.cpu import conv


@dataclasses.dataclass(frozen=True)
class Rule:
    """What one field may hold: ``accepts(value)`` and the words for it in messages (``expected``)."""

    accepts: Callable[[Any], bool]
    expected: str


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def integer(minimum: int | None = None, maximum: int | None = None) -> Rule:
    """An int (not a bool) within ``[minimum, maximum]``."""
    bounds = [f">= {minimum}" if minimum is not None else "", f"<= {maximum}" if maximum is not None else ""]
    words = " and ".join(b for b in bounds if b)
    return Rule(lambda v: _is_int(v) and (minimum is None or v >= minimum) and (maximum is None or v <= maximum),
                f"an integer {words}".strip())


def number(low: float | None = None, high: float | None = None, *, low_open=False, high_open=False) -> Rule:
    """A finite int or float within the bounds (``low_open``/``high_open`` exclude the bound)."""
    parts = []
    if low is not None:
        parts.append(f"{'>' if low_open else '>='} {low:g}")
    if high is not None:
        parts.append(f"{'<' if high_open else '<='} {high:g}")

    def accepts(v):
        if not _is_number(v):
            return False
        if low is not None and (v <= low if low_open else v < low):
            return False
        return high is None or (v < high if high_open else v <= high)

    return Rule(accepts, " ".join(["a finite number", " and ".join(parts)]).strip())


def one_of(options: Sequence[Any]) -> Rule:
    return Rule(lambda v: isinstance(v, str) and v in options, f"one of {tuple(options)}")


def boolean() -> Rule:
    return Rule(lambda v: isinstance(v, bool), "True or False")


def text(*, optional: bool = False, nonempty: bool = False) -> Rule:
    words = "a non-empty string" if nonempty else "a string"
    return Rule(lambda v: (optional and v is None) or (isinstance(v, str) and (bool(v) or not nonempty)),
                words + (" or None" if optional else ""))


def sequence(item: Rule, *, nonempty: bool = False) -> Rule:
    words = f"a {'non-empty ' if nonempty else ''}list or tuple of {item.expected.removeprefix('a ')}"
    return Rule(lambda v: isinstance(v, (list, tuple)) and (bool(v) or not nonempty) and all(item.accepts(x) for x in v),
                words)


def _checkpoint_name(v) -> bool:
    return v in ("best", "latest") or (_is_int(v) and v >= 0) or (isinstance(v, str) and v.isdigit())


_POSITIVE = number(0.0, low_open=True)
_NON_NEGATIVE = number(0.0)
_FRACTION = number(0.0, 1.0, high_open=True)

#: Every field of a run config and what it may hold (dotted paths, as in ``--config.a.b=...``).
RULES: dict[str, Rule] = {
    "seed": integer(0, 2**32 - 1),
    "dataset": text(nonempty=True),
    "data_dir": text(optional=True),
    "manual_dir": text(optional=True),
    "lam": _POSITIVE,
    "image_size": integer(inception.MIN_INPUT_SIZE),
    "preprocessing": one_of(transforms.PREPROCESSING_MODES),
    "channel_order": one_of(transforms.CHANNEL_ORDERS),
    "color_jitter": _FRACTION,
    "position_normalization": one_of(targets.NORMALIZATION_MODES),
    "max_train_frames": integer(0),
    "max_test_frames": integer(0),
    "train_sequence_share": number(0.0, 1.0, low_open=True),
    "validation_mode": one_of(frames.VALIDATION_MODES),
    "validation_fraction": _FRACTION,
    "validation_sequences": sequence(Rule(lambda v: isinstance(v, str) or _is_int(v), "sequence names or numbers")),
    "batch_size": integer(1),
    "eval_batch_size": integer(1),
    "num_epochs": integer(1),
    "num_train_steps": Rule(lambda v: _is_int(v) and (v == -1 or v >= 1), "-1 (num_epochs epochs) or an integer >= 1"),
    "keep_partial_batch": boolean(),
    "training_sessions": integer(1),
    "init_from_workdir": text(),
    "num_workers": integer(0),
    "cache_train_images": boolean(),
    "model.width": _POSITIVE,
    "model.head": one_of(model.HEADS),
    "model.outputs": one_of(model.OUTPUTS),
    "model.uncertainty": one_of(model.UNCERTAINTIES),
    "model.dropout": _FRACTION,
    "model.dtype": one_of(("float32", "bfloat16")),
    "model.conv_impl": one_of(conv.CONV_IMPLS),
    "model.num_classes": integer(1),
    "model.pretrained_weights": text(),
    "loss": one_of(losses.LOSSES),
    "beta": _NON_NEGATIVE,
    "homoscedastic_init_s_t": number(),
    "homoscedastic_init_s_q": number(),
    "reprojection_clip_px": _POSITIVE,
    "reprojection_min_depth": _POSITIVE,
    "variance_beta": _NON_NEGATIVE,
    "optimizer.learning_rate": _POSITIVE,
    "optimizer.decay_steps": integer(0),
    "optimizer.decay_rate": _POSITIVE,
    "optimizer.staircase": boolean(),
    "optimizer.floor_rate": _FRACTION,
    "optimizer.grad_clip_norm": _NON_NEGATIVE,
    "optimizer.adam_epsilon": _POSITIVE,
    "optimizer.weight_decay": _NON_NEGATIVE,
    "optimizer.ema_decay": _FRACTION,
    "early_stopping_patience": integer(1),
    "restore_best": boolean(),
    "checkpoint_keep": integer(1),
    "checkpoint_every_steps": integer(0),
    "log_every_steps": integer(1),
    "eval_every_epochs": integer(0),
    "monitor_train_frames": integer(0),
    "progress_bar": boolean(),
    "eval_checkpoint": Rule(_checkpoint_name, "'best', 'latest' or a step number >= 0"),
    "paper_decode_with_gt_norm": boolean(),
    "figure_rotor_convention": one_of(("cga", "notebook")),
    "calibration.levels": sequence(number(0.0, 1.0, low_open=True, high_open=True), nonempty=True),
    "calibration.distance_warning_ratio": number(1.0),
    "refinement.max_features": integer(1),
    "refinement.map_neighbours": integer(1),
    "refinement.ratio": number(0.0, 1.0, low_open=True),
    "refinement.max_epipolar_px": _POSITIVE,
    "refinement.min_pair_matches": integer(2),
    "refinement.min_triangulation_deg": number(0.0, 90.0, high_open=True),
    "refinement.max_reprojection_px": _POSITIVE,
    "refinement.view_depth_m": _NON_NEGATIVE,
    "refinement.frames": integer(1),
    "refinement.min_inliers": integer(4),
    "refinement.ransac_max_error_px": _POSITIVE,
    "refinement.max_shift_fraction": _POSITIVE,
    "refinement.max_turn_deg": number(0.0, 180.0, low_open=True),
    "lambda_analysis.lams": sequence(_POSITIVE, nonempty=True),
    "lambda_analysis.depths": sequence(_POSITIVE, nonempty=True),
    "lambda_analysis.forward_axis": integer(0, 2),
    "lambda_analysis.tolerance": _POSITIVE,
    "compilation_cache_dir": text(),
    "disable_most_optimizations": boolean(),
    "keep_freed_host_memory": boolean(),
}


def _combinations(c: dict[str, Any]) -> list[str]:
    """The combinations of otherwise valid values that are refused, as messages."""
    errors = []
    if c["cache_train_images"] and not (c["preprocessing"] == "paper" and c["color_jitter"] == 0):
        errors.append(
            f"config.cache_train_images = True needs a deterministic training transform, i.e. preprocessing "
            f"'paper' and color_jitter 0.0; got preprocessing = {c['preprocessing']!r}, "
            f"color_jitter = {c['color_jitter']!r}")
    if c["model.pretrained_weights"] and c["model.width"] != 1.0:
        errors.append(
            f"config.model.pretrained_weights = {c['model.pretrained_weights']!r} needs config.model.width = 1.0 "
            f"(ImageNet weights exist for Inception v3 only), got {c['model.width']!r}")
    if c["model.uncertainty"] != "none" and c["loss"] not in losses.MOTOR_LOSSES:
        errors.append(
            f"config.model.uncertainty = {c['model.uncertainty']!r} is trained with the motor coefficients' "
            f"Gaussian NLL, so it needs config.loss in {losses.MOTOR_LOSSES}, got {c['loss']!r}")
    if c["validation_mode"] == "sequences" and not c["validation_sequences"]:
        errors.append("config.validation_sequences = (): validation_mode 'sequences' needs at least one sequence")
    if c["eval_every_epochs"] > 0 and c["validation_mode"] == "last_fraction" and c["validation_fraction"] == 0:
        errors.append(
            f"config.eval_every_epochs = {c['eval_every_epochs']} validates, but config.validation_fraction = 0.0 "
            "holds out no frames: set validation_fraction > 0 or eval_every_epochs = 0")
    percents = [round(100 * level) for level in c["calibration.levels"]]
    if len(set(percents)) != len(percents):
        errors.append(
            f"config.calibration.levels = {c['calibration.levels']!r}: the levels name their bounds and "
            f"coverages by whole percent ({percents}), so no two may round to the same percent")
    return errors


def flatten(config) -> dict[str, Any]:
    """``{"a.b": value}`` of a ConfigDict or nested dict (empty sub-dicts vanish)."""
    tree = config.to_dict() if hasattr(config, "to_dict") else dict(config)
    return traverse_util.flatten_dict(tree, sep=".")


def check(config) -> None:
    """Checks every field of ``config`` against :data:`RULES` and the refused combinations.

    Raises:
      ValueError: listing every problem, one per line: ``config.<field> = <value>: expected <what>``, a
        missing field, a field that is not a config field, or a refused combination.
    """
    values = flatten(config)
    errors = [f"config.{name} is missing (expected {RULES[name].expected}; the defaults are in configs/default.py)"
              for name in RULES if name not in values]
    errors += [f"config.{name} = {values[name]!r} is not a config field (misspelt? the fields are in "
               "configs/default.py)" for name in values if name not in RULES]
    errors += [f"config.{name} = {values[name]!r}: expected {rule.expected}"
               for name, rule in RULES.items() if name in values and not rule.accepts(values[name])]
    if not errors:
        errors = _combinations(values)
    if errors:
        raise ValueError("invalid config:\n  " + "\n  ".join(errors))
