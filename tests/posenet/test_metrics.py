"""Standard and paper-compatible errors and their summaries, against hand-computed values."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import cga
from posenet import metrics

LAM = 10.0


def _quat_about_z(degrees):
    """(w, x, y, z) of a rotation by ``degrees`` about z."""
    h = np.radians(degrees) / 2
    return np.array([np.cos(h), 0.0, 0.0, np.sin(h)])


def _wxyz(rotation: Rotation) -> np.ndarray:
    x, y, z, w = rotation.as_quat()
    return np.array([w, x, y, z])


def _rotation(wxyz) -> Rotation:
    w, x, y, z = wxyz
    return Rotation.from_quat([x, y, z, w])


def test_position_error_is_euclidean_distance():
    np.testing.assert_allclose(metrics.position_error(jnp.array([[3.0, 4.0, 0.0]]), jnp.zeros((1, 3))), [5.0])


def test_rotation_error_of_ten_degrees_about_z_is_ten_degrees():
    q = _wxyz(Rotation.from_euler("xyz", [20, -35, 50], degrees=True))
    q_pred = _wxyz(Rotation.from_euler("xyz", [20, -35, 50], degrees=True) * Rotation.from_euler("z", 10, degrees=True))
    assert float(metrics.rotation_error(q_pred, q)) == pytest.approx(10.0, abs=1e-4)
    assert float(metrics.rotation_error(-q_pred, q)) == pytest.approx(10.0, abs=1e-4)  # q and -q: same rotation
    assert float(metrics.rotation_error(3.0 * q_pred, q)) == pytest.approx(10.0, abs=1e-4)  # normalised


def test_rotation_error_is_accurate_for_tiny_angles_and_bounded_by_180():
    q = jnp.asarray(_quat_about_z(0.0), jnp.float32)
    assert float(metrics.rotation_error(jnp.asarray(_quat_about_z(0.01), jnp.float32), q)) == pytest.approx(0.01, rel=1e-3)
    assert float(metrics.rotation_error(_quat_about_z(180.0), _quat_about_z(0.0))) == pytest.approx(180.0)
    assert float(metrics.rotation_error(_quat_about_z(270.0), _quat_about_z(0.0))) == pytest.approx(90.0)


@pytest.mark.slow
def test_paper_rotation_error_of_ten_degrees_about_z_is_five_degrees():
    position = np.array([[1.0, -2.0, 3.0]])
    q = _quat_about_z(30.0)[None]
    q_pred = _quat_about_z(40.0)[None]
    pred = cga.motor_from_pose(position, q_pred, LAM).coeffs
    for decode in ("ground_truth_norm", "exact"):
        err = metrics.paper_compatible_errors(pred, position, q, LAM, decode=decode)
        assert float(err["rotation"][0]) == pytest.approx(5.0, abs=1e-3)
        assert float(err["position"][0]) == pytest.approx(0.0, abs=1e-5)
    standard = metrics.rotation_error(cga.pose_from_motor(pred, LAM)[1], q)
    assert float(standard[0]) == pytest.approx(10.0, abs=1e-3)


def test_paper_rotation_error_has_no_double_cover_abs():
    # -M is the same pose: 0 degrees standard, but arccos(<R R^~>_0) = arccos(-1) = 180 in the notebook.
    position, q = np.array([[0.5, 0.0, -1.0]]), _quat_about_z(10.0)[None]
    pred = -cga.motor_from_pose(position, q, LAM).coeffs
    err = metrics.paper_compatible_errors(pred, position, q, LAM)
    assert float(err["rotation"][0]) == pytest.approx(180.0, abs=1e-2)
    assert float(err["position"][0]) == pytest.approx(0.0, abs=1e-5)
    assert float(metrics.rotation_error(cga.pose_from_motor(pred, LAM)[1], q)[0]) == pytest.approx(0.0, abs=1e-2)


def test_paper_position_error_is_mean_of_absolute_axis_errors():
    position, q = np.array([[1.0, 2.0, 3.0]]), _quat_about_z(0.0)[None]
    offset = np.array([[0.3, 0.0, -0.6]])
    pred = cga.motor_from_pose(position + offset, q, LAM).coeffs
    exact = metrics.paper_compatible_errors(pred, position, q, LAM, decode="exact")
    assert float(exact["position"][0]) == pytest.approx(0.3, rel=1e-4)  # (0.3 + 0 + 0.6) / 3
    # The notebook's down1D scales the predicted point's vector part by the ground truth's
    # (lam^2 + |x|^2) / (2 lam) instead of its own: s' = s (lam^2 + |x|^2) / (lam^2 + |s|^2).
    s = (position + offset)[0]
    s_notebook = s * (LAM**2 + position[0] @ position[0]) / (LAM**2 + s @ s)
    gt_norm = metrics.paper_compatible_errors(pred, position, q, LAM, decode="ground_truth_norm")
    assert float(gt_norm["position"][0]) == pytest.approx(np.mean(np.abs(s_notebook - position[0])), rel=1e-4)


def test_paper_errors_normalise_the_prediction_by_the_scalar_part_of_m_mtilde():
    position, q = np.array([[1.0, 2.0, 3.0]]), _quat_about_z(20.0)[None]
    pred = cga.motor_from_pose(position, _quat_about_z(26.0)[None], LAM).coeffs
    base = metrics.paper_compatible_errors(pred, position, q, LAM)
    scaled = metrics.paper_compatible_errors(4.0 * pred, position, q, LAM)
    np.testing.assert_allclose(scaled["rotation"], base["rotation"], atol=1e-3)
    np.testing.assert_allclose(scaled["position"], base["position"], atol=1e-5)
    np.testing.assert_allclose(base["rotation"], 3.0, atol=1e-3)


@pytest.mark.slow
def test_notebook_rotor_map_gives_the_same_errors_when_labels_and_predictions_use_it():
    position = np.array([[1.0, 2.0, 3.0], [-4.0, 0.5, 1.0]])
    q = np.stack([_wxyz(Rotation.from_euler("xyz", e, degrees=True)) for e in ([10, 20, 30], [-40, 5, 70])])
    q_pred = np.stack([_wxyz(Rotation.from_euler("xyz", e, degrees=True)) for e in ([12, 20, 30], [-40, 9, 70])])
    t_pred = position + np.array([[0.1, -0.2, 0.0], [0.4, 0.0, 0.3]])
    ours = metrics.paper_compatible_errors(cga.motor_from_pose(t_pred, q_pred, LAM).coeffs, position, q, LAM)
    notebook_pred = (cga.translator(t_pred, LAM) @ cga.Motor(metrics.notebook_rotor_from_quaternion(q_pred))).coeffs
    theirs = metrics.paper_compatible_errors(notebook_pred, position, q, LAM, rotor_convention="notebook")
    np.testing.assert_allclose(theirs["rotation"], ours["rotation"], atol=1e-3)
    np.testing.assert_allclose(theirs["position"], ours["position"], atol=1e-5)
    # With the exact decoding, the notebook's rotation error is half the geodesic angle; with the
    # ground-truth-|x|^2 decoding the position error leaks into it (T_s is then not the true translator).
    exact = metrics.paper_compatible_errors(cga.motor_from_pose(t_pred, q_pred, LAM).coeffs, position, q, LAM,
                                            decode="exact")
    standard = np.degrees([(_rotation(a).inv() * _rotation(b)).magnitude() for a, b in zip(q, q_pred)])
    np.testing.assert_allclose(exact["rotation"], standard / 2, atol=1e-3)
    assert np.all(np.abs(ours["rotation"] - standard / 2) > 1e-3)


def test_notebook_rotor_map_is_w_plus_x_e13_plus_y_e23_plus_z_e12():
    coeffs = metrics.notebook_rotor_from_quaternion(jnp.array([0.1, 0.2, 0.3, 0.4]))
    names = cga.MOTOR_BLADE_NAMES
    got = {names[i]: float(coeffs[i]) for i in range(8) if coeffs[i] != 0}
    assert got == pytest.approx({names[0]: 0.1, "e13": 0.2, "e23": 0.3, "e12": 0.4})


def test_summary_statistics_and_threshold_shares():
    p = np.array([0.1, 0.3, 0.6, 6.0, 20.0])
    r = np.array([1.0, 3.0, 4.0, 9.0, 9.0])
    s = metrics.summarize(p, r)
    assert s["count"] == 5 and s["nonfinite"] == 0
    assert s["position_median"] == pytest.approx(0.6) and s["rotation_median"] == pytest.approx(4.0)
    assert s["position_mean"] == pytest.approx(27.0 / 5) and s["rotation_mean"] == pytest.approx(26.0 / 5)
    assert s["position_p25"] == pytest.approx(0.3) and s["position_p75"] == pytest.approx(6.0)
    assert s["rotation_p95"] == pytest.approx(9.0)
    assert s["within_0.25m_2deg"] == pytest.approx(1 / 5)
    assert s["within_0.5m_5deg"] == pytest.approx(2 / 5)
    assert s["within_5m_10deg"] == pytest.approx(3 / 5)
    assert s["within_10m_10deg"] == pytest.approx(4 / 5)


def test_summary_drops_padding_and_counts_failed_frames():
    p = np.array([0.1, np.nan, 0.2, 99.0])
    r = np.array([1.0, 1.0, np.inf, 99.0])
    s = metrics.summarize(p, r, mask=np.array([1, 1, 1, 0]))
    assert s["count"] == 3 and s["nonfinite"] == 2
    assert s["within_0.25m_2deg"] == pytest.approx(1 / 3)
    assert s["position_median"] == pytest.approx(0.2) and s["position_mean"] == np.inf
    assert s["rotation_p95"] == np.inf


def test_summary_rejects_mismatched_or_empty_input():
    with pytest.raises(ValueError, match="differ in length"):
        metrics.summarize(np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError, match="no frames"):
        metrics.summarize(np.zeros(2), np.zeros(2), mask=np.zeros(2))
