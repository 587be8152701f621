"""The 13 scene configs carry the paper's lam (Table 2) and training settings; baselines and overrides work."""

from __future__ import annotations

import importlib
import os
import re

import pytest

from configs import default, homoscedastic, notebook, posenet_beta, reprojection, scenes, synthetic
from experiments.core import config_check

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

# Paper Table 2, by config file.
PAPER_LAM = {
    "street": 1000.0, "great_court": 200.0, "kings": 200.0, "st_marys": 200.0, "old_hospital": 200.0,
    "shop": 10.0, "redkitchen": 10.0, "office": 10.0, "chess": 10.0, "fire": 10.0, "heads": 10.0,
    "pumpkin": 10.0, "stairs": 10.0,
}


# Paper Table 2 (train, test frames); the four Cambridge scenes under the 1500-frame cap use their
# official splits whole (configs/scenes.py).
PAPER_FRAMES = {
    "street": (1500, 1500), "great_court": (1000, 1000), "kings": (1220, 343), "st_marys": (1487, 530),
    "old_hospital": (895, 182), "shop": (231, 103), "redkitchen": (3000, 1000), "office": (2000, 2000),
    "chess": (1000, 1000), "fire": (1000, 1000), "heads": (1000, 1000), "pumpkin": (1000, 1000),
    "stairs": (1000, 1000),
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
    assert (config.max_train_frames, config.max_test_frames) == PAPER_FRAMES[name]
    # Section 4.2: three sessions, early stopping in the last, the weights after it; "decay rate 0.99".
    assert (config.training_sessions, config.restore_best, config.eval_checkpoint) == (3, False, "latest")
    assert (config.optimizer.decay_rate, config.optimizer.decay_steps, config.optimizer.staircase) == (0.99, 0, True)
    config_check.check(config)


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


@pytest.mark.parametrize("name", sorted(PAPER_LAM))
def test_notebook_recipe_differs_from_the_paper_config_in_exactly_the_notebooks_settings(name):
    paper, book = importlib.import_module(f"configs.{name}").get_config(), notebook.get_config(name)
    config_check.check(book)
    differ = {k for k, v in config_check.flatten(book).items() if config_check.flatten(paper)[k] != v}
    indoor = paper.dataset.startswith("seven_scenes/")
    expected = {"channel_order", "preprocessing", "optimizer.decay_rate", "optimizer.decay_steps",
                "keep_partial_batch", "figure_rotor_convention"} | ({"early_stopping_patience"} if indoor else set())
    assert differ == expected
    assert (book.channel_order, book.preprocessing, book.keep_partial_batch) == ("bgr", "paper", True)
    assert (book.optimizer.decay_rate, book.optimizer.decay_steps, book.optimizer.staircase) == (0.9, 10000, True)
    assert book.early_stopping_patience == (10 if indoor else 20)
    assert (book.restore_best, book.eval_checkpoint, book.training_sessions) == (False, "latest", 3)


def test_reprojection_configs_keep_the_scene_head_and_switch_the_loss():
    kings, courtyard = reprojection.get_config("kings"), reprojection.get_config("courtyard")
    assert (kings.loss, kings.model.head, kings.lam) == ("reprojection", "paper", 200.0)
    assert (courtyard.loss, courtyard.dataset, courtyard.model.head) == ("reprojection", "synthetic_scene/courtyard",
                                                                        synthetic.get_config().model.head)
    assert reprojection.get_config("room").dataset == "synthetic_scene/room"
    for config in (kings, courtyard):
        config_check.check(config)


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
    from experiments.training import loop

    resolved = loop.resolve_config(config, steps_per_epoch=17)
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


def test_checkpoints_follow_epochs_by_default_and_steps_when_asked():
    from experiments.training import loop

    # 10 steps of 3 an epoch: every epoch end and the last step
    assert loop.checkpoint_steps(10, 3, 0, {6}) == {3, 6, 9, 10}
    # a tiny scene (3 steps an epoch) with checkpoint_every_steps=4: never at mere epoch ends
    assert loop.checkpoint_steps(10, 3, 4, {6}) == {4, 6, 8, 10}
    assert loop.checkpoint_steps(10, 3, 4, set()) == {4, 8, 10}
