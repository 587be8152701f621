"""``python -m experiments.evaluate --workdir=DIR [--checkpoint=best|latest|STEP] [--split=test]``.

Runs the trained network of a workdir on the test split and writes, into the workdir (or
``--output_dir``): ``results.json``, ``predictions.csv``, ``table1_row.md`` and ``figures/fig*.png``.
``--split=train`` or ``validation`` writes the same files into ``DIR/eval_<split>/`` instead (unless
``--output_dir`` is given), leaving the test reports alone. ``--tta=K`` and ``--sequence_smoothing=W``
evaluate with test-time views or the sequence smoother (``experiments.inference.estimate``); ``--retrieval=1,5``
adds image retrieval in the run's feature space and the nearest-training-pose oracle
(``experiments.evaluation.retrieval``). ``--workdir`` repeated evaluates an ensemble of runs of one config (the mean
of their motors, their spread as the uncertainty) and then needs ``--output_dir``. With an uncertainty
estimator on (an ensemble, ``--tta`` > 1, a run with a learned variance) ``results.json`` has an
``"uncertainty"`` entry (docs/uncertainty.md), each estimator's coverage of its bounds calibrated on the
validation split. ``--refine=MAP_DIR`` also refines each frame's pose on a map (``experiments.build_map``;
``--refine_frames``, ``--refine_min_inliers``): a ``"refinement"`` entry (docs/refinement.md).
``--dataset=NAME`` evaluates on another dataset whose training split is the run's. Prints the Markdown
table and where the files are.
"""

from __future__ import annotations

import os

from absl import app, flags

from configs import scenes
from experiments.core import cli, rundir
from experiments.evaluation import pipeline, retrieval

_RUN = cli.define_prediction_flags("Directory of an experiments.train run (repeatable: an ensemble of runs of "
                                   "one config; needs --output_dir).")
_SPLIT = flags.DEFINE_enum("split", "test", ["test", "validation", "train"],
                           "Frames to evaluate: the test split, the held-out validation frames, or the "
                           "training frames (no augmentation; to tell under- from overfitting).")
_RETRIEVAL = flags.DEFINE_list("retrieval", [], "Neighbour counts k of the retrieval reference (e.g. 1,5; "
                               "empty = off).")
_DATASET = flags.DEFINE_string("dataset", None, "Evaluate on this dataset instead of the run's (one whose training "
                               "split is the run's, e.g. synthetic_scene/courtyard_unlike).")
_OUTPUT = flags.DEFINE_string("output_dir", None, "Where to write results (default: the workdir for the test "
                              "split, DIR/eval_<split> for the others).")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments {argv[1:]}")
    workdirs = list(_RUN.workdir.value)
    if len(workdirs) > 1 and not _OUTPUT.value:
        raise app.UsageError(f"{len(workdirs)} --workdir (an ensemble) need --output_dir: the reports belong to "
                             "none of the members")
    title = scenes.title(rundir.read_config(workdirs[0]).dataset)
    results = pipeline.evaluate(workdirs if len(workdirs) > 1 else workdirs[0], _RUN.checkpoint.value, _SPLIT.value,
                                _OUTPUT.value, title=title, tta=_RUN.tta.value,
                                sequence_smoothing=_RUN.sequence_smoothing.value,
                                retrieval=retrieval.parse_ks(_RETRIEVAL.value), refine=_RUN.refine.value,
                                refine_frames=_RUN.refine_frames.value,
                                refine_min_inliers=_RUN.refine_min_inliers.value, dataset=_DATASET.value)
    print(results["table_markdown"])
    if "refinement" in results:
        r = results["refinement"]
        print(f"refined {100 * r['share_refined']:.0f}% on {_RUN.refine.value}: median {r['median_position_m']:.3f} m, "
              f"{r['median_rotation_deg']:.2f} deg (regressed {r['regressed_median_position_m']:.3f} m, "
              f"{r['regressed_median_rotation_deg']:.2f} deg), {r['seconds_per_query']:.2f} s per query")
    out = _OUTPUT.value or pipeline.default_output_dir(os.path.abspath(workdirs[0]), _SPLIT.value)
    print(f"results: {os.path.join(out, 'results.json')}; per-frame: {os.path.join(out, 'predictions.csv')}")
    print(f"figures: {os.path.join(out, pipeline.FIGURES_DIR)}/")


if __name__ == "__main__":
    flags.mark_flags_as_required(["workdir"])
    app.run(main)
