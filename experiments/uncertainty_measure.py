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
of ``experiments.uncertainty_eval`` (reliability bins included), and the seconds each step took.
"""

from __future__ import annotations

import json
import os
import time

from absl import app, flags, logging

from configs.studies import losses as study_config
from experiments import evaluation, study_lib, train_lib

_SCENE = flags.DEFINE_enum("scene", "courtyard", sorted(study_config.SCENES), "Synthetic scene.")
_WORKDIR = flags.DEFINE_string("workdir", None, "Directory for the runs and their evaluations.")
_OUT = flags.DEFINE_string("out", None, "Summary JSON to write.")
_STEPS = flags.DEFINE_integer("steps", 1000, "Training steps of every run.")
_SEEDS = flags.DEFINE_list("seeds", ["0", "1", "2"], "Seeds of the ensemble's members.")
_TTA = flags.DEFINE_integer("tta", 5, "Test-time views of the first member.")
_LEARNING_RATE = 3e-3  # the study's selected motor trial on the courtyard (docs/study/runs)
_LAM_FACTOR = 0.1  # ditto: lam = a tenth of the lambda_analysis rule's


def run_config(scene: str, seed: int, steps: int, learned: bool, workdir: str):
    """The config of one run (module docstring)."""
    study = study_config.get_config()
    study.base = study_config.base(steps)
    study.methods.motor_mse.steps = steps
    runner = study_lib.Study(study, os.path.join(workdir, "study"), os.path.join(workdir, "lams"))
    config = study_lib.run_config(study, scene, "motor_mse", {"optimizer.learning_rate": _LEARNING_RATE,
                                                               "lam_factor": _LAM_FACTOR}, seed,
                                  runner.scene_lam(scene))
    config.model.uncertainty = "motor_variance" if learned else "none"
    config.eval_every_epochs = 0  # no validation curve: these runs measure the uncertainty, not the loss
    return config


def _train(config, workdir: str, seconds: dict, name: str) -> str:
    if not os.path.exists(os.path.join(workdir, "results.json")):
        t0 = time.perf_counter()
        train_lib.train_and_evaluate(config, workdir)
        seconds[name] = time.perf_counter() - t0
    return workdir


def _summary(results: dict, estimator: str) -> dict:
    return {"median_position_m": results["standard"]["median_position_m"],
            "median_rotation_deg": results["standard"]["median_rotation_deg"],
            "mean_pose_median_position_m": results["mean_pose_baseline"]["median_position_m"],
            "uncertainty": results["uncertainty"][estimator]}


def measure(scene: str, workdir: str, steps: int, seeds: list[int], tta: int) -> dict:
    """Trains what is missing, evaluates the three estimators; returns the summary (module docstring)."""
    seconds: dict[str, float] = {}
    members = [_train(run_config(scene, s, steps, False, workdir), os.path.join(workdir, f"seed_{s}"), seconds,
                      f"train_seed_{s}") for s in seeds]
    learned = _train(run_config(scene, seeds[0], steps, True, workdir), os.path.join(workdir, "learned"), seconds,
                     "train_learned")
    out = {"scene": scene, "steps": steps, "seeds": seeds, "tta": tta, "estimators": {}}
    for name, target, kwargs in (("ensemble", members, {}), ("tta", members[0], {"tta": tta}),
                                 ("learned", learned, {})):
        t0 = time.perf_counter()
        results = evaluation.evaluate(target, output_dir=os.path.join(workdir, f"eval_{name}"), **kwargs)
        seconds[f"eval_{name}"] = time.perf_counter() - t0
        out["estimators"][name] = _summary(results, name)
    out["seconds"] = seconds
    return out


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments {argv[1:]}")
    summary = measure(_SCENE.value, os.path.abspath(_WORKDIR.value), _STEPS.value, [int(s) for s in _SEEDS.value],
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
