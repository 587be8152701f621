"""The config-file flag of the entry points (``--config=FILE``, ``--study=FILE``), which refuses unknown fields.

:func:`define_config_file` is ``ml_collections.config_flags.DEFINE_config_file`` except that an override
of a field the loaded config does not have, such as ``--config.lr=1``, prints one line naming it and the
closest fields, ``--config.lr: no such field; did you mean optimizer.learning_rate?``, and exits with
status 2, instead of a traceback ending in ``AttributeError: "'lr'"``.

Why in the flag's file parser: ml_collections applies the ``--config.FIELD`` overrides while absl parses
the flags (``FLAGS(argv)`` inside ``app.run``, or at definition for a flag with a default), before
``main`` runs, so a ``try`` in ``main`` comes too late. The file parser runs at that point, with the
loaded config in hand and before any override is looked up.
"""

from __future__ import annotations

import dataclasses
import difflib
import re
import sys
from typing import Iterable, Sequence

from absl import flags
from ml_collections import config_flags
from ml_collections.config_flags import config_flags as config_flags_lib

from experiments.core import config_check


def override_paths(name: str, argv: Sequence[str]) -> list[str]:
    """The ``FIELD`` (a dotted path) of every ``--name.FIELD[=VALUE]`` or ``--noname.FIELD`` in ``argv``."""
    pattern = re.compile(rf"^--?(?:no)?{re.escape(name)}\.([^=]+)")
    return [m.group(1) for m in map(pattern.match, argv) if m]


def known_paths(config) -> set[str]:
    """Every field of ``config`` that an override may name: its leaves (``"optimizer.learning_rate"``)
    and the sub-configs above them (``"optimizer"``)."""
    known = set()
    for leaf in config_check.flatten(config):
        parts = leaf.split(".")
        known.update(".".join(parts[:i]) for i in range(1, len(parts) + 1))
    return known


def _initials(name: str) -> str:
    """``"learning_rate"`` -> ``"lr"``: the first letters of the words of a snake_case name."""
    return "".join(word[:1] for word in name.split("_"))


def closest_fields(path: str, fields: Iterable[str], n: int = 3) -> list[str]:
    """Up to ``n`` of ``fields`` (dotted paths) that ``path`` was probably meant to be, best first.

    The fields whose last part is ``path``'s last part or its abbreviation (``lr`` ->
    ``optimizer.learning_rate``, ``learning_rate`` -> ``optimizer.learning_rate``); if none, those
    closest in spelling (``difflib`` ratio >= 0.75 and within 0.1 of the best, of the whole paths or of
    their last parts: ``optimizer.lerning_rate`` -> ``optimizer.learning_rate``).
    """
    leaf = path.rsplit(".", 1)[-1]
    last = {field: field.rsplit(".", 1)[-1] for field in sorted(fields)}
    same = [f for f, tail in last.items() if leaf == tail or ("_" in tail and leaf == _initials(tail))]
    ratio = {f: max(difflib.SequenceMatcher(None, path, f).ratio(), difflib.SequenceMatcher(None, leaf, tail).ratio())
             for f, tail in last.items()}
    best = max(ratio.values(), default=0.0)
    spelt = sorted((f for f, r in ratio.items() if r >= max(0.75, best - 0.1)), key=lambda f: -ratio[f])
    return (same or spelt)[:n]


def unknown_field_message(flag: str, path: str, fields: Iterable[str], source: str) -> str:
    """One line: ``--<flag>.<path>: no such field; did you mean <closest>?`` (or where the fields are)."""
    closest = closest_fields(path, fields)
    if not closest:
        return f"--{flag}.{path}: no such field in {source}"
    words = closest[0] if len(closest) == 1 else f"{', '.join(closest[:-1])} or {closest[-1]}"
    return f"--{flag}.{path}: no such field; did you mean {words}?"


class _CheckedConfigFileParser(config_flags_lib.ConfigFileFlagParser):
    """Loads the config file, then exits with status 2 if an override in ``sys.argv`` names no field of it."""

    def parse(self, path):
        config = super().parse(path)
        if not hasattr(config, "to_dict") and not isinstance(config, dict):
            return config  # an unreadable file: ml_collections reports it when the config is used
        argv = flags.FLAGS.read_flags_from_files(sys.argv, force_gnu=False)
        known = known_paths(config)
        # Index syntax (``a.b[0]``) is left to ml_collections.
        unknown = [p for p in override_paths(self.name, argv) if p not in known and "[" not in p]
        if unknown:
            for p in dict.fromkeys(unknown):
                print(unknown_field_message(self.name, p, known, path), file=sys.stderr)
            sys.exit(2)
        return config


def define_config_file(name: str, default: str | None, help_string: str, *,
                       lock_config: bool = True) -> flags.FlagHolder:
    """``config_flags.DEFINE_config_file(name, default, help_string, lock_config=...)`` whose overrides must
    name fields of the loaded config (see the module docstring); returns the flag's holder."""
    holder = config_flags.DEFINE_config_file(name, None, help_string, lock_config=lock_config)
    flags.FLAGS[name].parser = _CheckedConfigFileParser(name=name, lock_config=lock_config)
    if default is not None:  # parsed now, by the checking parser, unless the command line names a file
        flags.FLAGS.set_default(name, default)
    return holder


@dataclasses.dataclass(frozen=True)
class PredictionFlags:
    """The flags ``evaluate`` and ``localize`` share (:func:`define_prediction_flags`), as absl flag holders."""

    workdir: flags.FlagHolder
    checkpoint: flags.FlagHolder
    tta: flags.FlagHolder
    sequence_smoothing: flags.FlagHolder
    refine: flags.FlagHolder
    refine_frames: flags.FlagHolder
    refine_min_inliers: flags.FlagHolder


def define_prediction_flags(workdir_help: str) -> PredictionFlags:
    """Defines ``--workdir`` (repeatable: an ensemble), ``--checkpoint``, ``--tta``,
    ``--sequence_smoothing`` and the refinement's ``--refine``, ``--refine_frames``,
    ``--refine_min_inliers`` for the calling entry point (each runs in a process of its own, so a flag is
    defined once per process)."""
    return PredictionFlags(
        workdir=flags.DEFINE_multi_string("workdir", None, workdir_help),
        checkpoint=flags.DEFINE_string("checkpoint", None, "best | latest | STEP (default: config.eval_checkpoint)."),
        tta=flags.DEFINE_integer("tta", 1, "Test-time views averaged on the motor manifold (1 = off; "
                                 "experiments.inference.estimate)."),
        sequence_smoothing=flags.DEFINE_integer("sequence_smoothing", 0, "Window (frames) of the smoother over each "
                                                "sequence's motors (0 = off)."),
        refine=flags.DEFINE_string("refine", None, "A map directory (python -m experiments.build_map): refine each "
                                   "pose on it (docs/refinement.md); default off."),
        refine_frames=flags.DEFINE_integer("refine_frames", None, "Map frames a query is matched with (default "
                                           "config.refinement.frames)."),
        refine_min_inliers=flags.DEFINE_integer("refine_min_inliers", None, "Fewer PnP inliers keep the regressed "
                                                "pose (default config.refinement.min_inliers)."))
