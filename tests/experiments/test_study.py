"""The loss study: the runner (selection on validation only, resume from results, fine-tune starts), the
report (summary, convergence), the statistics against direct computations, and the study config's rules
(one network, equal tuning, validation walks)."""

from __future__ import annotations

import itertools
import json
import os

import ml_collections
import numpy as np
import pytest

from configs.studies import losses as losses_study
from experiments import rundir, study_lib, study_report, study_stats

# --- statistics ----------------------------------------------------------------------------------------


def test_the_bootstrap_matches_the_exact_distribution_of_resampled_seeds_and_frames():
    """Two seeds, three frames: every resampling (seeds, then frames within each drawn seed) is equally
    likely, so the bootstrap's percentiles and sign shares are those of the enumerated distribution."""
    a = np.array([[1.0, 2.0, 4.0], [2.0, 3.0, 7.0]])
    b = np.array([[1.5, 1.0, 3.0], [1.0, 2.5, 5.0]])
    outcomes = []
    for seeds in itertools.product(range(2), repeat=2):
        for frames in itertools.product(itertools.product(range(3), repeat=3), repeat=2):
            da = [np.median(a[s, list(f)]) for s, f in zip(seeds, frames)]
            db = [np.median(b[s, list(f)]) for s, f in zip(seeds, frames)]
            outcomes.append(np.mean(da) - np.mean(db))
    outcomes = np.array(outcomes)
    replicates = study_stats.bootstrap_differences(a, b, samples=40_000, seed=1)
    for q in (2.5, 25, 50, 75, 97.5):
        assert abs(np.percentile(replicates, q) - np.percentile(outcomes, q)) <= 0.26  # the medians' grid is 0.5
    np.testing.assert_allclose(np.mean(replicates <= 0), np.mean(outcomes <= 0), atol=0.01)
    result = study_stats.paired_bootstrap(a, b, samples=40_000, seed=1)
    assert result["difference"] == pytest.approx((2.0 + 3.0) / 2 - (1.5 + 2.5) / 2)
    expected_p = min(1.0, 2 * min(np.mean(outcomes <= 0), np.mean(outcomes >= 0)))
    assert result["p_value"] == pytest.approx(expected_p, abs=0.02)


def test_a_clear_paired_difference_is_significant_and_a_null_one_is_not():
    rng = np.random.default_rng(0)
    base = rng.gamma(2.0, 1.0, size=(3, 200))
    worse = base * 1.5 + 0.5
    clear = study_stats.paired_bootstrap(worse, base, samples=2000)
    assert clear["p_value"] < 0.01 and clear["ci95"][0] > 0
    same = study_stats.paired_bootstrap(base, base.copy(), samples=2000)
    assert same["difference"] == 0 and same["p_value"] == 1.0 and same["ci95"] == [0.0, 0.0]


def test_holm_on_hand_made_p_values():
    # sorted 0.005, 0.01, 0.03, 0.04 -> 4x, 3x, 2x, 1x = 0.02, 0.03, 0.06, 0.04 -> running max 0.06
    adjusted, significant = study_stats.holm([0.01, 0.04, 0.03, 0.005])
    np.testing.assert_allclose(adjusted, [0.03, 0.06, 0.06, 0.02])
    assert list(significant) == [True, False, False, True]
    np.testing.assert_allclose(study_stats.holm([0.5, 0.9])[0], [1.0, 1.0])  # capped at 1
    with pytest.raises(ValueError, match="p-values"):
        study_stats.holm([0.1, 1.5])


def test_paired_errors_must_have_one_shape_and_be_finite():
    with pytest.raises(ValueError, match="one shape"):
        study_stats.paired_bootstrap(np.ones((3, 4)), np.ones((2, 4)))
    with pytest.raises(ValueError, match="non-finite"):
        study_stats.paired_bootstrap(np.array([[1.0, np.nan]]), np.ones((1, 2)))


# --- the study config ----------------------------------------------------------------------------------


def _all_configs(study, lam=10.0, beta=20.0):
    """Every trial and final run config of the study on every scene (fine-tune starts left empty)."""
    out = []
    for scene, method in itertools.product(study.scenes, study.order):
        for settings in study_lib.trials(study, method):
            out.append((scene, method, study_lib.run_config(study, scene, method, settings, study.tuning_seed, lam,
                                                            scene_beta=beta)))
        for seed in study.seeds:
            out.append((scene, method, study_lib.run_config(study, scene, method, {}, seed, lam, scene_beta=beta,
                                                            final=True)))
    return out


def test_the_balanced_beta_equals_the_mean_poses_position_over_its_quaternion_distance():
    radius, angle = 3.0, np.deg2rad(40.0)
    position = np.array([[radius, 0, 0], [-radius, 0, 0], [0, radius, 0], [0, -radius, 0]]) + [5.0, -2.0, 1.0]
    half = angle / 2
    orientation = np.array([[np.cos(half), 0, 0, s * np.sin(half)] for s in (1, -1, 1, -1)])
    orientation[1] *= -1  # the sign of a quaternion does not matter
    out = study_lib.balanced_beta(position, orientation)
    assert out["median_position"] == pytest.approx(radius)
    assert out["median_quaternion_distance"] == pytest.approx(2 * np.sin(angle / 4))  # |q - 1| for a turn
    assert out["beta"] == pytest.approx(radius / (2 * np.sin(angle / 4)))
    with pytest.raises(ValueError, match="do not vary"):
        study_lib.balanced_beta(np.zeros((3, 3)), orientation[:3])


def test_beta_factor_multiplies_the_scenes_balanced_beta_and_needs_it():
    study = losses_study.get_config()
    config = study_lib.run_config(study, "courtyard", "posenet_beta", {"beta_factor": 10.0}, 0, 100.0, scene_beta=12.5)
    assert config.beta == pytest.approx(125.0) and config.lam == 100.0 and config.loss == "posenet_beta"
    with pytest.raises(ValueError, match="balanced beta"):
        study_lib.run_config(study, "courtyard", "posenet_beta", {"beta_factor": 1.0}, 0, 100.0)


def test_the_scene_beta_is_read_from_the_results_and_only_for_a_beta_factor_grid(tmp_path):
    study = losses_study.get_config()
    os.makedirs(tmp_path / "courtyard")
    json.dump({"beta": 7.5}, open(tmp_path / "courtyard" / study_lib.BETA_FILE, "w"))
    runner = study_lib.Study(study, tmp_path / "work", tmp_path)
    assert runner.scene_beta("courtyard", "posenet_beta") == 7.5
    assert runner.scene_beta("courtyard", "motor_mse") is None  # no dataset is read for other methods


def test_a_finished_run_with_other_trial_settings_is_refused():
    study = losses_study.get_config()
    config = study_lib.run_config(study, "courtyard", "posenet_beta", {"beta_factor": 1.0}, 0, 100.0, scene_beta=12.5)
    record = {"steps": config.num_train_steps, "decay_steps": config.optimizer.decay_steps,
              "floor_rate": config.optimizer.floor_rate, "lam": 100.0, "settings": {"beta": 250.0}}
    with pytest.raises(ValueError, match="made with .*'beta': 250.0"):
        study_lib.check_record(record, config, "where", {"beta_factor": 1.0})
    record["settings"] = {"beta_factor": 1}
    study_lib.check_record(record, config, "where", {"beta_factor": 1.0})  # 1 and 1.0 are the same setting
    record["beta"] = 250.0
    with pytest.raises(ValueError, match="'beta': 250.0"):
        study_lib.check_record(record, config, "where", {"beta_factor": 1.0})


@pytest.mark.parametrize("variant", ["", "kings"])
def test_every_run_of_the_study_is_the_same_network_but_for_its_output_count(variant):
    study = losses_study.get_config(variant)
    configs = _all_configs(study)
    models = {json.dumps({k: v for k, v in c.model.to_dict().items() if k != "outputs"}, sort_keys=True)
              for _, _, c in configs}
    assert len(models) == 1
    outputs = {(c.loss, c.model.outputs) for _, _, c in configs}
    assert outputs == {("motor_mse", "motor"), ("posenet_beta", "pose"), ("homoscedastic", "pose"),
                       ("reprojection", "pose")}
    same = {(c.image_size, c.batch_size, c.preprocessing, c.optimizer.ema_decay, c.optimizer.decay_rate)
            for _, _, c in configs}
    assert len(same) == 1  # one input, batch and schedule shape for all
    # every trial from scratch has one budget, every final run from scratch its scene's final budget
    scratch = {(scene, c.seed == study.tuning_seed, c.num_train_steps, c.optimizer.decay_steps)
               for scene, m, c in configs if not study.methods[m].init_from}
    steps = int(study.base.num_train_steps)
    assert scratch == {(scene, trial, n, round(study.decay_fraction * n))
                       for scene in study.scenes for trial, n in
                       ((True, steps), (False, int(study.scenes[scene].final_steps) or steps))}
    from experiments import config_check

    for _, _, config in configs:
        config_check.validate(config)


def test_every_method_gets_the_same_number_of_trials_and_the_same_learning_rates():
    study = losses_study.get_config()
    counts = {m: len(study_lib.trials(study, m)) for m in study.order}
    assert set(counts.values()) == {4}
    scratch = [m for m in study.order if not study.methods[m].init_from]
    grids = {m: sorted({t["optimizer.learning_rate"] for t in study_lib.trials(study, m)}) for m in scratch}
    assert len({tuple(v) for v in grids.values()}) == 1
    lam = study_lib.trials(study, "motor_mse")
    assert {t["lam_factor"] for t in lam} == {1.0, 0.1}  # the rule's lam and 10x below it
    assert {t["beta_factor"] for t in study_lib.trials(study, "posenet_beta")} == {1.0, 10.0}  # balanced, 10x
    assert study.tuning_seed not in study.seeds and len(study.seeds) >= 3
    finetune = [m for m in study.order if study.methods[m].init_from]
    assert finetune == ["reprojection"] and study.methods.reprojection.init_from == "homoscedastic"


@pytest.mark.parametrize("scene", ["courtyard", "room"])
def test_the_validation_walks_are_inner_lanes_held_out_one_way_and_about_a_tenth(scene):
    """The rule of configs/studies/losses.py on the scenes' own walks (poses only, no rendering)."""
    from datasets.synthetic_scene import synthetic_scene_dataset_builder as ssb
    from datasets.synthetic_scene import trajectories

    study = losses_study.get_config()
    config = {"courtyard": ssb.COURTYARD, "room": ssb.ROOM}[scene]
    walks = trajectories.make_sequences(config.trajectory)["train"]
    lanes = config.trajectory.train_lanes
    held = set(study.scenes[scene].validation_sequences)
    frames = {w.name: len(w.positions) for w in walks}
    share = sum(frames[n] for n in held) / sum(frames.values())
    assert 0.09 <= share <= 0.15, share
    for name in held:
        index = int(name.split("_")[1])
        lane = lanes[index % len(lanes)]
        assert 0.0 < lane < 1.0  # neither the innermost nor the outermost lane
        reverse = f"train_{(index + len(lanes)) % (2 * len(lanes)):02d}"
        assert reverse not in held  # its other direction stays in training


# --- the runner ----------------------------------------------------------------------------------------


def _tiny_study(tmp_path) -> ml_collections.ConfigDict:
    from configs import default

    base = default.get_config()
    base.dataset = "tiny"
    study = ml_collections.ConfigDict()
    study.scenes = {"tiny": dict(dataset="tiny", depths=(1.0,), validation_sequences=(), validation_rule="last")}
    study.base = base
    study.methods = {
        "motor_mse": dict(loss="motor_mse", outputs="motor", grid=dict(field="lam_factor", choices=(1.0, 0.1)),
                          learning_rates=(1e-3, 3e-3), init_from="", steps=5),
        "reprojection": dict(loss="reprojection", outputs="pose",
                             grid=dict(field="optimizer.learning_rate", choices=(1e-5, 1e-4)),
                             learning_rates=(), init_from="motor_mse", steps=2),
    }
    study.order = ("motor_mse", "reprojection")
    study.reference = "motor_mse"
    study.tuning_seed = 7
    study.seeds = (0, 1)
    study.retrieval_k = (1,)
    study.statistics = dict(bootstrap_samples=200, bootstrap_seed=0, alpha=0.05)
    os.makedirs(tmp_path / "results" / "tiny", exist_ok=True)
    json.dump({"lam": 10.0}, open(tmp_path / "results" / "tiny" / study_lib.LAMBDA_FILE, "w"))
    return study


# Validation scores of the tiny study's trials (position median; the mean pose is 10 m, 90 deg): motor
# trial 2 (lr 3e-3, lam x1) and reprojection trial 1 are best on validation; on test they are the worst.
MOTOR_KEYS = ["lr0.001_lam_x1", "lr0.001_lam_x0.1", "lr0.003_lam_x1", "lr0.003_lam_x0.1"]  # grid order
FINE_TUNE_KEYS = ["lr1e-05_from_lr0.003_lam_x1", "lr0.0001_from_lr0.003_lam_x1"]
VALIDATION = {("motor_mse", MOTOR_KEYS[0]): 4.0, ("motor_mse", MOTOR_KEYS[1]): 3.0, ("motor_mse", MOTOR_KEYS[2]): 1.0,
              ("motor_mse", MOTOR_KEYS[3]): 2.0, ("reprojection", FINE_TUNE_KEYS[0]): 2.0,
              ("reprojection", FINE_TUNE_KEYS[1]): 0.5}
MOTOR_FINAL = f"final_{MOTOR_KEYS[2]}"
FINE_TUNE_FINAL = f"final_{FINE_TUNE_KEYS[1]}"


def _run_of(workdir: str) -> tuple[str, str]:
    """``(method, run name)`` of a study run directory (``.../<method>/trial_<key>`` or
    ``.../<method>/final_<key>/seed_<k>``)."""
    parts = str(workdir).split(os.sep)
    if parts[-1].startswith("seed_"):
        return parts[-3], os.path.join(parts[-2], parts[-1])
    return parts[-2], parts[-1]


def _write_predictions(directory, errors, walks=("w0", "w0", "w1", "w1")):
    os.makedirs(directory, exist_ok=True)
    with open(os.path.join(directory, "predictions.csv"), "w") as f:
        f.write("image_path,gt_x,position_error_m,rotation_error_deg,paper_position_error_m,"
                "retrieval_k1_position_error_m,retrieval_k1_rotation_error_deg\n")
        f.write("".join(f"{w}/f{k},0,{e},{e},{e},{e / 2},{e}\n" for k, (w, e) in enumerate(zip(walks, errors))))


class FakeRuns:
    """Stand-ins for training and evaluation that write what the real ones write (those are covered by
    tests/experiments/test_training.py); ``test_value`` is what every test evaluation reports."""

    def __init__(self, monkeypatch, test_value=5.0, kill_at=None):
        from experiments import evaluation, train_lib

        self.trained, self.evaluated, self.test_value, self.kill_at = [], [], test_value, kill_at
        monkeypatch.setattr(train_lib, "train_and_evaluate", self.train)
        monkeypatch.setattr(evaluation, "evaluate", self.evaluate)

    def train(self, config, workdir):
        if self.kill_at is not None and len(self.trained) == self.kill_at:
            raise KeyboardInterrupt  # the study is killed while training
        self.trained.append((workdir, config))
        os.makedirs(os.path.join(workdir, "checkpoints"), exist_ok=True)
        for step in (2, 4, 6, 8):
            rundir.append_validation(workdir, {"step": step, "epoch": 1, "loss": 1.0,
                                               "median_position_m": 1.0 + 4.0 / step, "median_rotation_deg": 3.0})

    def evaluate(self, workdir, split="test", retrieval=()):
        from experiments import evaluation

        self.evaluated.append((workdir, split))
        method, name = _run_of(workdir)
        if split == "validation":
            position = VALIDATION[(method, name[len("trial_"):])] if name.startswith("trial_") else 1.0
        else:
            position = self.test_value
        block = {"median_position_m": position, "median_rotation_deg": 5.0}
        results = {"split": split, "num_test_frames": 4, "standard": block,
                   "mean_pose_baseline": {"median_position_m": 10.0, "median_rotation_deg": 90.0}}
        errors = [position * (0.5 + k / 4) for k in range(4)]
        _write_predictions(evaluation.default_output_dir(workdir, split), errors)
        if split == "test":
            results["retrieval"] = {"k1": {"standard": block}}
            results["nearest_training_pose_oracle"] = {"standard": block}
        return results


@pytest.mark.slow
def test_the_selection_reads_validation_only_and_never_evaluates_a_trial_on_test(tmp_path, monkeypatch):
    runs = {}
    for test_value in (5.0, -1e9):  # absurd test results change nothing
        study = _tiny_study(tmp_path / str(test_value))
        fake = FakeRuns(monkeypatch, test_value=test_value)
        study_lib.Study(study, tmp_path / str(test_value) / "work", tmp_path / str(test_value) / "results").run_scene("tiny")
        runs[test_value] = fake
        chosen = study_lib.Study(study, "unused", tmp_path / str(test_value) / "results")
        assert chosen.selected("tiny", "motor_mse") == (2, {"optimizer.learning_rate": 3e-3, "lam_factor": 1.0})
        assert chosen.selected("tiny", "reprojection") == (1, {"optimizer.learning_rate": 1e-4})
        trials_on_test = [w for w, split in fake.evaluated if split == "test" and "trial_" in w]
        assert trials_on_test == []
    finals = [(w, c) for w, c in runs[5.0].trained if "seed_" in w]
    assert [(c.lam, c.optimizer.learning_rate, c.seed) for w, c in finals if "motor_mse" in w] == [(10.0, 3e-3, 0),
                                                                                                  (10.0, 3e-3, 1)]
    # the reprojection trials fine-tune the selected motor trial, its final runs the motor run of their seed
    starts = [(_run_of(w)[1], _run_of(c.init_from_workdir)[1]) for w, c in runs[5.0].trained if "reprojection" in w]
    motor_trial = f"trial_{MOTOR_KEYS[2]}"
    assert starts == [(f"trial_{FINE_TUNE_KEYS[0]}", motor_trial), (f"trial_{FINE_TUNE_KEYS[1]}", motor_trial),
                      (os.path.join(FINE_TUNE_FINAL, "seed_0"), os.path.join(MOTOR_FINAL, "seed_0")),
                      (os.path.join(FINE_TUNE_FINAL, "seed_1"), os.path.join(MOTOR_FINAL, "seed_1"))]


@pytest.mark.slow
def test_a_killed_study_resumes_from_its_results_even_on_a_fresh_machine(tmp_path, monkeypatch):
    study = _tiny_study(tmp_path)
    fake = FakeRuns(monkeypatch, kill_at=5)  # killed in the second motor_mse final run
    with pytest.raises(KeyboardInterrupt):
        study_lib.Study(study, tmp_path / "work", tmp_path / "results").run_scene("tiny")
    assert len(fake.trained) == 5
    fresh = FakeRuns(monkeypatch)  # a fresh machine: the results survive (committed), the runs do not
    study_lib.Study(study, tmp_path / "new_work", tmp_path / "results").run_scene("tiny")
    names = [os.path.relpath(w, tmp_path / "new_work") for w, _ in fresh.trained]
    # the rest of motor_mse, the selected motor trial retrained for the reprojection trials' start, and the
    # finished seed_0 retrained for its fine-tune
    motor, fine_tune = os.path.join("tiny", "motor_mse"), os.path.join("tiny", "reprojection")
    assert names == [os.path.join(motor, MOTOR_FINAL, "seed_1"), os.path.join(motor, f"trial_{MOTOR_KEYS[2]}"),
                     os.path.join(fine_tune, f"trial_{FINE_TUNE_KEYS[0]}"),
                     os.path.join(fine_tune, f"trial_{FINE_TUNE_KEYS[1]}"),
                     os.path.join(motor, MOTOR_FINAL, "seed_0"), os.path.join(fine_tune, FINE_TUNE_FINAL, "seed_0"),
                     os.path.join(fine_tune, FINE_TUNE_FINAL, "seed_1")]
    seed_1 = os.path.join(FINE_TUNE_FINAL, "seed_1")
    record = study_lib.read_record(str(tmp_path / "results"), "tiny", "reprojection", seed_1)
    assert record["init_from"] == os.path.join(motor, MOTOR_FINAL, "seed_1") and record["steps"] == 2
    out = tmp_path / "results" / "tiny" / "reprojection" / seed_1
    for name in (study_lib.ERRORS_FILE, study_lib.VALIDATION_ERRORS_FILE):
        with open(out / name) as f:
            assert f.readline().strip() == ("image_path,position_error_m,rotation_error_deg,"
                                            "retrieval_k1_position_error_m,retrieval_k1_rotation_error_deg")


@pytest.mark.slow
def test_a_finished_run_made_with_another_budget_is_refused_not_mixed_in(tmp_path, monkeypatch):
    study = _tiny_study(tmp_path)
    FakeRuns(monkeypatch)
    study_lib.Study(study, tmp_path / "work", tmp_path / "results").run_scene("tiny")
    study.methods.motor_mse.steps = 6  # the budget changed after the runs
    with pytest.raises(ValueError, match=rf"motor_mse/trial_{MOTOR_KEYS[0]}/study_run.json was made with .*'steps': 5"):
        study_lib.Study(study, tmp_path / "work", tmp_path / "results").run_scene("tiny")


@pytest.mark.slow
def test_final_runs_train_the_scenes_final_budget_and_a_fine_tune_records_its_starts(tmp_path, monkeypatch):
    study = _tiny_study(tmp_path)
    study.scenes.tiny.final_steps = 8
    fake = FakeRuns(monkeypatch)
    study_lib.Study(study, tmp_path / "work", tmp_path / "results").run_scene("tiny")
    budgets = {os.path.relpath(w, tmp_path / "work"): c.num_train_steps for w, c in fake.trained}
    assert budgets[os.path.join("tiny", "motor_mse", f"trial_{MOTOR_KEYS[0]}")] == 5
    assert budgets[os.path.join("tiny", "motor_mse", MOTOR_FINAL, "seed_1")] == 8  # tuned at 5 steps, final at 8
    assert budgets[os.path.join("tiny", "reprojection", FINE_TUNE_FINAL, "seed_1")] == 2  # a fine-tune: its own
    results = str(tmp_path / "results")
    trial, final = f"trial_{FINE_TUNE_KEYS[0]}", os.path.join(FINE_TUNE_FINAL, "seed_0")
    starts = {name: study_lib.read_record(results, "tiny", "reprojection", name)["start_steps"] for name in (trial, final)}
    assert starts == {trial: 5, final: 8}
    scene = study_report.summary(study, results)["scenes"]["tiny"]
    assert (scene["methods"]["motor_mse"]["steps"], scene["methods"]["motor_mse"]["trial_steps"]) == (8, 5)
    assert (scene["methods"]["reprojection"]["steps"], scene["methods"]["reprojection"]["trial_steps"]) == (10, 7)


@pytest.mark.slow
def test_a_fine_tune_recorded_from_a_start_of_another_budget_is_refused(tmp_path, monkeypatch):
    study = _tiny_study(tmp_path)
    FakeRuns(monkeypatch)
    study_lib.Study(study, tmp_path / "work", tmp_path / "results").run_scene("tiny")
    path = tmp_path / "results" / "tiny" / "reprojection" / FINE_TUNE_FINAL / "seed_0" / study_lib.RUN_FILE
    record = json.loads(path.read_text())
    del record["start_steps"]  # as written before start_steps was recorded: its start had 5 steps
    path.write_text(json.dumps(record))
    rerun = FakeRuns(monkeypatch)
    study_lib.Study(study, tmp_path / "work", tmp_path / "results").run_scene("tiny")
    assert rerun.trained == []  # read as the legacy 5-step start: accepted, nothing retrained
    config = study_lib.run_config(study, "tiny", "reprojection", record["settings"], 0, 10.0, final=True)
    with pytest.raises(ValueError, match=r"reprojection/seed_0/study_run.json was made with .*'start_steps': 5"):
        study_lib.check_record({**record, "start_steps": 5}, config, "tiny/reprojection/seed_0", record["settings"], 8)
    with pytest.raises(ValueError, match=r"was made with .*'init_from': 'tiny/motor_mse/"):
        study_lib.check_record(record, config, "tiny/reprojection/seed_0", record["settings"], 8,
                               init_from="tiny/motor_mse/final_other/seed_0")


@pytest.mark.slow
def test_the_summary_has_the_issue_keys_and_holm_over_the_scene(tmp_path, monkeypatch):
    study = _tiny_study(tmp_path)
    FakeRuns(monkeypatch)
    study_lib.Study(study, tmp_path / "work", tmp_path / "results").run_scene("tiny")
    out = study_report.summary(study, str(tmp_path / "results"))
    scene = out["scenes"]["tiny"]
    assert scene["mean_pose"] == {"median_position_m": 10.0, "median_rotation_deg": 90.0}
    motor = scene["methods"]["motor_mse"]
    for key in ("head", "steps", "selected", "trials", "seeds", "median_position_m", "median_rotation_deg",
                "curve", "converged"):
        assert key in motor
    assert motor["selected"] == {"optimizer.learning_rate": 3e-3, "lam_factor": 1.0} and motor["trials"] == 4
    assert motor["median_position_m"] == [5.0, 5.0] and motor["seeds"] == [0, 1]
    assert motor["beta"] is None  # a motor loss has no PoseNet beta
    assert motor["lam"] is not None and all(t["lam"] is not None for t in motor["trial_results"])
    reprojection = scene["methods"]["reprojection"]  # a pose head never reads lam
    assert reprojection["lam"] is None and all(t["lam"] is None for t in reprojection["trial_results"])
    assert scene["methods"]["reprojection"]["steps"] == 2 + 5  # its own and its start's
    assert set(scene["methods"]) == {"motor_mse", "reprojection", "retrieval_k1", "retrieval_k1@reprojection"}
    pairs = {(c["a"], c["b"], c["metric"]) for c in out["comparisons"]}
    assert ("motor_mse", "retrieval_k1", "position") in pairs and ("reprojection", "retrieval_k1@reprojection",
                                                                    "rotation") in pairs
    for c in out["comparisons"]:
        assert set(c) >= {"scene", "a", "b", "metric", "difference", "ci95", "holm_significant"}
    retrieval = next(c for c in out["comparisons"] if c["b"] == "retrieval_k1" and c["metric"] == "position")
    assert retrieval["difference"] == pytest.approx(np.median([5 * (0.5 + k / 4) for k in range(4)]) / 2)
    study_report.write(study, str(tmp_path / "results"), str(tmp_path / "report"))
    assert sorted(os.listdir(tmp_path / "report")) == ["curves_tiny.png", "reprojection_tiny.png", "summary.json",
                                                      "tables.md"]


@pytest.mark.slow
def test_a_partial_report_summarises_the_finished_methods_of_a_running_scene(tmp_path, monkeypatch):
    study = _tiny_study(tmp_path)
    FakeRuns(monkeypatch, kill_at=7)  # motor_mse finished (4 trials, 2 seeds), killed in the fine-tune
    with pytest.raises(KeyboardInterrupt):
        study_lib.Study(study, tmp_path / "work", tmp_path / "results").run_scene("tiny")
    results = str(tmp_path / "results")
    assert study_report.summary(study, results)["scenes"] == {}
    out = study_report.write(study, results, str(tmp_path / "report"), partial=True)
    scene = out["scenes"]["tiny"]
    assert not scene["complete"] and scene["pending_methods"] == ["reprojection"]
    assert set(scene["methods"]) == {"motor_mse", "retrieval_k1"} and out["pending_scenes"] == ["tiny"]
    assert {(c["a"], c["b"]) for c in out["comparisons"]} == {("motor_mse", "retrieval_k1")}
    assert "still running: reprojection" in out["markdown"]
    assert os.path.exists(tmp_path / "report" / "curves_tiny.png")


def test_a_curve_is_flat_when_its_last_quarter_improves_less_than_five_percent():
    def curve(values):
        return [{"step": 100 * (i + 1), "median_position_m": v} for i, v in enumerate(values)]

    assert study_report.flat(curve([5, 3, 2.0, 1.9, 1.95, 1.92, 1.91, 1.9]))["flat"]
    steep = study_report.flat(curve([5, 4, 3.5, 3.0, 2.8, 2.6, 2.4, 2.0]))
    assert not steep["flat"] and steep["improvement_last_quarter"] == pytest.approx((2.6 - 2.0) / 2.6)
    assert not study_report.flat(curve([1, 1]))["flat"]  # too short to tell
