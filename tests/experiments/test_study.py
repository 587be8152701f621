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
from experiments.core import rundir
from experiments.studies.losses import runner
from experiments.studies.losses import grid
from experiments.studies.losses import records
from experiments.studies.losses import report as study_report
from experiments.studies import statistics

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
    replicates = statistics.bootstrap_differences(a, b, samples=40_000, seed=1)
    for q in (2.5, 25, 50, 75, 97.5):
        assert abs(np.percentile(replicates, q) - np.percentile(outcomes, q)) <= 0.26  # the medians' grid is 0.5
    np.testing.assert_allclose(np.mean(replicates <= 0), np.mean(outcomes <= 0), atol=0.01)
    result = statistics.paired_bootstrap(a, b, samples=40_000, seed=1)
    assert result["difference"] == pytest.approx((2.0 + 3.0) / 2 - (1.5 + 2.5) / 2)
    expected_p = min(1.0, 2 * min(np.mean(outcomes <= 0), np.mean(outcomes >= 0)))
    assert result["p_value"] == pytest.approx(expected_p, abs=0.02)


def test_a_clear_paired_difference_is_significant_and_a_null_one_is_not():
    rng = np.random.default_rng(0)
    base = rng.gamma(2.0, 1.0, size=(3, 200))
    worse = base * 1.5 + 0.5
    clear = statistics.paired_bootstrap(worse, base, samples=2000)
    assert clear["p_value"] < 0.01 and clear["ci95"][0] > 0
    same = statistics.paired_bootstrap(base, base.copy(), samples=2000)
    assert same["difference"] == 0 and same["p_value"] == 1.0 and same["ci95"] == [0.0, 0.0]


def test_holm_on_hand_made_p_values():
    # sorted 0.005, 0.01, 0.03, 0.04 -> 4x, 3x, 2x, 1x = 0.02, 0.03, 0.06, 0.04 -> running max 0.06
    adjusted, significant = statistics.holm([0.01, 0.04, 0.03, 0.005])
    np.testing.assert_allclose(adjusted, [0.03, 0.06, 0.06, 0.02])
    assert list(significant) == [True, False, False, True]
    np.testing.assert_allclose(statistics.holm([0.5, 0.9])[0], [1.0, 1.0])  # capped at 1
    with pytest.raises(ValueError, match="p-values"):
        statistics.holm([0.1, 1.5])


def test_the_block_bootstrap_matches_the_exact_distribution_of_resampled_seeds_and_blocks():
    """Two seeds, two walks of 3 and 2 frames, blocks of 2: a walk of 3 is rebuilt from 2 blocks (starts
    0 or 1, the last cut), a walk of 2 is its one block; every outcome is enumerated."""
    a = np.array([[1.0, 5.0, 2.0, 4.0, 3.0], [2.0, 6.0, 1.0, 7.0, 2.5]])
    b = np.array([[1.5, 1.0, 3.0, 2.0, 2.0], [1.0, 2.5, 5.0, 3.0, 1.0]])
    walks = np.array(["x", "x", "x", "y", "y"])
    walk_x = [[s0, s0 + 1, s1][:3] for s0 in (0, 1) for s1 in (0, 1)]  # blocks (s0, s0+1), (s1, s1+1) cut to 3
    outcomes = []
    for seeds in itertools.product(range(2), repeat=2):
        for frames in itertools.product(walk_x, repeat=2):
            rows = [list(f) + [3, 4] for f in frames]
            da = [np.median(a[s, r]) for s, r in zip(seeds, rows)]
            db = [np.median(b[s, r]) for s, r in zip(seeds, rows)]
            outcomes.append(np.mean(da) - np.mean(db))
    outcomes = np.array(outcomes)
    replicates = statistics.block_bootstrap_differences(a, b, walks, block=2, samples=40_000, seed=3)
    assert set(np.round(replicates, 9)) <= set(np.round(outcomes, 9))  # nothing outside the enumeration
    for q in (2.5, 25, 50, 75, 97.5):
        assert abs(np.percentile(replicates, q) - np.percentile(outcomes, q)) <= 0.26
    np.testing.assert_allclose(np.mean(replicates <= 0), np.mean(outcomes <= 0), atol=0.01)
    result = statistics.paired_block_bootstrap(a, b, walks, 2, samples=40_000, seed=3)
    assert result["difference"] == pytest.approx(statistics.median_difference(a, b)) and result["block"] == 2


def test_blocks_of_identical_frames_resample_like_independent_blocks():
    """Errors constant over blocks of 5 frames: blocks of 5 resample like a frame-by-frame bootstrap of the
    blocks' values (the known structure), and resampling frames one by one understates the spread."""
    rng = np.random.default_rng(0)
    values_a, values_b = rng.gamma(2.0, 1.0, (1, 40)), rng.gamma(2.0, 1.0, (1, 40))  # one seed: frames only
    a, b = np.repeat(values_a, 5, axis=1), np.repeat(values_b, 5, axis=1)  # 200 frames, one walk
    walks = np.zeros(200, int)
    blocks = statistics.block_bootstrap_differences(a, b, walks, block=5, samples=20_000, seed=1)
    direct = statistics.bootstrap_differences(values_a, values_b, samples=20_000, seed=2)
    # the block replicate's frames start anywhere, so a block may straddle two values: close, not equal
    np.testing.assert_allclose(np.std(blocks), np.std(direct), rtol=0.15)
    frames = statistics.block_bootstrap_differences(a, b, walks, block=1, samples=20_000, seed=1)
    assert np.std(frames) < 0.7 * np.std(blocks)  # about sqrt(40 / 200) of it


def test_the_seed_level_t_test_is_the_paired_t_test_of_the_seeds_medians():
    a = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [1.0, 1.5, 2.0], [3.0, 3.0, 3.0], [2.0, 2.5, 9.0]])
    b = np.array([[1.0, 1.0, 1.0], [2.0, 3.0, 4.0], [1.0, 1.2, 1.4], [2.0, 2.5, 3.0], [2.0, 2.0, 2.0]])
    d = np.array([2.0 - 1.0, 4.0 - 3.0, 1.5 - 1.2, 3.0 - 2.5, 2.5 - 2.0])  # medians by hand
    t = d.mean() / (d.std(ddof=1) / np.sqrt(5))
    from scipy import stats

    out = statistics.seed_level_t_test(a, b)
    assert out["t"] == pytest.approx(t) and out["seeds"] == 5
    assert out["p_value"] == pytest.approx(2 * stats.t.sf(abs(t), 4))
    assert statistics.seed_level_t_test(a, a)["p_value"] == 1.0
    assert statistics.seed_level_t_test(a[:1], b[:1])["p_value"] is None


def test_the_politis_white_block_length_of_an_ar1_series_is_its_theoretical_value():
    """For AR(1) with coefficient phi the optimal circular-block length is
    ``(1.5 (2 phi / (1 - phi^2))^2)^(1/3) n^(1/3)`` (G / g = 2 phi / (1 - phi^2)); white noise needs none."""
    rng = np.random.default_rng(0)
    n, phi = 20_000, 0.5
    x = np.zeros(n)
    noise = rng.normal(size=n)
    for t in range(1, n):
        x[t] = phi * x[t - 1] + noise[t]
    expected = (1.5 * (2 * phi / (1 - phi ** 2)) ** 2) ** (1 / 3) * n ** (1 / 3)
    assert statistics.politis_white_block(x)["block"] == pytest.approx(expected, rel=0.2)
    assert statistics.politis_white_block(rng.normal(size=500))["block"] < 3
    out = statistics.block_length([rng.normal(size=500), x[:400]])
    assert out["block"] == int(np.ceil(max(out["estimates"]))) and len(out["estimates"]) == 2
    with pytest.raises(ValueError, match="too few"):
        statistics.politis_white_block(np.ones(5))


def test_the_walks_of_an_errors_file_are_its_image_folders_in_frame_order(tmp_path):
    path = tmp_path / "errors.csv"
    path.write_text("image_path,position_error_m,rotation_error_deg\n"
                    "b/f002,3,30\na/f001,2,20\nb/f001,1,10\na/f000,4,40\n")
    series = records.walk_series(str(path))
    np.testing.assert_array_equal(series[0], [1, 3])  # walk b (first seen), position, frames in order
    np.testing.assert_array_equal(series[1], [10, 30])
    np.testing.assert_array_equal(series[2], [4, 2])  # walk a
    assert records.walk_of("seq2/frame00001.png") == "seq2" and records.walk_of("f.png") == ""


def test_a_selection_is_interior_only_inside_every_axis_of_its_grid():
    study = losses_study.get_config()
    assert grid.selected_interior(study, "motor_mse", {"optimizer.learning_rate": 3e-3, "lam_factor": 0.1})
    assert not grid.selected_interior(study, "motor_mse", {"optimizer.learning_rate": 1e-2, "lam_factor": 0.1})
    assert not grid.selected_interior(study, "motor_mse", {"optimizer.learning_rate": 3e-3, "lam_factor": 0.03})
    assert grid.selected_interior(study, "reprojection", {"optimizer.learning_rate": 1e-5})
    assert not grid.selected_interior(study, "reprojection", {"optimizer.learning_rate": 3e-6})
    # selected from hand-made validation scores: the best is the middle of the grid, then an edge
    points = grid.trials(study, "homoscedastic")
    scores = [abs(t["optimizer.learning_rate"] - 3e-3) + abs(t["homoscedastic_init_s_q"]) for t in points]
    chosen = grid.select([{"validation": {"score": v}} for v in scores])
    assert points[chosen] == {"optimizer.learning_rate": 3e-3, "homoscedastic_init_s_q": 0.0}
    assert grid.selected_interior(study, "homoscedastic", points[chosen])
    scores[points.index({"optimizer.learning_rate": 1e-2, "homoscedastic_init_s_q": 3.0})] = -1.0
    chosen = grid.select([{"validation": {"score": v}} for v in scores])
    assert not grid.selected_interior(study, "homoscedastic", points[chosen])


def test_run_keys_name_the_settings_and_a_fine_tunes_start():
    assert grid.settings_key({"lam_factor": 0.1, "optimizer.learning_rate": 0.003}) == "lr0.003_lam_x0.1"
    assert grid.run_key({"optimizer.learning_rate": 3e-6}, "lr0.01_s_q-3") == "lr3e-06_from_lr0.01_s_q-3"
    assert grid.final_name("lr0.003_s_q0", 4) == os.path.join("final_lr0.003_s_q0", "seed_4")


def test_paired_errors_must_have_one_shape_and_be_finite():
    with pytest.raises(ValueError, match="one shape"):
        statistics.paired_bootstrap(np.ones((3, 4)), np.ones((2, 4)))
    with pytest.raises(ValueError, match="non-finite"):
        statistics.paired_bootstrap(np.array([[1.0, np.nan]]), np.ones((1, 2)))


# --- the study config ----------------------------------------------------------------------------------


def _all_configs(study, lam=10.0, beta=20.0):
    """Every trial and final run config of the study on every scene (fine-tune starts left empty)."""
    out = []
    for scene, method in itertools.product(study.scenes, study.order):
        for settings in grid.trials(study, method):
            out.append((scene, method, grid.run_config(study, scene, method, settings, study.tuning_seed, lam,
                                                            scene_beta=beta)))
        for seed in study.seeds:
            out.append((scene, method, grid.run_config(study, scene, method, {}, seed, lam, scene_beta=beta,
                                                            final=True)))
    return out


def test_the_balanced_beta_equals_the_mean_poses_position_over_its_quaternion_distance():
    radius, angle = 3.0, np.deg2rad(40.0)
    position = np.array([[radius, 0, 0], [-radius, 0, 0], [0, radius, 0], [0, -radius, 0]]) + [5.0, -2.0, 1.0]
    half = angle / 2
    orientation = np.array([[np.cos(half), 0, 0, s * np.sin(half)] for s in (1, -1, 1, -1)])
    orientation[1] *= -1  # the sign of a quaternion does not matter
    out = grid.balanced_beta(position, orientation)
    assert out["median_position"] == pytest.approx(radius)
    assert out["median_quaternion_distance"] == pytest.approx(2 * np.sin(angle / 4))  # |q - 1| for a turn
    assert out["beta"] == pytest.approx(radius / (2 * np.sin(angle / 4)))
    with pytest.raises(ValueError, match="do not vary"):
        grid.balanced_beta(np.zeros((3, 3)), orientation[:3])


def test_beta_factor_multiplies_the_scenes_balanced_beta_and_needs_it():
    study = losses_study.get_config()
    config = grid.run_config(study, "courtyard", "posenet_beta", {"beta_factor": 10.0}, 0, 100.0, scene_beta=12.5)
    assert config.beta == pytest.approx(125.0) and config.lam == 100.0 and config.loss == "posenet_beta"
    with pytest.raises(ValueError, match="balanced beta"):
        grid.run_config(study, "courtyard", "posenet_beta", {"beta_factor": 1.0}, 0, 100.0)


def test_the_scene_beta_is_read_from_the_results_and_only_for_a_beta_factor_grid(tmp_path):
    study = losses_study.get_config()
    os.makedirs(tmp_path / "courtyard")
    json.dump({"beta": 7.5}, open(tmp_path / "courtyard" / records.BETA_FILE, "w"))
    runs = runner.Study(study, tmp_path / "work", tmp_path)
    assert runs.scene_beta("courtyard", "posenet_beta") == 7.5
    assert runs.scene_beta("courtyard", "motor_mse") is None  # no dataset is read for other methods


def test_a_finished_run_with_other_trial_settings_is_refused():
    study = losses_study.get_config()
    config = grid.run_config(study, "courtyard", "posenet_beta", {"beta_factor": 1.0}, 0, 100.0, scene_beta=12.5)
    record = {"steps": config.num_train_steps, "decay_steps": config.optimizer.decay_steps,
              "floor_rate": config.optimizer.floor_rate, "lam": 100.0, "settings": {"beta": 250.0}}
    with pytest.raises(ValueError, match="made with .*'beta': 250.0"):
        records.check_record(record, config, "where", {"beta_factor": 1.0})
    record["settings"] = {"beta_factor": 1}
    records.check_record(record, config, "where", {"beta_factor": 1.0})  # 1 and 1.0 are the same setting
    record["beta"] = 250.0
    with pytest.raises(ValueError, match="'beta': 250.0"):
        records.check_record(record, config, "where", {"beta_factor": 1.0})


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
    from experiments.core import config_check

    for _, _, config in configs:
        config_check.check(config)


def test_every_method_from_scratch_gets_the_same_bracketing_3x3_grid_and_the_fine_tune_five_rates():
    study = losses_study.get_config()
    counts = {m: len(grid.trials(study, m)) for m in study.order}
    assert counts == {"motor_mse": 9, "posenet_beta": 9, "homoscedastic": 9, "reprojection": 5}
    scratch = [m for m in study.order if not study.methods[m].init_from]
    for method in scratch:
        assert sorted({t["optimizer.learning_rate"] for t in grid.trials(study, method)}) == [1e-3, 3e-3, 1e-2]
    own = {m: sorted({v for t in grid.trials(study, m) for k, v in t.items() if k != "optimizer.learning_rate"})
           for m in study.order}
    # the two values of the second pass and one past the edge each selection sat on
    assert own["motor_mse"] == [0.03, 0.1, 1.0] and own["posenet_beta"] == [0.3, 1.0, 10.0]
    assert own["homoscedastic"] == [-3.0, 0.0, 3.0]
    assert [t["optimizer.learning_rate"] for t in grid.trials(study, "reprojection")] == [3e-6, 1e-5, 3e-5, 1e-4,
                                                                                              3e-4]
    assert study.tuning_seed not in study.seeds and list(study.seeds) == [0, 1, 2, 3, 4]
    finetune = [m for m in study.order if study.methods[m].init_from]
    assert finetune == ["reprojection"] and study.methods.reprojection.init_from == "homoscedastic"
    assert [tuple(p) for p in study.primary] == [("motor_mse", "posenet_beta"), ("motor_mse", "homoscedastic")]


def test_the_second_pass_trials_are_points_of_the_new_grids_and_are_reused():
    """Every committed trial of the second pass has a place in the third pass's grid (its key), and its
    record agrees with the settings and budget the study asks for now."""
    study = losses_study.get_config()
    results = os.path.join(os.path.dirname(__file__), "..", "..", "docs", "study", "runs")
    runs = runner.Study(study, "unused", results)
    for scene in study.scenes:
        for method in study.order:
            if study.methods[method].init_from:
                continue
            found = [(n, t) for n, t in zip(runs.trial_names(scene, method), grid.trials(study, method))
                     if runs.record(scene, method, n) is not None]
            assert len(found) >= 4, (scene, method)
            for name, settings in found:
                runs._check_done(runs.record(scene, method, name), scene, method, name, settings,
                                   study.tuning_seed, final=False)


def test_the_block_lengths_are_those_the_validation_errors_give():
    """The protocol's block lengths (configs/studies/losses.py) against the rule applied to the committed
    validation errors of BLOCK_LENGTH_FROM's trials (docs/study/runs/<scene>/block_length.json)."""
    study = losses_study.get_config()
    results = os.path.join(os.path.dirname(__file__), "..", "..", "docs", "study", "runs")
    for scene in study.scenes:
        series = []
        for method, settings in study.block_length_from:
            name = grid.trial_name(grid.run_key(dict(settings)))
            series += records.walk_series(os.path.join(results, scene, method, name,
                                                         records.VALIDATION_ERRORS_FILE))
        assert len(series) == 2 * len(study.scenes[scene].validation_sequences) * len(study.block_length_from)
        assert statistics.block_length(series)["block"] == study.scenes[scene].block_length
        with open(os.path.join(results, scene, records.BLOCK_LENGTH_FILE)) as f:
            assert json.load(f)["block"] == study.scenes[scene].block_length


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
    study.scenes = {"tiny": dict(dataset="tiny", depths=(1.0,), validation_sequences=(), validation_rule="last",
                                 final_steps=0)}
    study.base = base
    study.scenes.tiny.block_length = 2
    study.methods = {
        "motor_mse": dict(loss="motor_mse", outputs="motor", grid=dict(field="lam_factor", choices=(1.0, 0.1)),
                          learning_rates=(1e-3, 3e-3), init_from="", steps=5, monitor_train_frames=0,
                          eval_every_epochs=1),
        "reprojection": dict(loss="reprojection", outputs="pose",
                             grid=dict(field="optimizer.learning_rate", choices=(1e-5, 1e-4)),
                             learning_rates=(), init_from="motor_mse", steps=2, monitor_train_frames=0,
                             eval_every_epochs=1),
    }
    study.order = ("motor_mse", "reprojection")
    study.reference = "motor_mse"
    study.decay_fraction = 1.0
    study.tuning_seed = 7
    study.seeds = (0, 1)
    study.retrieval_k = (1,)
    study.statistics = dict(bootstrap_samples=200, bootstrap_seed=0, alpha=0.05)
    study.primary = ()
    study.convergence = dict(flat_tolerance=0.05, target_ratio=3.0)
    study.block_length_from = (("motor_mse", (("optimizer.learning_rate", 3e-3), ("lam_factor", 1.0))),)
    os.makedirs(tmp_path / "results" / "tiny", exist_ok=True)
    json.dump({"lam": 10.0}, open(tmp_path / "results" / "tiny" / records.LAMBDA_FILE, "w"))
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
        f.write("".join(f"{w}/f{k:03d},0,{e},{e},{e},{e / 2},{e}\n" for k, (w, e) in enumerate(zip(walks, errors))))


class FakeRuns:
    """Stand-ins for training and evaluation that write what the real ones write (those are covered by
    tests/experiments/test_training.py); ``test_value`` is what every test evaluation reports."""

    def __init__(self, monkeypatch, test_value=5.0, kill_at=None):
        from experiments.evaluation import pipeline
        from experiments.training import loop

        self.trained, self.evaluated, self.test_value, self.kill_at = [], [], test_value, kill_at
        monkeypatch.setattr(loop, "train_and_evaluate", self.train)
        monkeypatch.setattr(pipeline, "evaluate", self.evaluate)
        monkeypatch.setattr(runner, "release_memory", lambda: None)  # gc.collect costs 0.3 s a run here

    def train(self, config, workdir):
        if self.kill_at is not None and len(self.trained) == self.kill_at:
            raise KeyboardInterrupt  # the study is killed while training
        self.trained.append((workdir, config))
        os.makedirs(os.path.join(workdir, "checkpoints"), exist_ok=True)
        for step in (2, 4, 6, 8):
            rundir.append_validation(workdir, {"step": step, "epoch": 1, "loss": 1.0,
                                               "median_position_m": 1.0 + 4.0 / step, "median_rotation_deg": 3.0})

    def evaluate(self, workdir, split="test", retrieval=()):
        from experiments.evaluation import pipeline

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
        _write_predictions(pipeline.default_output_dir(workdir, split), errors)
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
        runner.Study(study, tmp_path / str(test_value) / "work", tmp_path / str(test_value) / "results").run_scene("tiny")
        runs[test_value] = fake
        chosen = runner.Study(study, "unused", tmp_path / str(test_value) / "results")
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
        runner.Study(study, tmp_path / "work", tmp_path / "results").run_scene("tiny")
    assert len(fake.trained) == 5
    fresh = FakeRuns(monkeypatch)  # a fresh machine: the results survive (committed), the runs do not
    runner.Study(study, tmp_path / "new_work", tmp_path / "results").run_scene("tiny")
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
    record = records.read_record(str(tmp_path / "results"), "tiny", "reprojection", seed_1)
    assert record["init_from"] == os.path.join(motor, MOTOR_FINAL, "seed_1") and record["steps"] == 2
    out = tmp_path / "results" / "tiny" / "reprojection" / seed_1
    for name in (records.ERRORS_FILE, records.VALIDATION_ERRORS_FILE):
        with open(out / name) as f:
            assert f.readline().strip() == ("image_path,position_error_m,rotation_error_deg,"
                                            "retrieval_k1_position_error_m,retrieval_k1_rotation_error_deg")


@pytest.mark.slow
def test_a_finished_run_made_with_another_budget_is_refused_not_mixed_in(tmp_path, monkeypatch):
    study = _tiny_study(tmp_path)
    FakeRuns(monkeypatch)
    runner.Study(study, tmp_path / "work", tmp_path / "results").run_scene("tiny")
    study.methods.motor_mse.steps = 6  # the budget changed after the runs
    with pytest.raises(ValueError, match=rf"motor_mse/trial_{MOTOR_KEYS[0]}/study_run.json was made with .*'steps': 5"):
        runner.Study(study, tmp_path / "work", tmp_path / "results").run_scene("tiny")


@pytest.mark.slow
def test_final_runs_train_the_scenes_final_budget_and_a_fine_tune_records_its_starts(tmp_path, monkeypatch):
    study = _tiny_study(tmp_path)
    study.scenes.tiny.final_steps = 8
    fake = FakeRuns(monkeypatch)
    runner.Study(study, tmp_path / "work", tmp_path / "results").run_scene("tiny")
    budgets = {os.path.relpath(w, tmp_path / "work"): c.num_train_steps for w, c in fake.trained}
    assert budgets[os.path.join("tiny", "motor_mse", f"trial_{MOTOR_KEYS[0]}")] == 5
    assert budgets[os.path.join("tiny", "motor_mse", MOTOR_FINAL, "seed_1")] == 8  # tuned at 5 steps, final at 8
    assert budgets[os.path.join("tiny", "reprojection", FINE_TUNE_FINAL, "seed_1")] == 2  # a fine-tune: its own
    results = str(tmp_path / "results")
    trial, final = f"trial_{FINE_TUNE_KEYS[0]}", os.path.join(FINE_TUNE_FINAL, "seed_0")
    starts = {name: records.read_record(results, "tiny", "reprojection", name)["start_steps"] for name in (trial, final)}
    assert starts == {trial: 5, final: 8}
    scene = study_report.summary(study, results)["scenes"]["tiny"]
    assert (scene["methods"]["motor_mse"]["steps"], scene["methods"]["motor_mse"]["trial_steps"]) == (8, 5)
    assert (scene["methods"]["reprojection"]["steps"], scene["methods"]["reprojection"]["trial_steps"]) == (10, 7)


@pytest.mark.slow
def test_a_fine_tune_recorded_from_a_start_of_another_budget_is_refused(tmp_path, monkeypatch):
    study = _tiny_study(tmp_path)
    FakeRuns(monkeypatch)
    runner.Study(study, tmp_path / "work", tmp_path / "results").run_scene("tiny")
    path = tmp_path / "results" / "tiny" / "reprojection" / FINE_TUNE_FINAL / "seed_0" / records.RUN_FILE
    record = json.loads(path.read_text())
    del record["start_steps"]  # as written before start_steps was recorded: its start had 5 steps
    path.write_text(json.dumps(record))
    rerun = FakeRuns(monkeypatch)
    runner.Study(study, tmp_path / "work", tmp_path / "results").run_scene("tiny")
    assert rerun.trained == []  # read as the legacy 5-step start: accepted, nothing retrained
    config = grid.run_config(study, "tiny", "reprojection", record["settings"], 0, 10.0, final=True)
    with pytest.raises(ValueError, match=r"reprojection/seed_0/study_run.json was made with .*'start_steps': 5"):
        records.check_record({**record, "start_steps": 5}, config, "tiny/reprojection/seed_0", record["settings"], 8)
    with pytest.raises(ValueError, match=r"was made with .*'init_from': 'tiny/motor_mse/"):
        records.check_record(record, config, "tiny/reprojection/seed_0", record["settings"], 8,
                               init_from="tiny/motor_mse/final_other/seed_0")


@pytest.mark.slow
def test_the_summary_has_the_issue_keys_families_and_block_intervals(tmp_path, monkeypatch):
    study = _tiny_study(tmp_path)
    FakeRuns(monkeypatch)
    runner.Study(study, tmp_path / "work", tmp_path / "results").run_scene("tiny")
    out = study_report.summary(study, str(tmp_path / "results"))
    scene = out["scenes"]["tiny"]
    assert scene["mean_pose"] == {"median_position_m": 10.0, "median_rotation_deg": 90.0}
    assert scene["block_length"] == 2
    motor = scene["methods"]["motor_mse"]
    for key in ("head", "steps", "selected", "trials", "seeds", "median_position_m", "median_rotation_deg",
                "curve", "converged", "converged_position", "converged_rotation", "selected_interior"):
        assert key in motor
    assert motor["selected"] == {"optimizer.learning_rate": 3e-3, "lam_factor": 1.0} and motor["trials"] == 4
    assert motor["selected_interior"] is False  # a 2 x 2 grid has no inside
    assert motor["median_position_m"] == [5.0, 5.0] and motor["seeds"] == [0, 1]
    # the fake curve falls 1 + 4 / step: 33 % in its last quarter in position, flat in rotation
    assert (motor["converged_position"], motor["converged_rotation"], motor["converged"]) == (False, True, False)
    assert motor["beta"] is None  # a motor loss has no PoseNet beta
    assert motor["lam"] is not None and all(t["lam"] is not None for t in motor["trial_results"])
    reprojection = scene["methods"]["reprojection"]  # a pose head never reads lam
    assert reprojection["lam"] is None and all(t["lam"] is None for t in reprojection["trial_results"])
    assert scene["methods"]["reprojection"]["steps"] == 2 + 5  # its own and its start's
    assert reprojection["start"]["method"] == "motor_mse" and reprojection["start"]["converged"] is False
    # a fine-tune is compared with its start only, not given a retrieval or a place among the methods
    assert set(scene["methods"]) == {"motor_mse", "reprojection", "retrieval_k1"}
    pairs = {(c["a"], c["b"], c["metric"], c["family"]) for c in out["comparisons"]}
    assert pairs == {(a, b, metric, "secondary") for a, b in (("motor_mse", "retrieval_k1"), ("reprojection", "motor_mse"))
                     for metric in ("position", "rotation")}
    for c in out["comparisons"]:
        assert set(c) >= {"scene", "a", "b", "metric", "difference", "ci95", "holm_significant", "family",
                          "seed_level_p", "block", "ci95_iid"}
        assert c["block"] == 2
    retrieval = next(c for c in out["comparisons"] if c["b"] == "retrieval_k1" and c["metric"] == "position")
    assert retrieval["difference"] == pytest.approx(np.median([5 * (0.5 + k / 4) for k in range(4)]) / 2)
    study_report.write(study, str(tmp_path / "results"), str(tmp_path / "report"))
    assert sorted(os.listdir(tmp_path / "report")) == ["curves_tiny.png", "reprojection_tiny.png", "summary.json",
                                                      "tables.md"]


@pytest.mark.slow
def test_holm_runs_within_the_primary_and_the_secondary_family_each(tmp_path, monkeypatch):
    study = _tiny_study(tmp_path)
    study.primary = (("motor_mse", "reprojection"),)
    FakeRuns(monkeypatch)
    runner.Study(study, tmp_path / "work", tmp_path / "results").run_scene("tiny")
    out = study_report.summary(study, str(tmp_path / "results"))
    for family, size in (("primary", 2), ("secondary", 4)):
        members = [c for c in out["comparisons"] if c["family"] == family]
        assert len(members) == size
        adjusted, _ = statistics.holm([c["p_value"] for c in members])
        np.testing.assert_allclose([c["p_holm"] for c in members], adjusted)


@pytest.mark.slow
def test_trials_are_keyed_by_settings_a_grown_grid_reuses_them_and_a_mismatch_is_refused(tmp_path, monkeypatch):
    study = _tiny_study(tmp_path)
    study.order = ("motor_mse",)
    del study.methods["reprojection"]
    FakeRuns(monkeypatch)
    runner.Study(study, tmp_path / "work", tmp_path / "results").run_scene("tiny")
    study.methods.motor_mse.grid.choices = (0.1, 1.0, 10.0)  # a value past the edge, the order changed
    monkeypatch.setitem(VALIDATION, ("motor_mse", "lr0.001_lam_x10"), 6.0)
    monkeypatch.setitem(VALIDATION, ("motor_mse", "lr0.003_lam_x10"), 0.2)
    grown = FakeRuns(monkeypatch)
    runs = runner.Study(study, tmp_path / "work", tmp_path / "results")
    runs.run_scene("tiny")
    trained = sorted(_run_of(w)[1] for w, _ in grown.trained)
    # only the two new trials, then the finals of the newly selected setting; the old finals stay apart
    assert trained == ["final_lr0.003_lam_x10/seed_0", "final_lr0.003_lam_x10/seed_1", "trial_lr0.001_lam_x10",
                       "trial_lr0.003_lam_x10"]
    assert runs.selected("tiny", "motor_mse") == (5, {"optimizer.learning_rate": 3e-3, "lam_factor": 10.0})
    assert os.path.exists(tmp_path / "results" / "tiny" / "motor_mse" / MOTOR_FINAL / "seed_0" / records.RUN_FILE)
    path = tmp_path / "results" / "tiny" / "motor_mse" / "trial_lr0.001_lam_x1" / records.RUN_FILE
    record = json.loads(path.read_text())
    record["settings"]["lam_factor"] = 0.1  # a record that is not what its key says
    path.write_text(json.dumps(record))
    with pytest.raises(ValueError, match=r"trial_lr0.001_lam_x1/study_run.json was made with .*'lam_factor': 0.1"):
        runner.Study(study, tmp_path / "work", tmp_path / "results").run_scene("tiny")


@pytest.mark.slow
def test_a_diverged_trial_is_recorded_and_never_selected(tmp_path, monkeypatch):
    from experiments.training import loop

    study = _tiny_study(tmp_path)
    fake = FakeRuns(monkeypatch)
    train = fake.train

    def diverging(config, workdir):
        if _run_of(workdir)[1] == f"trial_{MOTOR_KEYS[2]}":  # validation's favourite
            raise loop.NonFiniteLossError("non-finite training loss nan at step 3")
        return train(config, workdir)

    monkeypatch.setattr(loop, "train_and_evaluate", diverging)
    for i, key in enumerate(("lr1e-05", "lr0.0001")):  # the fine-tune's trials now start from another trial
        monkeypatch.setitem(VALIDATION, ("reprojection", f"{key}_from_{MOTOR_KEYS[3]}"), 1.0 + i)
    runs = runner.Study(study, tmp_path / "work", tmp_path / "results")
    runs.run_scene("tiny")
    record = runs.record("tiny", "motor_mse", f"trial_{MOTOR_KEYS[2]}")
    assert record["diverged"].startswith("non-finite") and record["validation"]["score"] == float("inf")
    assert runs.selected("tiny", "motor_mse") == (3, {"optimizer.learning_rate": 3e-3, "lam_factor": 0.1})


@pytest.mark.slow
def test_the_block_length_is_fixed_from_retrained_validation_errors(tmp_path, monkeypatch):
    study = _tiny_study(tmp_path)
    FakeRuns(monkeypatch)
    runner.Study(study, tmp_path / "work", tmp_path / "results").run_scene("tiny")
    name = f"trial_{MOTOR_KEYS[2]}"
    errors = tmp_path / "results" / "tiny" / "motor_mse" / name / records.VALIDATION_ERRORS_FILE
    errors.unlink()  # a second-pass trial: no validation errors were kept
    walks = ["w0"] * 30 + ["w1"] * 40
    values = np.repeat(np.random.default_rng(0).gamma(2.0, 1.0, 14), 5)  # constant over blocks of 5 frames

    def evaluate(workdir, split="test", retrieval=()):
        from experiments.evaluation import pipeline

        assert split == "validation" and _run_of(workdir) == ("motor_mse", name)
        _write_predictions(pipeline.default_output_dir(workdir, split), values, walks)
        return {"split": split, "standard": {"median_position_m": 1.0, "median_rotation_deg": 5.0},
                "mean_pose_baseline": {"median_position_m": 10.0, "median_rotation_deg": 90.0}}

    retrained = FakeRuns(monkeypatch)
    from experiments.evaluation import pipeline

    monkeypatch.setattr(pipeline, "evaluate", evaluate)
    out = runner.Study(study, tmp_path / "fresh", tmp_path / "results").block_length("tiny")
    assert [_run_of(w)[1] for w, _ in retrained.trained] == [name]  # no checkpoint on a fresh machine
    series = [values[:30], values[:30], values[30:], values[30:]]  # walk x metric (position, rotation)
    assert out["block"] == statistics.block_length(series)["block"] and out["series"] == 4
    assert json.loads((tmp_path / "results" / "tiny" / records.BLOCK_LENGTH_FILE).read_text())["block"] == out["block"]


@pytest.mark.slow
def test_a_partial_report_summarises_the_finished_methods_of_a_running_scene(tmp_path, monkeypatch):
    study = _tiny_study(tmp_path)
    FakeRuns(monkeypatch, kill_at=7)  # motor_mse finished (4 trials, 2 seeds), killed in the fine-tune
    with pytest.raises(KeyboardInterrupt):
        runner.Study(study, tmp_path / "work", tmp_path / "results").run_scene("tiny")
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
