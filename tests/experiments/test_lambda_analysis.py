"""Lambda analysis: distortion of points moved through spherical space, coefficient sizes, the lam rule."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from configs import shop
from experiments.own_scene import lam_rule
from experiments.evaluation import baselines

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SHOP_TRAIN = os.path.join(REPO, "tests", "fixtures", "cambridge_landmarks", "ShopFacade", "dataset_train.txt")


@pytest.mark.slow
def test_distortion_vanishes_for_camera_at_origin_and_for_the_camera_centre():
    q = np.array([[0.9, 0.1, -0.3, 0.2]])
    q /= np.linalg.norm(q)
    # A camera at the world origin: the motor is a pure rotor, which moves points exactly.
    at_origin = lam_rule.distortion_and_coefficients(np.zeros((1, 3)), q, [1.0, 10.0], [5.0, 30.0])
    np.testing.assert_allclose(at_origin["distortion_median_m"], 0.0, atol=1e-9)
    # Depth 0 is the camera centre itself, which the translator maps exactly to t (T e4 T~ = up(t)).
    centre = lam_rule.distortion_and_coefficients(np.array([[30.0, -4.0, 2.0]]), q, [1.0, 10.0], [0.0])
    np.testing.assert_allclose(centre["distortion_median_m"], 0.0, atol=1e-9)


@pytest.mark.slow
def test_translation_coefficients_scale_like_t_over_lam():
    t = np.array([[3.0, 0.0, 0.0]])
    q = np.array([[1.0, 0.0, 0.0, 0.0]])
    result = lam_rule.distortion_and_coefficients(t, q, [1000.0], [10.0])
    coeff = dict(zip(result["coefficient_names"], result["coefficient_median_abs"][0]))
    # T_t = (lam + t e4)/sqrt(lam^2 + t^2): |e14| = 3/sqrt(1000^2 + 9).
    np.testing.assert_allclose(coeff["e14"], 3.0 / np.sqrt(1000.0**2 + 9.0), rtol=1e-9)
    np.testing.assert_allclose(coeff["1"], 1000.0 / np.sqrt(1000.0**2 + 9.0), rtol=1e-9)


@pytest.mark.slow
def test_shop_labels_distortion_matches_the_issue_scale_and_falls_with_lam(tmp_path):
    config = shop.get_config()
    result = lam_rule.run(config, str(tmp_path), SHOP_TRAIN)
    lams = result["lams"]
    at30 = np.asarray(result["distortion_median_m"])[:, result["depths"].index(30.0)]
    # Shop Facade at the paper's lam = 10: points 30 m away land about 13-15 m off their Euclidean image.
    assert 10.0 < at30[lams.index(10.0)] < 20.0
    assert at30[lams.index(200.0)] < 0.5
    assert np.all(np.diff(at30) <= 1e-12), "distortion must not grow with lam"
    rec = result["recommendation"]
    i = lams.index(rec["lam"])
    assert at30[i] <= 0.05 * 30.0 and (i == 0 or at30[i - 1] > 0.05 * 30.0)
    with open(tmp_path / "lambda_analysis.json") as f:
        assert json.load(f)["num_poses"] == len(baselines.read_cambridge_labels(SHOP_TRAIN)["position"]) == 231
    assert (tmp_path / "lambda_analysis.png").stat().st_size > 10_000


def test_up_images_lie_on_the_unit_sphere_and_stay_near_e4_for_large_lam():
    t = np.random.default_rng(0).normal(size=(50, 3)) * [20.0, 10.0, 1.0]
    images = lam_rule.up_images(t, [1.0, 10.0, 1000.0])
    assert images.shape == (3, 50, 4)
    np.testing.assert_allclose(np.linalg.norm(images, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(images[0, :, :3] / np.linalg.norm(images[0, :, :3], axis=-1, keepdims=True),
                               t / np.linalg.norm(t, axis=-1, keepdims=True), atol=1e-12)  # e1..e3 part along t
    assert np.all(images[2, :, 3] > 0.99) and np.median(images[0, :, 3]) < 0.0


def test_figure2_lams_are_the_grid_values_around_the_centre_and_the_config_lam():
    grid = (1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0)
    assert lam_rule.figure2_lams(grid, 50.0) == [5.0, 50.0, 500.0]
    assert lam_rule.figure2_lams(grid, 200.0, extra=10.0) == [10.0, 20.0, 200.0, 1000.0]
    assert lam_rule.figure2_lams(grid, 1.0, extra=3.0) == [1.0, 10.0]  # 3 is not a grid value


@pytest.mark.slow
def test_figure2_draws_a_planar_trace_on_the_sphere_and_wraps_it_more_for_small_lam(tmp_path):
    s = np.linspace(0.0, 6.0, 80)
    trace = np.stack([10.0 * np.cos(s), 4.0 * np.sin(s), np.zeros_like(s)], axis=-1) + [3.0, 0.0, 0.0]
    data = lam_rule.figure2(trace, [1.0, 10.0, 100.0], str(tmp_path / "f2.png"), "ellipse")
    assert data["lams"] == [1.0, 10.0, 100.0] and data["file"] == "f2.png"
    assert abs(data["max_off_sphere"]) < 1e-12
    # up(t) makes the angle 2 arctan(|t| / lam) with e4 on S^3: small lam wraps the trace round the sphere.
    radius = np.linalg.norm(trace, axis=-1).max()
    want = np.degrees(2 * np.arctan(radius / np.array([1.0, 10.0, 100.0])))
    np.testing.assert_allclose(data["max_angle_from_e4_deg"], want)
    assert np.all(np.diff(data["median_angle_from_e4_deg"]) < 0)
    assert (tmp_path / "f2.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_run_writes_figure2_and_its_lams_in_the_json(tmp_path):
    config = shop.get_config()
    config.lambda_analysis.lams = (1.0, 10.0, 100.0, 1000.0)
    config.lambda_analysis.depths = (30.0,)
    result = lam_rule.run(config, str(tmp_path), SHOP_TRAIN)
    centre = result["recommendation"]["lam"]
    assert result["figure2"]["lams"] == sorted({centre / 10, centre, centre * 10} & {1.0, 10.0, 100.0, 1000.0}
                                               | {config.lam})
    with open(tmp_path / "lambda_analysis.json") as f:
        assert json.load(f)["figure2"]["lams"] == result["figure2"]["lams"]
    assert (tmp_path / lam_rule.FIGURE2_FILE).stat().st_size > 10_000
