"""The runs of ``experiments.uncertainty_measure`` (its docstring says what and why): their configs and
the measurement. :func:`run_config` is the loss study's selected courtyard motor recipe with ``steps``
steps and, for one run, the learned variance; :func:`measure` trains what is missing and evaluates the
ensemble, the test-time views and the learned variance on the test split.
"""

from __future__ import annotations

import os
import time

from configs.studies import losses as study_config
from experiments import evaluation, study_lib, train_lib

_LEARNING_RATE = 3e-3  # the study's selected motor trial on the courtyard (docs/study/runs)
_LAM_FACTOR = 0.1  # ditto: lam = a tenth of the lambda_analysis rule's


def run_config(scene: str, seed: int, steps: int, learned: bool, workdir: str):
    """The config of one run (``experiments.uncertainty_measure``'s docstring)."""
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
    """Trains what is missing in ``workdir``, evaluates the three estimators; returns the summary that
    ``experiments.uncertainty_measure`` writes."""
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
