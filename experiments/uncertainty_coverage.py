"""``python -m experiments.uncertainty_coverage --eval=LABEL=DIR:BLOCK [--eval=...] --out=FILE.json``: each
estimator's Spearman correlation and the coverage of its bounds before and after calibration, with block
bootstrap intervals, on evaluated test walks (``experiments.studies.uncertainty.coverage``;
docs/uncertainty.md). ``DIR`` is an ``experiments.evaluate`` output folder, ``BLOCK`` the bootstrap's block
length (frames) for its scene; evaluations sharing a LABEL are one set of test walks. ``--validation=
LABEL=DIR`` (repeatable; an evaluation of the validation split) adds each estimator's leave-one-walk-out
coverage there (``coverage.leave_one_walk_out``: how near nominal a few walks can be expected to come).
Prints the Markdown tables; writes the figures to ``--out``.
"""

from __future__ import annotations

import json

from absl import app, flags

from experiments.studies.uncertainty import coverage

_EVAL = flags.DEFINE_multi_string("eval", None, "LABEL=DIR:BLOCK (repeatable).")
_VALIDATION = flags.DEFINE_multi_string("validation", [], "LABEL=DIR of a validation-split evaluation (repeatable).")
_OUT = flags.DEFINE_string("out", None, "JSON file to write.")
_SAMPLES = flags.DEFINE_integer("samples", 2000, "Bootstrap resamples.")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments {argv[1:]}")
    evaluations = []
    for item in _EVAL.value:
        label, sep, rest = item.partition("=")
        directory, colon, block = rest.rpartition(":")
        if not (sep and colon and block.isdigit() and int(block) >= 1):
            raise app.UsageError(f"--eval={item}: expected LABEL=DIR:BLOCK (BLOCK a whole number >= 1)")
        evaluations.append((label, directory, int(block)))
    validations = []
    for item in _VALIDATION.value:
        label, sep, directory = item.partition("=")
        if not (sep and label and directory):
            raise app.UsageError(f"--validation={item}: expected LABEL=DIR")
        validations.append((label, directory))
    results = coverage.table(evaluations, _SAMPLES.value)
    held_out = coverage.leave_one_walk_out_table(validations)
    with open(_OUT.value, "w") as f:
        json.dump({**results, "leave_one_walk_out": held_out} if held_out else results, f, indent=2)
    print(coverage.markdown(results))
    if held_out:
        print()
        print(coverage.leave_one_walk_out_markdown(held_out))


if __name__ == "__main__":
    flags.mark_flags_as_required(["eval", "out"])
    app.run(main)
