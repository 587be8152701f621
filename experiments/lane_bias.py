"""``python -m experiments.lane_bias --eval=LABEL=DIR [--eval=...] [--run=DIR] --out=FILE.json``: where across
the lane band of a synthetic lane scene a regressor puts each walk (``experiments.studies.uncertainty.lanes``;
docs/uncertainty.md). ``DIR`` of ``--eval`` is an ``experiments.evaluate`` output folder of a
``synthetic_scene`` dataset (read from its ``results.json``): per walk, the true and predicted lane fraction,
the median error and each estimator's median sigma. ``--run=DIR`` adds read-outs of the lane from that
run's features (ridge, ``--probe_ridge``; with ``--probe_neighbours=K`` also the mean of the K nearest
fitted frames), fitted on each ``--probe_fit`` subset and applied to its splits and to the test split of
each ``--probe_dataset``. Prints the Markdown tables; writes the figures to ``--out``.
"""

from __future__ import annotations

import json
import os

from absl import app, flags

from experiments.studies.uncertainty import lanes

_EVAL = flags.DEFINE_multi_string("eval", [], "LABEL=DIR of an evaluation (repeatable).")
_RUN = flags.DEFINE_string("run", None, "A run directory whose features are read out (optional).")
_PROBE_FIT = flags.DEFINE_multi_enum("probe_fit", ["train", "validation"], ["train", "validation"],
                                     "Frames the read-out is fitted on (repeatable).")
_PROBE_DATASET = flags.DEFINE_multi_string("probe_dataset", [], "Another synthetic_scene config whose test split "
                                           "the read-out is applied to (repeatable).")
_PROBE_RIDGE = flags.DEFINE_float("probe_ridge", 100.0, "Ridge strength of the read-out (standardised features).")
_PROBE_NEIGHBOURS = flags.DEFINE_integer("probe_neighbours", 0, "Also read out the mean position of this many "
                                         "nearest fitted frames in cosine (0: no such read-out).", lower_bound=0)
_OUT = flags.DEFINE_string("out", None, "JSON file to write.")


def _evaluation(item: str) -> tuple[str, str, str]:
    label, sep, directory = item.partition("=")
    results = os.path.join(directory, "results.json")
    if not (sep and label and directory):
        raise app.UsageError(f"--eval={item}: expected LABEL=DIR")
    if not os.path.exists(results):
        raise app.UsageError(f"--eval={item}: {results} does not exist (an experiments.evaluate output folder)")
    with open(results) as f:
        dataset = json.load(f)["dataset"]
    try:
        lanes.trajectory_of(dataset)
    except ValueError as e:
        raise app.UsageError(f"--eval={item}: {e}") from None
    return label, directory, dataset


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments {argv[1:]}")
    if not _EVAL.value and not _RUN.value:
        raise app.UsageError("give at least one --eval=LABEL=DIR or a --run=DIR")
    if _RUN.value and not os.path.isfile(os.path.join(_RUN.value, "config.json")):
        raise app.UsageError(f"--run={_RUN.value}: not a run directory (no config.json; the --workdir of "
                             "experiments.train)")
    for dataset in _PROBE_DATASET.value:
        try:
            lanes.trajectory_of(dataset)
        except ValueError as e:
            raise app.UsageError(f"--probe_dataset={dataset}: {e}") from None
    checked = [_evaluation(item) for item in _EVAL.value]  # every input before any work
    evaluations = {label: lanes.evaluation_lanes(directory, dataset) for label, directory, dataset in checked}
    probes = (lanes.probe_run(_RUN.value, _PROBE_FIT.value, _PROBE_DATASET.value, _PROBE_RIDGE.value,
                              _PROBE_NEIGHBOURS.value)
              if _RUN.value else None)
    with open(_OUT.value, "w") as f:
        json.dump({"evaluations": evaluations, **({"probe": probes} if probes else {})}, f, indent=2)
    print(lanes.markdown(evaluations, probes))


if __name__ == "__main__":
    flags.mark_flags_as_required(["out"])
    app.run(main)
