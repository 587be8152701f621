"""experiments.core.config_check: every field validated, with a message naming field, value and what is allowed."""

from __future__ import annotations

import os

import pytest

from configs import default, homoscedastic, posenet_beta, scenes, synthetic
from experiments.core import config_check

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

# One bad value per validated field, and the words of its message.
BAD_VALUES = [
    ("seed", -1, r"config.seed = -1: expected an integer >= 0 and <= 4294967295"),
    ("dataset", "", r"config.dataset = '': expected a non-empty string"),
    ("data_dir", 3, r"config.data_dir = 3: expected a string or None"),
    ("manual_dir", 3, r"config.manual_dir = 3: expected a string or None"),
    ("lam", 0.0, r"config.lam = 0.0: expected a finite number > 0"),
    ("image_size", 64, r"config.image_size = 64: expected an integer >= 75"),
    ("preprocessing", "imagenet", r"config.preprocessing = 'imagenet': expected one of \('inception', 'paper'\)"),
    ("channel_order", "gbr", r"config.channel_order = 'gbr': expected one of \('rgb', 'bgr'\)"),
    ("color_jitter", 1.0, r"config.color_jitter = 1.0: expected a finite number >= 0 and < 1"),
    ("position_normalization", "median", r"config.position_normalization = 'median': expected one of \('none', "),
    ("max_train_frames", -5, r"config.max_train_frames = -5: expected an integer >= 0"),
    ("max_test_frames", 2.5, r"config.max_test_frames = 2.5: expected an integer >= 0"),
    ("train_sequence_share", 0.0, r"config.train_sequence_share = 0.0: expected a finite number > 0 and <= 1"),
    ("validation_mode", "random", r"config.validation_mode = 'random': expected one of \('last_fraction', 'sequences', "
     r"'split'\)"),
    ("validation_fraction", 1.0, r"config.validation_fraction = 1.0: expected a finite number >= 0 and < 1"),
    ("validation_sequences", "seq-01", r"config.validation_sequences = 'seq-01': expected a list or tuple of sequence"),
    ("batch_size", 0, r"config.batch_size = 0: expected an integer >= 1"),
    ("eval_batch_size", 2.5, r"config.eval_batch_size = 2.5: expected an integer >= 1"),
    ("num_epochs", 0, r"config.num_epochs = 0: expected an integer >= 1"),
    ("num_train_steps", 0, r"config.num_train_steps = 0: expected -1 \(num_epochs epochs\) or an integer >= 1"),
    ("num_workers", -1, r"config.num_workers = -1: expected an integer >= 0"),
    ("keep_partial_batch", 1, r"config.keep_partial_batch = 1: expected True or False"),
    ("training_sessions", 0, r"config.training_sessions = 0: expected an integer >= 1"),
    ("init_from_workdir", None, r"config.init_from_workdir = None: expected a string"),
    ("cache_train_images", 1, r"config.cache_train_images = 1: expected True or False"),
    ("model.width", -0.5, r"config.model.width = -0.5: expected a finite number > 0"),
    ("model.head", "mlp", r"config.model.head = 'mlp': expected one of \('paper', 'pooled', 'baseline'\)"),
    ("model.outputs", "quaternion", r"config.model.outputs = 'quaternion': expected one of \('auto', 'motor', 'pose'\)"),
    ("model.uncertainty", "dropout", r"config.model.uncertainty = 'dropout': expected one of \('none', 'motor_variance'\)"),
    ("variance_beta", -1.0, r"config.variance_beta = -1.0: expected a finite number >= 0"),
    ("model.dropout", 1.5, r"config.model.dropout = 1.5: expected a finite number >= 0 and < 1"),
    ("model.dtype", "float16", r"config.model.dtype = 'float16': expected one of \('float32', 'bfloat16'\)"),
    ("model.conv_impl", "cudnn", r"config.model.conv_impl = 'cudnn': expected one of \('xla', 'matmul', 'auto'\)"),
    ("model.num_classes", 0, r"config.model.num_classes = 0: expected an integer >= 1"),
    ("model.pretrained_weights", None, r"config.model.pretrained_weights = None: expected a string"),
    ("loss", "mse", r"config.loss = 'mse': expected one of \('motor_mse', 'motor_mse_sign_invariant', "),
    ("beta", -1.0, r"config.beta = -1.0: expected a finite number >= 0"),
    ("homoscedastic_init_s_t", float("nan"), r"config.homoscedastic_init_s_t = nan: expected a finite number"),
    ("homoscedastic_init_s_q", "0", r"config.homoscedastic_init_s_q = '0': expected a finite number"),
    ("reprojection_clip_px", 0.0, r"config.reprojection_clip_px = 0.0: expected a finite number > 0"),
    ("reprojection_min_depth", -1.0, r"config.reprojection_min_depth = -1.0: expected a finite number > 0"),
    ("optimizer.learning_rate", -1e-4, r"config.optimizer.learning_rate = -0.0001: expected a finite number > 0"),
    ("optimizer.decay_steps", -1, r"config.optimizer.decay_steps = -1: expected an integer >= 0"),
    ("optimizer.decay_rate", 0.0, r"config.optimizer.decay_rate = 0.0: expected a finite number > 0"),
    ("optimizer.staircase", "yes", r"config.optimizer.staircase = 'yes': expected True or False"),
    ("optimizer.floor_rate", 1.0, r"config.optimizer.floor_rate = 1.0: expected a finite number >= 0 and < 1"),
    ("optimizer.grad_clip_norm", -1.0, r"config.optimizer.grad_clip_norm = -1.0: expected a finite number >= 0"),
    ("optimizer.adam_epsilon", 0.0, r"config.optimizer.adam_epsilon = 0.0: expected a finite number > 0"),
    ("optimizer.weight_decay", -0.1, r"config.optimizer.weight_decay = -0.1: expected a finite number >= 0"),
    ("optimizer.ema_decay", 1.0, r"config.optimizer.ema_decay = 1.0: expected a finite number >= 0 and < 1"),
    ("early_stopping_patience", 0, r"config.early_stopping_patience = 0: expected an integer >= 1"),
    ("restore_best", None, r"config.restore_best = None: expected True or False"),
    ("checkpoint_keep", 0, r"config.checkpoint_keep = 0: expected an integer >= 1"),
    ("checkpoint_every_steps", -2, r"config.checkpoint_every_steps = -2: expected an integer >= 0"),
    ("log_every_steps", 0, r"config.log_every_steps = 0: expected an integer >= 1"),
    ("eval_every_epochs", -1, r"config.eval_every_epochs = -1: expected an integer >= 0"),
    ("progress_bar", "no", r"config.progress_bar = 'no': expected True or False"),
    ("monitor_train_frames", -1, r"config.monitor_train_frames = -1: expected"),
    ("eval_checkpoint", "newest", r"config.eval_checkpoint = 'newest': expected 'best', 'latest' or a step number"),
    ("paper_decode_with_gt_norm", 0, r"config.paper_decode_with_gt_norm = 0: expected True or False"),
    ("figure_rotor_convention", "keras", r"config.figure_rotor_convention = 'keras': expected one of \('cga', 'notebook'\)"),
    ("refinement.max_features", 0, r"config.refinement.max_features = 0: expected an integer >= 1"),
    ("refinement.map_neighbours", 0, r"config.refinement.map_neighbours = 0: expected an integer >= 1"),
    ("refinement.ratio", 1.5, r"config.refinement.ratio = 1.5: expected a finite number > 0 and <= 1"),
    ("refinement.max_epipolar_px", 0.0, r"config.refinement.max_epipolar_px = 0.0: expected a finite number > 0"),
    ("refinement.min_pair_matches", 1, r"config.refinement.min_pair_matches = 1: expected an integer >= 2"),
    ("refinement.min_triangulation_deg", 90.0, r"config.refinement.min_triangulation_deg = 90.0: expected a finite number >= 0 and < 90"),
    ("refinement.max_reprojection_px", 0.0, r"config.refinement.max_reprojection_px = 0.0: expected a finite number > 0"),
    ("refinement.view_depth_m", -1.0, r"config.refinement.view_depth_m = -1.0: expected a finite number >= 0"),
    ("refinement.frames", 0, r"config.refinement.frames = 0: expected an integer >= 1"),
    ("refinement.min_inliers", 3, r"config.refinement.min_inliers = 3: expected an integer >= 4"),
    ("refinement.ransac_max_error_px", -2.0, r"config.refinement.ransac_max_error_px = -2.0: expected a finite number > 0"),
    ("refinement.max_shift_fraction", 0.0, r"config.refinement.max_shift_fraction = 0.0: expected a finite number > 0"),
    ("refinement.max_turn_deg", 200.0, r"config.refinement.max_turn_deg = 200.0: expected a finite number > 0 and <= 180"),
    ("calibration.levels", (0.68, 1.0), r"config.calibration.levels = \(0.68, 1.0\): expected a non-empty list or tuple"),
    ("calibration.distance_warning_ratio", 0.5, r"config.calibration.distance_warning_ratio = 0.5: expected a finite "
     r"number >= 1"),
    ("lambda_analysis.lams", (), r"config.lambda_analysis.lams = \(\): expected a non-empty list or tuple of finite"),
    ("lambda_analysis.depths", (10.0, -1.0), r"config.lambda_analysis.depths = \(10.0, -1.0\): expected a non-empty"),
    ("lambda_analysis.forward_axis", 3, r"config.lambda_analysis.forward_axis = 3: expected an integer >= 0 and <= 2"),
    ("lambda_analysis.tolerance", 0.0, r"config.lambda_analysis.tolerance = 0.0: expected a finite number > 0"),
    ("compilation_cache_dir", None, r"config.compilation_cache_dir = None: expected a string"),
    ("disable_most_optimizations", "true", r"config.disable_most_optimizations = 'true': expected True or False"),
    ("keep_freed_host_memory", 1.0, r"config.keep_freed_host_memory = 1.0: expected True or False"),
]


def _unlocked_default():
    """The default config as a plain, untyped ConfigDict (so that a test can store any value in it)."""
    import ml_collections

    return ml_collections.ConfigDict(default.get_config().to_dict())


def _set(config, dotted: str, value) -> None:
    *path, last = dotted.split(".")
    node = config
    for key in path:
        node = node[key]
    with node.ignore_type():
        node[last] = value


def test_every_default_field_has_a_rule_and_every_rule_a_default():
    assert set(config_check.flatten(default.get_config())) == set(config_check.RULES)
    assert {field for field, _, _ in BAD_VALUES} == set(config_check.RULES)  # one bad value per field below


@pytest.mark.parametrize("config_fn", [default.get_config, synthetic.get_config,
                                       lambda: scenes.scene_config("kings"), lambda: scenes.scene_config("chess"),
                                       lambda: posenet_beta.get_config("shop"), lambda: homoscedastic.get_config("fire")])
def test_the_shipped_configs_are_valid(config_fn):
    config_check.check(config_fn())


@pytest.mark.parametrize("field, value, message", BAD_VALUES, ids=[f for f, _, _ in BAD_VALUES])
def test_a_bad_value_is_refused_naming_field_value_and_what_is_allowed(field, value, message):
    config = _unlocked_default()
    _set(config, field, value)
    with pytest.raises(ValueError, match=message):
        config_check.check(config)


@pytest.mark.parametrize("overrides, message", [
    ({"cache_train_images": True, "preprocessing": "paper", "color_jitter": 0.2},
     r"config.cache_train_images = True needs a deterministic training transform, i.e. preprocessing 'paper' "
     r"and color_jitter 0.0; got preprocessing = 'paper', color_jitter = 0.2"),
    ({"cache_train_images": True, "preprocessing": "inception"},
     r"config.cache_train_images = True needs a deterministic .* got preprocessing = 'inception'"),
    ({"model.pretrained_weights": "imagenet", "model.width": 0.25},
     r"config.model.pretrained_weights = 'imagenet' needs config.model.width = 1.0 .*got 0.25"),
    ({"validation_mode": "sequences"},
     r"config.validation_sequences = \(\): validation_mode 'sequences' needs at least one sequence"),
    ({"validation_fraction": 0.0},
     r"config.eval_every_epochs = 1 validates, but config.validation_fraction = 0.0 holds out no frames"),
    ({"calibration.levels": (0.68, 0.684)},
     r"config.calibration.levels = \(0.68, 0.684\): the levels name their bounds and coverages by whole percent"),
])
def test_refused_combinations_are_named_before_anything_runs(overrides, message):
    config = _unlocked_default()
    for field, value in overrides.items():
        _set(config, field, value)
    with pytest.raises(ValueError, match=message):
        config_check.check(config)


def test_missing_and_unknown_fields_are_errors():
    config = _unlocked_default()
    del config["beta"]
    config.lr = 0.1
    with pytest.raises(ValueError) as error:
        config_check.check(config)
    assert "config.beta is missing" in str(error.value)
    assert "config.lr = 0.1 is not a config field (misspelt?" in str(error.value)


def test_every_problem_is_listed_at_once():
    config = _unlocked_default()
    _set(config, "lam", -1.0)
    _set(config, "loss", "l2")
    with pytest.raises(ValueError) as error:
        config_check.check(config)
    assert "config.lam = -1.0" in str(error.value) and "config.loss = 'l2'" in str(error.value)


def test_values_read_back_from_config_json_are_accepted():
    import json

    import ml_collections

    config = ml_collections.ConfigDict(json.loads(default.get_config().to_json_best_effort()))
    assert isinstance(config.lambda_analysis.lams, list)  # tuples come back as lists
    config_check.check(config)


def test_a_misspelt_command_line_override_is_an_error():
    from absl import flags
    from ml_collections import config_flags

    argv = ["prog", f"--config={REPO}/configs/kings.py", "--config.lr=0.1"]
    fv = flags.FlagValues()
    config_flags.DEFINE_config_file("config", None, "", flag_values=fv, lock_config=True)
    with pytest.raises(flags.UnrecognizedFlagError, match=r"Unknown command line flag 'config.lr'"):
        fv(argv)
