"""The paper's point-cloud error in the evaluation reports: per-frame values, their summary, Figure 8."""

from __future__ import annotations

import logging

import jax
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import cga
from datasets import targets
from experiments.evaluation import plots
from experiments.evaluation import point_cloud


def _wxyz(rotation: Rotation) -> np.ndarray:
    xyzw = rotation.as_quat()
    return np.concatenate([xyzw[..., 3:], xyzw[..., :3]], axis=-1)


def _frames(n=5, k=6, lam=1.0e4, seed=0):
    """``n`` frames with ``k`` world points each (target space), ground-truth motors of random poses and,
    as the prediction, pure rotors (camera at the origin) that move points by a rotation exactly."""
    rng = np.random.default_rng(seed)
    gt_rot = Rotation.random(n, random_state=seed)
    pred_rot = Rotation.random(n, random_state=seed + 1)
    t = rng.normal(size=(n, 3))
    gt_q, pred_q = _wxyz(gt_rot), _wxyz(pred_rot)
    with jax.enable_x64(True):
        motor = np.asarray(cga.motor_from_pose(t, gt_q, lam).coeffs)
        rotor = np.asarray(cga.rotor_from_quaternion(pred_q).coeffs)
    pred = {
        "target_position": t,
        "orientation": gt_q,
        "motor": motor,
        "pred_motor": rotor,
        "pred_position": np.zeros((n, 3)),
        "points": rng.normal(size=(n, k, 3)),
        "points_valid": np.ones((n, k), np.float32),
        "image_path": np.array([f"seq1/frame{i:05d}.png" for i in range(n)], dtype=object),
    }
    pred["points_valid"][0, :2] = 0
    pred["points_valid"][2] = 0  # frame 2 observes no point
    return pred, gt_rot, pred_rot


def _hand_moved(pred, gt_rot, pred_rot, i):
    """Frame ``i``'s valid points moved by M (~ the world points themselves, lam >> |p|) and by the rotor
    of the prediction (exactly R^ R^T (p - t)), target space."""
    valid = pred["points_valid"][i] > 0
    p = pred["points"][i][valid]
    p_cam = gt_rot[i].inv().apply(p - pred["target_position"][i])
    return p, pred_rot[i].apply(p_cam)


@pytest.mark.slow
def test_moved_points_equal_the_euclidean_motion_for_a_rotor_and_the_points_for_the_true_motor():
    pred, gt_rot, pred_rot = _frames()
    by_gt, by_pred = point_cloud.moved_points(pred["points"], pred["target_position"], pred["orientation"],
                                              pred["pred_motor"], 1.0e4)
    for i in (0, 3):
        want_gt, want_pred = _hand_moved(pred, gt_rot, pred_rot, i)
        valid = pred["points_valid"][i] > 0
        np.testing.assert_allclose(by_pred[i][valid], want_pred, atol=1e-9)
        np.testing.assert_allclose(by_gt[i][valid], want_gt, atol=2e-3)  # 1D-Up distortion ~ |p|^2 / lam


@pytest.mark.slow
def test_the_camera_centre_is_moved_exactly_to_the_true_camera_centre_whatever_lam():
    pred, _, _ = _frames(lam=2.0)
    centre = pred["target_position"][:, None, :]
    by_gt, _ = point_cloud.moved_points(centre, pred["target_position"], pred["orientation"], pred["pred_motor"],
                                        2.0)
    np.testing.assert_allclose(by_gt, centre, atol=1e-9)


@pytest.mark.slow
def test_point_sq_error_is_the_mean_over_valid_points_and_nan_for_a_frame_without_points():
    pred, gt_rot, pred_rot = _frames()
    err = point_cloud.point_sq_errors(pred["points"], pred["points_valid"], pred["target_position"],
                                      pred["orientation"], pred["pred_motor"], 1.0e4)
    assert err.shape == (5,) and np.isnan(err[2]) and np.isfinite(np.delete(err, 2)).all()
    for i in (0, 1, 4):
        a, b = _hand_moved(pred, gt_rot, pred_rot, i)
        np.testing.assert_allclose(err[i], np.mean(np.sum((a - b) ** 2, axis=-1)), rtol=1e-3)


@pytest.mark.slow
def test_a_raw_network_motor_is_normalised_before_it_moves_points():
    pred, _, _ = _frames()
    args = (pred["points"], pred["points_valid"], pred["target_position"], pred["orientation"])
    np.testing.assert_allclose(point_cloud.point_sq_errors(*args, 3.0 * pred["pred_motor"], 1.0e4),
                               point_cloud.point_sq_errors(*args, pred["pred_motor"], 1.0e4), rtol=1e-9)


def test_median_frame_is_the_lower_middle_of_the_finite_values():
    assert point_cloud.median_frame(np.array([0.5, 0.1, np.nan, 0.3, 0.2])) == 4
    assert point_cloud.median_frame(np.array([3.0, np.nan, 1.0, 2.0])) == 3
    assert point_cloud.median_frame(np.array([np.nan, np.nan])) is None


def test_summary_reports_square_metres_and_counts_frames_without_points(caplog):
    err = np.array([1.0, 4.0, np.nan, 9.0, np.nan])
    with caplog.at_level(logging.WARNING):
        block = point_cloud.summary(err, scale=2.0, num_valid_points=np.array([3, 3, 0, 3, 5]))
    assert block["per_frame_m2"] == [4.0, 16.0, None, 36.0, None]
    assert block["median_m2"] == 16.0 and block["mean_m2"] == pytest.approx(56.0 / 3.0)
    assert block["median_rms_m"] == 4.0 and block["mean_rms_m"] == pytest.approx(4.0)
    assert (block["frames"], block["frames_without_points"], block["frames_nonfinite"]) == (3, 1, 1)
    assert "1 frame(s) without valid points" in caplog.text
    empty = point_cloud.summary(np.array([np.nan]), scale=1.0)
    assert empty["median_m2"] is None and empty["frames_without_points"] == 1


@pytest.mark.slow
def test_report_takes_eval_step_values_and_draws_the_median_frame_in_metres():
    pred, gt_rot, pred_rot = _frames()
    pred["point_sq_error"] = np.array([0.5, 0.1, np.nan, 0.3, 0.2])  # as eval_step gives them (target units^2)
    norm = targets.PositionNormalization(np.array([10.0, -5.0, 2.0]), 3.0)
    block, figure = point_cloud.report(pred, norm, 1.0e4, averaged=False, title="scene")
    assert block["source"] == "eval_step"
    np.testing.assert_allclose(block["median_m2"], 9.0 * np.median([0.5, 0.1, 0.3, 0.2]))
    assert block["frames"] == 4 and block["frames_without_points"] == 1
    fig8 = block["figure8"]
    assert fig8["frame_index"] == 4 and fig8["image_path"] == "seq1/frame00004.png"
    assert fig8["error_m2"] == pytest.approx(9.0 * 0.2) and fig8["num_points"] == 6
    want_gt, want_pred = _hand_moved(pred, gt_rot, pred_rot, 4)
    np.testing.assert_allclose(figure["by_pred"], want_pred * 3.0 + norm.mean, atol=1e-8)
    np.testing.assert_allclose(figure["by_gt"], want_gt * 3.0 + norm.mean, atol=6e-3)
    np.testing.assert_allclose(figure["cameras"][0], pred["target_position"][4] * 3.0 + norm.mean)
    assert "seq1/frame00004.png" in figure["title"] and "1.8 m²" in figure["title"]


@pytest.mark.slow
def test_report_recomputes_the_error_from_averaged_motors():
    pred, gt_rot, pred_rot = _frames()
    pred["point_sq_error"] = np.full(5, 123.0)  # the single-view values: stale once motors are averaged
    norm = targets.PositionNormalization(np.zeros(3), 2.0)
    block, _ = point_cloud.report(pred, norm, 1.0e4, averaged=True, title="scene")
    assert "averaged" in block["source"]
    got = np.array([np.nan if v is None else v for v in block["per_frame_m2"]])
    assert np.isnan(got[2])
    for i in (0, 1, 3, 4):
        a, b = _hand_moved(pred, gt_rot, pred_rot, i)
        np.testing.assert_allclose(got[i], 4.0 * np.mean(np.sum((a - b) ** 2, axis=-1)), rtol=1e-3)
    np.testing.assert_allclose(block["figure8"]["drawn_error_m2"], block["figure8"]["error_m2"], rtol=1e-9)


def test_report_omits_what_it_cannot_compute(caplog):
    pred, _, _ = _frames()
    norm = targets.PositionNormalization.identity()
    without = {k: v for k, v in pred.items() if k not in ("points", "points_valid")}
    assert point_cloud.report(without, norm, 1.0e4, averaged=False, title="s") == (None, None)
    without["point_sq_error"] = np.ones(5)
    with caplog.at_level(logging.WARNING):
        assert point_cloud.report(without, norm, 1.0e4, averaged=True, title="s") == (None, None)
    assert "point-cloud error omitted" in caplog.text
    block, figure = point_cloud.report(without, norm, 1.0e4, averaged=False, title="s")
    assert block["frames"] == 5 and figure is None and "figure8" not in block


@pytest.mark.slow
def test_figure8_is_written_with_the_other_figures(tmp_path):
    pred, _, _ = _frames()
    pred["point_sq_error"] = np.array([0.5, 0.1, np.nan, 0.3, 0.2])
    _, figure = point_cloud.report(pred, targets.PositionNormalization.identity(), 1.0e4, False, "s")
    rng = np.random.default_rng(3)
    gt = rng.normal(size=(10, 3))
    paths = plots.write_all(str(tmp_path), "s", gt, gt + 0.1, rng.normal(size=(10, 8)), rng.normal(size=(10, 8)),
                            rng.random(10), rng.random(10), figure)
    assert [p for p in paths if p.endswith("/" + plots.POINT_CLOUD_FIGURE)]
    with open(tmp_path / plots.POINT_CLOUD_FIGURE, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
