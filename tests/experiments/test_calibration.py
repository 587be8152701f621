"""experiments.inference.calibration: split-conformal scales of the sigmas on synthetic frames with a known
error model, the finite-sample guarantee over every split, exclusions, scale invariance, the calibration
file, and the coverage keys of an uncertainty entry."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import scipy.stats

from configs import default
from datasets.synthetic_scene import trajectories
from experiments.evaluation import pipeline, uncertainty_metrics
from experiments.inference import calibration

LEVELS = tuple(default.get_config().calibration.levels)
COVERAGE_KEYS = {"coverage_position_68", "coverage_position_95", "coverage_rotation_68", "coverage_rotation_95"}


def _frames(n, c, rng):
    """Sigmas log-uniform in [0.01, 10]; position errors the norms of 3D Gaussians of RMS ``c * sigma``
    (chi-3), rotation errors ``sigma * |N(0, c)|``: ``c`` is the sigmas' miscalibration."""
    position_sigma = np.exp(rng.uniform(np.log(0.01), np.log(10.0), n))
    rotation_sigma = np.exp(rng.uniform(np.log(0.01), np.log(10.0), n))
    offsets = rng.normal(0.0, 1.0, (n, 3)) * (c * position_sigma / np.sqrt(3.0))[:, None]
    sigmas = {"position_sigma_m": position_sigma, "rotation_sigma_deg": rotation_sigma}
    errors = {"position_error_m": np.linalg.norm(offsets, axis=-1),
              "rotation_error_deg": rotation_sigma * np.abs(rng.normal(0.0, c, n))}
    return sigmas, errors


def _fit(sigmas, errors, estimator="tta", fitted_on="synthetic frames"):
    return calibration.fit(sigmas, errors, LEVELS, estimator=estimator, fitted_on=fitted_on)


@pytest.mark.parametrize("c", [0.3, 1.0, 2.0, 5.0])
def test_held_out_coverage_is_nominal_whatever_the_miscalibration(c):
    rng = np.random.default_rng(round(10 * c))
    fitted = _fit(*_frames(2000, c, rng))
    sigmas, errors = _frames(5000, c, rng)
    measured = calibration.coverage(fitted, sigmas, errors)
    assert set(measured) == COVERAGE_KEYS
    for metric in ("position", "rotation"):
        for level in LEVELS:
            assert measured[f"coverage_{metric}_{round(100 * level)}"] == pytest.approx(level, abs=0.03)
    # The raw sigmas as bounds cover what the error model says (chi-3 and half-normal shares within 1 sigma),
    # far from nominal when c != 1: so the check above can fail.
    raw = calibration.coverage({**fitted, "scales": dict.fromkeys(fitted["scales"], 1.0)}, sigmas, errors)
    expected = {"coverage_position_68": scipy.stats.chi.cdf(np.sqrt(3.0) / c, 3),
                "coverage_rotation_68": 2 * scipy.stats.norm.cdf(1.0 / c) - 1}
    for key, share in expected.items():
        assert raw[key] == pytest.approx(share, abs=0.03)
        assert c == 1.0 or abs(share - 0.68) > 0.1


@pytest.mark.parametrize("n", [9, 18, 19, 40, 99])
def test_the_average_coverage_over_every_split_is_at_least_the_level(n):
    """Exchangeable frames: over the n + 1 splits of one set of n + 1 frames into n calibration frames and
    one test frame, the share covered is exactly ceil((n + 1) alpha) / (n + 1) (at most 1), hence >= alpha."""
    rng = np.random.default_rng(n)
    sigmas, errors = _frames(n + 1, 1.7, rng)
    covered = {key: [] for key in COVERAGE_KEYS}
    for test in range(n + 1):
        rest = np.arange(n + 1) != test
        fitted = _fit({k: v[rest] for k, v in sigmas.items()}, {k: v[rest] for k, v in errors.items()})
        one = calibration.coverage(fitted, {k: v[[test]] for k, v in sigmas.items()},
                                   {k: v[[test]] for k, v in errors.items()})
        for key in COVERAGE_KEYS:
            covered[key].append(one[key])
    for key, hits in covered.items():
        level = int(key.rsplit("_", 1)[1]) / 100
        assert np.mean(hits) >= level
        assert np.mean(hits) == pytest.approx(min(math.ceil(round((n + 1) * level, 9)), n + 1) / (n + 1))


def test_the_scale_is_the_conformal_order_statistic_and_inf_without_enough_frames():
    scores = np.arange(1.0, 20.0)  # 19 frames, sigma 1: the scores are the errors
    sigmas = {"position_sigma_m": np.ones(19), "rotation_sigma_deg": np.full(19, 2.0)}
    errors = {"position_error_m": scores[::-1].copy(), "rotation_error_deg": 2.0 * scores}
    scales = _fit(sigmas, errors)["scales"]
    # (19 + 1) 0.95 = 19: the largest score; (19 + 1) 0.68 = 13.6 -> the 14th smallest.
    assert scales == {"position_68": 14.0, "position_95": 19.0, "rotation_68": 14.0, "rotation_95": 19.0}
    fewer = _fit({k: v[:18] for k, v in sigmas.items()}, {k: v[:18] for k, v in errors.items()})["scales"]
    assert fewer["position_95"] == math.inf and fewer["rotation_68"] == 13.0  # ceil(19 * 0.95) = 19 > 18


def test_unusable_frames_are_excluded_and_counted():
    sigmas, errors = _frames(100, 1.0, np.random.default_rng(3))
    clean = _fit(sigmas, errors)
    dirty_sigmas = {k: np.concatenate([v, [1.0, 1.0, 1.0, 1.0]]) for k, v in sigmas.items()}
    dirty_errors = {k: np.concatenate([v, [1.0, 1.0, 1.0, 1.0]]) for k, v in errors.items()}
    dirty_sigmas["position_sigma_m"][-4] = np.nan
    dirty_sigmas["rotation_sigma_deg"][-3] = 0.0
    dirty_sigmas["position_sigma_m"][-2] = -1.0
    dirty_errors["rotation_error_deg"][-1] = np.inf
    dirty = _fit(dirty_sigmas, dirty_errors)
    assert (dirty["num_frames"], dirty["num_excluded"]) == (100, 4)
    assert (clean["num_frames"], clean["num_excluded"]) == (100, 0)
    assert dirty["scales"] == clean["scales"]
    assert calibration.coverage(dirty, dirty_sigmas, dirty_errors) == calibration.coverage(clean, sigmas, errors)
    assert np.isnan(calibration.bounds(dirty, dirty_sigmas)["position_bound_68_m"][-4])
    with pytest.raises(ValueError, match="no frame has a finite positive sigma"):
        _fit({k: np.full(100, np.nan) for k in sigmas}, errors)
    with pytest.raises(ValueError, match=r"expected \(N,\) arrays of one length"):
        _fit({k: v[:3] for k, v in sigmas.items()}, errors)


def test_scaling_the_sigmas_divides_the_scales_and_keeps_bounds_and_coverage():
    rng = np.random.default_rng(4)
    sigmas, errors = _frames(500, 2.0, rng)
    test_sigmas, test_errors = _frames(300, 2.0, rng)
    k = 7.5
    times = lambda s: {key: k * v for key, v in s.items()}  # noqa: E731
    fitted, scaled = _fit(sigmas, errors), _fit(times(sigmas), errors)
    for key, s in fitted["scales"].items():
        assert scaled["scales"][key] == pytest.approx(s / k, rel=1e-12)
    assert calibration.coverage(scaled, times(test_sigmas), test_errors) == calibration.coverage(
        fitted, test_sigmas, test_errors)
    bounds = calibration.bounds(fitted, test_sigmas)
    assert set(bounds) == {"position_bound_68_m", "position_bound_95_m", "rotation_bound_68_deg",
                           "rotation_bound_95_deg"}
    for key, b in calibration.bounds(scaled, times(test_sigmas)).items():
        np.testing.assert_allclose(b, bounds[key], rtol=1e-12)
    for key, b in calibration.bounds(fitted, times(test_sigmas)).items():  # linear in sigma
        np.testing.assert_allclose(b, k * bounds[key], rtol=1e-12)
    np.testing.assert_allclose(bounds["rotation_bound_95_deg"],
                               fitted["scales"]["rotation_95"] * test_sigmas["rotation_sigma_deg"], rtol=1e-15)


def test_the_coverage_interval_is_wilsons():
    hits = np.arange(200) % 10 < 7  # 140 of 200
    low, high = calibration.coverage_interval(hits)
    n, p, z = 200, 0.7, scipy.stats.norm.ppf(0.975)
    centre = (p + z**2 / (2 * n)) / (1 + z**2 / n)
    half = z / (1 + z**2 / n) * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2))
    assert (low, high) == pytest.approx((centre - half, centre + half), abs=1e-12)


def test_context_keys_are_sorted_and_tell_contexts_apart():
    key = calibration.context_key("tta", tta=5, checkpoint=1200, members=["a", "b"])
    assert key == calibration.context_key("tta", members=("a", "b"), checkpoint=1200, tta=5)
    assert key == 'tta[checkpoint=1200,members=["a", "b"],tta=5]'
    assert key != calibration.context_key("tta", tta=3, checkpoint=1200, members=["a", "b"])
    assert calibration.context_key("ensemble", checkpoint="1200") != calibration.context_key("ensemble", checkpoint=1200)
    with pytest.raises(ValueError, match="unknown estimator"):
        calibration.context_key("dropout")


def test_store_and_load_round_trip_two_keys_in_one_file(tmp_path):
    path = calibration.file_in(str(tmp_path))
    sigmas, errors = _frames(30, 1.0, np.random.default_rng(5))
    tta = _fit(sigmas, errors, "tta", "validation split, 30 frames, tta=5")
    ensemble = _fit({k: v[:10] for k, v in sigmas.items()}, {k: v[:10] for k, v in errors.items()}, "ensemble")
    assert ensemble["scales"]["position_95"] == math.inf  # ceil(11 * 0.95) = 11 > 10
    tta_key, ensemble_key = calibration.context_key("tta", tta=5), calibration.context_key("ensemble", members=2)
    assert calibration.load(path, tta_key) is None  # no file yet
    calibration.store(path, tta_key, tta)
    calibration.store(path, ensemble_key, ensemble)
    assert calibration.load(path, tta_key) == tta and calibration.load(path, ensemble_key) == ensemble
    assert calibration.load(path, calibration.context_key("tta", tta=3)) is None
    refit = _fit(sigmas, errors, "tta", "refit")
    calibration.store(path, tta_key, refit)  # replaces its own key only
    assert calibration.load(path, tta_key) == refit and calibration.load(path, ensemble_key) == ensemble
    with open(path) as f:
        content = json.load(f)
    assert content["kind"] == calibration.KIND and set(content["entries"]) == {tta_key, ensemble_key}
    assert [p.name for p in tmp_path.iterdir()] == [calibration.FILENAME]  # no temporary file left
    with pytest.raises(ValueError, match="is of estimator 'tta'"):
        calibration.store(path, ensemble_key, tta)


@pytest.mark.parametrize("foreign", ['{"entries": {}, "position_68": 1.0}', "[1, 2]", "not json {"])
def test_a_file_that_is_not_a_calibration_file_is_refused_and_left_unchanged(tmp_path, foreign):
    path = tmp_path / calibration.FILENAME
    path.write_text(foreign)
    sigmas, errors = _frames(30, 1.0, np.random.default_rng(6))
    key = calibration.context_key("tta", tta=5)
    with pytest.raises(ValueError, match="is not a calibration file"):
        calibration.store(str(path), key, _fit(sigmas, errors))
    with pytest.raises(ValueError, match="is not a calibration file"):
        calibration.load(str(path), key)
    assert path.read_text() == foreign and [p.name for p in tmp_path.iterdir()] == [calibration.FILENAME]


def test_an_entry_with_a_calibration_adds_exactly_the_coverages_and_what_it_was_fitted_on():
    rng = np.random.default_rng(7)
    fitted = _fit(*_frames(400, 2.0, rng), fitted_on="validation split of synthetic_scene/courtyard, 400 frames")
    sigmas, errors = _frames(300, 2.0, rng)
    plain = uncertainty_metrics.entry("tta", sigmas, errors)
    calibrated = uncertainty_metrics.entry("tta", sigmas, errors, calibration=fitted)
    assert set(calibrated) - set(plain) == COVERAGE_KEYS | {"calibrated_on"}
    assert not (COVERAGE_KEYS | {"calibrated_on"}) & set(plain)
    assert {k: calibrated[k] for k in COVERAGE_KEYS} == calibration.coverage(fitted, sigmas, errors)
    assert calibrated["calibrated_on"] == ("split-conformal scales of position and rotation sigmas at 68/95 %, "
                                           "validation split of synthetic_scene/courtyard, 400 frames")
    assert {k: v for k, v in calibrated.items() if k not in COVERAGE_KEYS | {"calibrated_on"}} == plain
    learned = uncertainty_metrics.entry("learned", sigmas, errors, calibration={**fitted, "estimator": "learned"})
    assert set(learned["calibration"]) == set(uncertainty_metrics.entry("learned", sigmas, errors)["calibration"])
    with pytest.raises(ValueError, match="given the calibration of 'tta'"):
        uncertainty_metrics.entry("ensemble", sigmas, errors, calibration=fitted)

    report = uncertainty_metrics.report({"tta": sigmas, "ensemble": sigmas}, errors, calibrations={"tta": fitted})
    assert report["tta"] == calibrated and not COVERAGE_KEYS & set(report["ensemble"])
    columns = uncertainty_metrics.columns({"tta": sigmas, "ensemble": sigmas}, {"tta": fitted})
    assert list(columns) == ["tta_position_sigma_m", "tta_rotation_sigma_deg", "tta_position_bound_68_m",
                             "tta_position_bound_95_m", "tta_rotation_bound_68_deg", "tta_rotation_bound_95_deg",
                             "ensemble_position_sigma_m", "ensemble_rotation_sigma_deg"]
    np.testing.assert_allclose(columns["tta_position_bound_68_m"],
                               fitted["scales"]["position_68"] * sigmas["position_sigma_m"])
    with pytest.raises(ValueError, match="without their sigmas"):
        uncertainty_metrics.report({"tta": sigmas}, errors, calibrations={"ensemble": fitted})


# --- how far the calibration frames are from training (evaluate's calibration_distance) ------------------


def _walk_positions(sequences) -> np.ndarray:
    return np.concatenate([s.positions for s in sequences])


def test_the_nearest_training_distance_is_the_brute_force_one():
    rng = np.random.default_rng(0)
    train, queries = rng.normal(size=(300, 3)), rng.normal(size=(40, 3))
    brute = np.linalg.norm(queries[:, None] - train[None], axis=-1).min(axis=1)
    np.testing.assert_allclose(pipeline.nearest_training_distance(train, queries), brute, rtol=1e-12)


def test_the_calibration_distance_tells_a_reverse_walk_validation_from_one_made_like_test(caplog):
    """The full courtyard's walks (no rendering): the study's held-out walks keep their reverse walks in
    training and are about four times closer to it than the test walks, and evaluate warns; the dataset's
    own validation split (1.5.0) is as far from training as test, and it does not."""
    walks = trajectories.make_sequences(trajectories.COURTYARD)
    held_out = {"train_01", "train_04", "train_07"}
    train = _walk_positions([s for s in walks["train"] if s.name not in held_out])
    reverse = _walk_positions([s for s in walks["train"] if s.name in held_out])
    test = _walk_positions(walks["test"])
    ratio = default.get_config().calibration.distance_warning_ratio
    with caplog.at_level("WARNING"):
        found = pipeline.calibration_distance(train, reverse, test, "test", ratio)
    assert found["ratio"] > 3.0 and "will likely hold fewer frames" in caplog.text
    assert found["validation_median_m"] < 0.1 < 0.2 < found["evaluated_median_m"]
    caplog.clear()
    everything = _walk_positions(walks["train"])
    with caplog.at_level("WARNING"):
        alike = pipeline.calibration_distance(everything, _walk_positions(walks["validation"]), test, "test", ratio)
    assert 0.9 < alike["ratio"] < 1.1 and "will likely hold fewer frames" not in caplog.text
    assert pipeline.calibration_distance(everything, np.zeros((0, 3)), test, "test", ratio) is None


def test_the_frames_fingerprint_names_the_frames_whatever_their_order():
    paths, positions = ["a/1.jpg", "a/2.jpg", "b/1.jpg"], np.arange(9.0).reshape(3, 3)
    first = calibration.frames_fingerprint(paths, positions)
    assert first.startswith("3 frames, sha1 ") and len(first.split()[-1]) == 12
    assert calibration.frames_fingerprint(paths[::-1], positions[::-1]) == first
    moved = positions.copy()
    moved[1, 2] += 1e-3  # a millimetre
    assert calibration.frames_fingerprint(paths, moved) != first
    assert calibration.frames_fingerprint(paths[:2], positions[:2]) != first
    fitted = calibration.fit(*(2 * [{"position_sigma_m": np.ones(3), "rotation_sigma_deg": np.ones(3),
                                     "position_error_m": np.ones(3), "rotation_error_deg": np.ones(3)}]),
                             LEVELS, estimator="tta", fitted_on="three frames", frames=first)
    assert fitted["frames"] == first
    with pytest.raises(ValueError, match=r"2 paths but 3 positions"):
        calibration.frames_fingerprint(paths[:2], positions)
