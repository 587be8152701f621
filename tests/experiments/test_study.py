"""``experiments.study_lib``: a two-run study of tiny configs (a kill resumes without redoing the finished
run), the aggregate tables from hand-made ``results.json`` files, the significance rule, the selection on
validation, and the study config's structure."""

from __future__ import annotations

import json
import os

import ml_collections
import numpy as np
import pytest

from conftest import make_config
from configs.studies import losses as losses_study
from experiments import study_lib, train_lib


def _entry(method, config, seeds=(0,), **extra):
    return ml_collections.ConfigDict(dict(scene="tiny", method=method, config=config, seeds=seeds,
                                          lam_factor=1.0, init_from=extra.get("init_from", ""),
                                          select_from=extra.get("select_from", ()),
                                          select_field=extra.get("select_field", ""),
                                          retrieval=extra.get("retrieval", ())))


def _study(runs: dict) -> ml_collections.ConfigDict:
    return ml_collections.ConfigDict(dict(reference="motor_mse", runs=runs, order=tuple(runs)))


def test_a_killed_study_resumes_and_skips_the_finished_run(tiny_env, tmp_path, monkeypatch):
    """Two tiny configs; training and evaluation are stand-ins that write what the real ones write (the
    real ones are covered by tests/experiments/test_training.py), lambda_analysis is the real one."""
    from experiments import evaluation

    study = _study({"first": _entry("motor_mse", make_config(tiny_env), retrieval=(1,)),
                    "second": _entry("fine-tuned", make_config(tiny_env, loss="motor_mse_sign_invariant"),
                                     init_from="first")})
    trained = []

    def train(config, workdir):
        trained.append(config)
        if os.path.basename(os.path.dirname(workdir)) == "second" and len(trained) == 2:
            raise KeyboardInterrupt  # the study is killed while training its second run
        os.makedirs(workdir)

    def evaluate(workdir, split="test", retrieval=()):
        reference = {"standard": {"median_position_m": 1.0, "median_rotation_deg": 2.0}}
        _write_results(workdir, (1.0, 2.0))
        results = json.load(open(os.path.join(workdir, "results.json")))
        results.update({"retrieval": {"k1": reference}, "nearest_training_pose_oracle": reference} if retrieval else {})
        json.dump(results, open(os.path.join(workdir, "results.json"), "w"))
        os.remove(os.path.join(workdir, study_lib.DONE_FILE))  # the runner writes it, not the evaluation

    monkeypatch.setattr(train_lib, "train_and_evaluate", train)
    monkeypatch.setattr(evaluation, "evaluate", evaluate)
    with pytest.raises(KeyboardInterrupt):
        study_lib.run_study(study, str(tmp_path))
    assert [os.path.exists(tmp_path / n / "seed_0" / study_lib.DONE_FILE) for n in ("first", "second")] == [True, False]
    trained.clear()
    out = study_lib.run_study(study, str(tmp_path))
    assert len(trained) == 1 and trained[0].init_from_workdir == str(tmp_path / "first" / "seed_0")  # only the second
    lam = json.load(open(tmp_path / "lambda" / "tiny" / "lambda_analysis.json"))["recommendation"]["lam"]
    assert trained[0].lam == lam and trained[0].seed == 0
    methods = [r["method"] for r in out["rows"]]
    assert methods == ["motor_mse", "retrieval, k=1 (motor_mse features)", "nearest training pose (oracle)",
                       "mean pose", "fine-tuned"]
    assert [r["name"] for r in out["runs"]] == ["first", "second"]
    assert os.path.exists(tmp_path / "study.md") and os.path.exists(tmp_path / "study_tiny.png")


def _write_results(directory, standard, paper=(1.0, 1.0), validation=None):
    os.makedirs(directory, exist_ok=True)
    block = lambda p, r: {"median_position_m": p, "median_rotation_deg": r}  # noqa: E731
    results = {"standard": block(*standard), "paper": block(*paper), "mean_pose_baseline": block(10.0, 90.0)}
    json.dump(results, open(os.path.join(directory, "results.json"), "w"))
    json.dump({"total_seconds": 1.0}, open(os.path.join(directory, study_lib.DONE_FILE), "w"))
    with open(os.path.join(directory, "predictions.csv"), "w") as f:  # the per-frame errors the CDFs read
        f.write("image_path,position_error_m,rotation_error_deg\n" + "".join(
            f"f{k},{standard[0] * (0.5 + k / 4)},{standard[1] * (0.5 + k / 4)}\n" for k in range(5)))
    if validation:
        os.makedirs(os.path.join(directory, "eval_validation"))
        json.dump({"standard": block(*validation), "mean_pose_baseline": block(10.0, 90.0)},
                  open(os.path.join(directory, "eval_validation", "results.json"), "w"))


def test_the_aggregate_table_holds_the_per_seed_numbers_and_calls_only_clear_differences(tmp_path):
    study = _study({"motor": _entry("motor_mse", {}, seeds=(0, 1, 2)),
                    "clear": _entry("clearly worse", {}, seeds=(0, 1, 2)),
                    "noisy": _entry("noisy", {}, seeds=(0, 1, 2))})
    motor = [(1.0, 5.0), (1.2, 5.5), (1.1, 4.5)]
    clear = [(2.0, 5.2), (2.3, 5.1), (2.1, 4.4)]  # position: every seed +0.9..1.1; rotation: signs differ
    noisy = [(1.5, 5.0), (0.9, 5.5), (1.3, 4.5)]  # +0.5, -0.3, +0.2: within the spread
    for name, values in (("motor", motor), ("clear", clear), ("noisy", noisy)):
        for seed, v in enumerate(values):
            _write_results(tmp_path / name / f"seed_{seed}", v, paper=(v[0] / 2, v[1] / 2))
    out = study_lib.collect(study, str(tmp_path))
    rows = {r["method"]: r for r in out["rows"]}
    np.testing.assert_allclose(rows["motor_mse"]["standard.median_position_m"]["mean"], 1.1)
    np.testing.assert_allclose(rows["motor_mse"]["standard.median_position_m"]["std"], 0.1)
    np.testing.assert_allclose(rows["clearly worse"]["paper.median_rotation_deg"]["values"], [2.6, 2.55, 2.2])
    verdicts = {(c["method"], c["metric"]): c for c in out["comparisons"]}
    position = verdicts[("clearly worse", "standard.median_position_m")]
    np.testing.assert_allclose(position["differences"], [1.0, 1.1, 1.0])
    assert position["verdict"] == "motor_mse better"
    assert verdicts[("clearly worse", "standard.median_rotation_deg")]["verdict"] == "within the seed spread"
    assert verdicts[("noisy", "standard.median_position_m")]["verdict"] == "within the seed spread"
    table = open(tmp_path / "study.md").read()
    assert "| motor_mse | 3 | 1.10 ± 0.10 | 5.00 ± 0.50 | 0.55 ± 0.05 | 2.50 ± 0.25 |" in table
    assert json.load(open(tmp_path / "study.json"))["rows"][0]["method"] == "motor_mse"
    assert out["plots"] == [str(tmp_path / "study_tiny.png"), str(tmp_path / "study_cdf_tiny.png")]


def test_the_selection_uses_the_validation_split_never_the_test_split(tmp_path):
    configs = {b: ml_collections.ConfigDict({"beta": b}) for b in (100.0, 300.0)}
    study = _study({"b100": _entry("c", configs[100.0]), "b300": _entry("c", configs[300.0]),
                    "chosen": _entry("posenet_beta", {}, select_from=("b100", "b300"), select_field="beta")})
    # b100 is better on test, b300 on validation: the validation decides.
    _write_results(tmp_path / "b100" / "seed_0", (1.0, 1.0), validation=(3.0, 9.0))
    _write_results(tmp_path / "b300" / "seed_0", (5.0, 5.0), validation=(2.0, 9.0))
    choice = study_lib.select(study, "chosen", str(tmp_path))
    assert (choice["candidate"], choice["value"]) == ("b300", 300.0)
    np.testing.assert_allclose(choice["scores"]["b100"], 3.0 / 10.0 + 9.0 / 90.0)


def test_the_order_must_put_what_an_entry_needs_before_it():
    study = _study({"tune": _entry("x", {}, init_from="base"), "base": _entry("motor_mse", {})})
    with pytest.raises(ValueError, match="'tune' needs 'base' to run before it"):
        study_lib.order(study)


def test_the_loss_study_compares_every_method_on_both_scenes_with_three_seeds_and_one_budget():
    study = losses_study.get_config()
    names = study_lib.order(study)
    entries = [study.runs[n] for n in names]
    assert {e.scene for e in entries} == {"courtyard", "room"}
    main = {(e.scene, e.config.loss) for e in entries if len(e.seeds) == 3}
    assert main == {(s, loss) for s in ("courtyard", "room") for loss in
                    ("motor_mse", "motor_mse_sign_invariant", "posenet_beta", "homoscedastic", "reprojection")}
    trained = [e.config for e in entries if e.config.loss != "reprojection"]
    budget = {(c.num_train_steps, c.batch_size, c.image_size, c.model.width, c.optimizer.learning_rate) for c in trained}
    assert len(budget) == 1  # same network, input, steps and schedule for every method
    assert all(study.runs[n].init_from for n in names if study.runs[n].config.loss == "reprojection")
    assert all(study.runs[n].select_field == "beta" for n in names if study.runs[n].method == "posenet_beta")


@pytest.mark.slow
@pytest.mark.xdist_group("tiny_scene")
def test_retrieval_of_the_training_frames_finds_each_frame_itself(uninterrupted, tmp_path):
    from experiments import evaluation

    results = evaluation.evaluate(uninterrupted, split="train", output_dir=str(tmp_path), retrieval=(1, 3))
    itself = results["retrieval"]["k1"]
    # each training frame's nearest neighbour in feature space is the frame itself: zero error
    assert itself["standard"]["median_position_m"] < 1e-4 and itself["standard"]["median_rotation_deg"] < 0.1
    assert results["retrieval"]["k3"]["standard"]["num_frames"] == results["standard"]["num_frames"]
    oracle = results["nearest_training_pose_oracle"]["standard"]
    assert oracle["median_position_m"] < 1e-4  # the oracle on training frames: the frame itself
