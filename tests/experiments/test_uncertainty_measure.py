"""``experiments.uncertainty_measure``'s runs (``experiments.studies.uncertainty.runs``): the loss study's network and selected motor recipe, fixed in
advance, with the learned variance switched on for one run only."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats

from configs.studies import losses as study_config
from experiments.core import config_check
from experiments.studies.losses import runner
from experiments.studies.uncertainty import runs as uncertainty_runs


def test_runs_are_the_studys_selected_motor_recipe(monkeypatch, tmp_path):
    monkeypatch.setattr(runner.Study, "scene_lam", lambda self, scene: 100.0)
    plain = uncertainty_runs.run_config("room", 1, 1000, False, str(tmp_path))
    learned = uncertainty_runs.run_config("room", 0, 1000, True, str(tmp_path))
    for config in (plain, learned):
        config_check.check(config)
        assert config.dataset == study_config.SCENES["room"]["dataset"] and config.loss == "motor_mse"
        assert (config.model.head, config.model.outputs, config.model.width) == ("baseline", "motor", 0.25)
        assert config.lam == 10.0 and config.optimizer.learning_rate == 3e-3
        assert config.num_train_steps == 1000 and config.optimizer.decay_steps == 750
        assert tuple(config.validation_sequences) == study_config.SCENES["room"]["validation_sequences"]
    assert (plain.seed, plain.model.uncertainty) == (1, "none")
    assert (learned.seed, learned.model.uncertainty) == (0, "motor_variance")
    own = uncertainty_runs.run_config("courtyard", 3, 6000, False, str(tmp_path), validation_split=True)
    config_check.check(own)
    assert own.validation_mode == "split" and tuple(own.validation_sequences) == ()
    assert own.dataset == "synthetic_scene/courtyard" and own.num_train_steps == 6000


def _columns(sigma, error, paths):
    return {"image_path": paths, "position_sigma": sigma, "position_error": error,
            "rotation_sigma": sigma, "rotation_error": error}


def test_spearman_intervals_tell_an_informative_sigma_from_noise():
    rng = np.random.default_rng(0)
    error = rng.exponential(size=300)
    paths = np.array([f"f{i}" for i in range(300)])
    columns = {"ensemble": _columns(error + rng.normal(0, 0.1, 300), error, paths),
               "tta": _columns(rng.uniform(size=300), error, paths)}
    out = uncertainty_runs.spearman_intervals(columns, samples=400)
    good = out["position"]["estimators"]["ensemble"]
    assert good["spearman"] == pytest.approx(scipy.stats.spearmanr(columns["ensemble"]["position_sigma"],
                                                                   error).statistic)
    assert good["ci95"][0] < good["spearman"] < good["ci95"][1]
    (pair,) = out["rotation"]["pairs"]
    assert (pair["a"], pair["b"]) == ("ensemble", "tta") and pair["ci95"][0] > 0 and pair["holm_significant"]
    assert pair["p"] == pytest.approx(2 / 401)
    columns["tta"]["image_path"] = paths[::-1]
    with pytest.raises(ValueError, match="not over the same frames"):
        uncertainty_runs.spearman_intervals(columns, samples=10)
