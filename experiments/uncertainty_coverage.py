"""``python -m experiments.uncertainty_coverage --eval=LABEL=DIR:BLOCK [--eval=...] --out=FILE.json``: each
estimator's Spearman correlation and the coverage of its bounds before and after calibration, with block
bootstrap intervals, on evaluated test walks (``experiments.studies.uncertainty.coverage``;
docs/uncertainty.md). ``DIR`` is an ``experiments.evaluate`` output folder, ``BLOCK`` the bootstrap's block
length (frames) for its scene; evaluations sharing a LABEL are one set of test walks. ``--validation=
LABEL=DIR`` (repeatable; an evaluation of the validation split) adds each estimator's leave-one-walk-out
coverage there (``coverage.leave_one_walk_out``: how near nominal a few walks can be expected to come).
``--compare=LABEL=DIR_A,DIR_B:BLOCK`` (repeatable; two evaluations of the same frames) adds the paired
differences A minus B of every estimator they share (``coverage.compare``), Holm-corrected over all of them.
Prints the Markdown tables; writes the figures to ``--out``.
"""

from __future__ import annotations

import json

from absl import app, flags

from experiments.studies.uncertainty import coverage

_EVAL = flags.DEFINE_multi_string("eval", None, "LABEL=DIR:BLOCK (repeatable).")
_VALIDATION = flags.DEFINE_multi_string("validation", [], "LABEL=DIR of a validation-split evaluation (repeatable).")
_COMPARE = flags.DEFINE_multi_string("compare", [], "LABEL=DIR_A,DIR_B:BLOCK, paired A - B (repeatable).")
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
    comparisons = []
    for item in _COMPARE.value:
        label, sep, rest = item.partition("=")
        pair, colon, block = rest.rpartition(":")
        dir_a, comma, dir_b = pair.partition(",")
        if not (sep and label and colon and comma and dir_a and dir_b and block.isdigit() and int(block) >= 1):
            raise app.UsageError(f"--compare={item}: expected LABEL=DIR_A,DIR_B:BLOCK (BLOCK a whole number >= 1)")
        comparisons.append((label, dir_a, dir_b, int(block)))
    results = coverage.table(evaluations, _SAMPLES.value)
    held_out = coverage.leave_one_walk_out_table(validations)
    paired = coverage.compare_table(comparisons, _SAMPLES.value)
    extra = {k: v for k, v in (("leave_one_walk_out", held_out), ("compare", paired)) if v}
    with open(_OUT.value, "w") as f:
        json.dump({**results, **extra}, f, indent=2)
    print(coverage.markdown(results))
    if held_out:
        print()
        print(coverage.leave_one_walk_out_markdown(held_out))
    if paired:
        print()
        print(coverage.compare_markdown(paired))


if __name__ == "__main__":
    flags.mark_flags_as_required(["eval", "out"])
    app.run(main)
