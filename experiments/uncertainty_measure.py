"""``python -m experiments.uncertainty_measure --scene=courtyard --workdir=DIR --out=FILE.json``: the three
uncertainty estimators measured on a synthetic scene (docs/uncertainty.md).

The network and recipe are the loss study's selected motor-MSE trial on the courtyard (``configs/studies/
losses.py``: width 0.25 at 99 px, the baseline trunk with a motor output, Adam at 3e-3, ``lam`` a tenth of
the ``lambda_analysis`` rule's, its validation walks), fixed in advance for both scenes, with ``--steps``
steps (the rate decays over 75 % of them to a tenth, then holds). Trained: ``--seeds`` plain runs (the
ensemble's members; the first also gives test-time views) and one run of the first seed with
``config.model.uncertainty = "motor_variance"``. Evaluated on the test split: the ensemble (mean motor,
members' spread), ``--tta`` views of the first member, and the learned variance. Finished runs are reused.
``FILE.json`` holds, per estimator, the evaluated poses' standard medians and the ``"uncertainty"`` entry
of ``experiments.evaluation.uncertainty_metrics`` (reliability bins included), and the seconds each step took.
"""

from __future__ import annotations

import json
import os

from absl import app, flags, logging

from configs.studies import losses as study_config
from experiments.studies.uncertainty import runs as uncertainty_runs

_SCENE = flags.DEFINE_enum("scene", "courtyard", sorted(study_config.SCENES), "Synthetic scene.")
_WORKDIR = flags.DEFINE_string("workdir", None, "Directory for the runs and their evaluations.")
_OUT = flags.DEFINE_string("out", None, "Summary JSON to write.")
_STEPS = flags.DEFINE_integer("steps", 1000, "Training steps of every run.")
_SEEDS = flags.DEFINE_list("seeds", ["0", "1", "2"], "Seeds of the ensemble's members.")
_TTA = flags.DEFINE_integer("tta", 5, "Test-time views of the first member.")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments {argv[1:]}")
    summary = uncertainty_runs.measure(_SCENE.value, os.path.abspath(_WORKDIR.value), _STEPS.value, [int(s) for s in _SEEDS.value],
                      _TTA.value)
    os.makedirs(os.path.dirname(os.path.abspath(_OUT.value)), exist_ok=True)
    with open(_OUT.value, "w") as f:
        json.dump(summary, f, indent=2)
    for name, entry in summary["estimators"].items():
        u = entry["uncertainty"]
        logging.info("%s: median %.2f m; Spearman %.2f (position) %.2f (rotation); most confident half %.2f m",
                     name, entry["median_position_m"], u["spearman_position"], u["spearman_rotation"],
                     u["rejection_position_m"]["50"])
    print(f"-> {_OUT.value}")


if __name__ == "__main__":
    flags.mark_flags_as_required(["workdir", "out"])
    app.run(main)
