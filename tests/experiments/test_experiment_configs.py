"""The 13 scene configs carry the paper's lam (Table 2) and training settings; baselines and overrides work."""

from __future__ import annotations

import importlib
import os
import re

import pytest

from configs import default, homoscedastic, posenet_beta, scenes, synthetic

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

# Paper Table 2, by config file.
PAPER_LAM = {
    "street": 1000.0, "great_court": 200.0, "kings": 200.0, "st_marys": 200.0, "old_hospital": 200.0,
    "shop": 10.0, "redkitchen": 10.0, "office": 10.0, "chess": 10.0, "fire": 10.0, "heads": 10.0,
    "pumpkin": 10.0, "stairs": 10.0,
}


@pytest.mark.parametrize("name", sorted(PAPER_LAM))
def test_scene_config_has_paper_lam_and_settings(name):
    config = importlib.import_module(f"configs.{name}").get_config()
    assert config.lam == PAPER_LAM[name]
    assert (config.batch_size, config.num_epochs, config.image_size) == (64, 100, 224)
    assert config.early_stopping_patience == 20
    assert config.optimizer.learning_rate == 1e-4
    assert config.optimizer.ema_decay == 0.0  # the paper evaluates the trained weights, no averaging
    assert config.loss == "motor_mse" and config.model.head == "paper"
    assert config.model.pretrained_weights == default.KERAS_TOP_WEIGHTS
    indoor = config.dataset.startswith("seven_scenes/")
    assert config.max_train_frames == (3000 if indoor else 0)


def test_all_thirteen_scenes_have_a_config_file():
    files = {f[:-3] for f in os.listdir(os.path.join(REPO, "configs")) if f.endswith(".py")}
    assert set(scenes.SCENES) <= files
    assert len(scenes.SCENES) == 13


def test_baseline_configs_switch_loss_and_head():
    beta = posenet_beta.get_config("shop")
    assert (beta.loss, beta.model.head, beta.lam, beta.beta) == ("posenet_beta", "baseline", 10.0, 500.0)
    homo = homoscedastic.get_config("chess")
    assert (homo.loss, homo.model.head) == ("homoscedastic", "baseline")
    assert (homo.homoscedastic_init_s_t, homo.homoscedastic_init_s_q) == (0.0, -3.0)
    with pytest.raises(ValueError, match="unknown scene 'nope'"):
        posenet_beta.get_config("nope")


def test_every_default_field_is_commented():
    source = open(os.path.join(REPO, "configs", "default.py")).read()
    for line in source.splitlines():
        if re.match(r"\s*config(\.\w+)+ = ", line) and "ConfigDict()" not in line:
            assert "#" in line, f"uncommented config field: {line.strip()}"


def test_both_learning_rate_schedules_are_expressible():
    notebook = default.get_config().optimizer
    assert (notebook.decay_steps, notebook.decay_rate, notebook.staircase) == (10000, 0.9, True)
    config = default.get_config()
    config.optimizer.decay_rate = 0.99
    config.optimizer.decay_steps = 0  # per epoch, resolved by the training loop
    from experiments import train_lib

    resolved = train_lib.resolve_config(config, steps_per_epoch=17)
    assert (resolved.optimizer.decay_steps, resolved.optimizer.decay_rate) == (17, 0.99)
    assert config.optimizer.decay_steps == 0  # the caller's config is not modified


def test_synthetic_demo_config_is_small():
    config = synthetic.get_config()
    assert config.dataset == "synthetic_scene/courtyard"
    assert config.model.width <= 0.25 and config.image_size <= 160
    assert config.model.pretrained_weights == ""


def test_command_line_overrides_apply(tmp_path):
    from absl import flags
    from ml_collections import config_flags

    argv = ["prog", f"--config={REPO}/configs/kings.py", "--config.batch_size=32",
            "--config.optimizer.learning_rate=0.003", f"--config.data_dir={tmp_path}"]
    fv = flags.FlagValues()
    config_flags.DEFINE_config_file("config", None, "", flag_values=fv, sys_argv=argv)
    fv(argv)
    assert fv.config.batch_size == 32 and fv.config.optimizer.learning_rate == 0.003
    assert fv.config.data_dir == str(tmp_path) and fv.config.lam == 200.0
