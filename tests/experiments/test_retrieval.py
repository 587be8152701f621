"""``experiments.evaluation.retrieval`` on hand-made features and poses: cosine neighbours, the retrieved motors
(nearest, and the cga.mean of the k nearest), and the nearest-training-pose oracle."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import cga
from experiments.evaluation import retrieval


def test_neighbours_are_ranked_by_cosine_similarity_not_by_length():
    reference = np.array([[1.0, 0.0], [0.0, 1.0], [10.0, 1.0], [-1.0, 0.0]])
    queries = np.array([[2.0, 0.1], [0.0, -3.0]])
    index, similarity = retrieval.cosine_neighbours(reference, queries, k=2)
    np.testing.assert_array_equal(index, [[2, 0], [0, 3]])  # [10, 1] is nearest in angle to [2, 0.1]
    np.testing.assert_allclose(similarity[0, 0], (20.0 + 0.1) / (np.hypot(10, 1) * np.hypot(2, 0.1)))
    np.testing.assert_allclose(similarity[1], [0.0, 0.0])  # both orthogonal: the lower index first


def test_k_must_be_between_one_and_the_number_of_reference_frames():
    with pytest.raises(ValueError, match="expected 1 <= k <= 2"):
        retrieval.cosine_neighbours(np.eye(2), np.eye(2), k=3)
    with pytest.raises(ValueError, match="expected positive integers"):
        retrieval.parse_ks(["0"])
    assert retrieval.parse_ks(["5", 1, "1"]) == (1, 5)


@pytest.mark.slow
def test_k1_returns_the_nearest_label_and_k_gt_1_the_manifold_mean_of_the_k_labels():
    positions = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [5.0, 5.0, 5.0]])
    quaternions = np.array([[1.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
    motors = np.array(cga.motor_from_pose(jnp.asarray(positions), jnp.asarray(quaternions), 10.0).coeffs)
    motors[1] *= -1  # the same pose with the other sign: the mean must not care
    np.testing.assert_allclose(retrieval.retrieve_motors(motors, np.array([[2]])), motors[[2]])
    mean = retrieval.retrieve_motors(motors, np.array([[0, 1]]))
    position, quaternion = cga.pose_from_motor(jnp.asarray(mean), 10.0)
    # two poses with the same rotation half-way along the translation: the geodesic midpoint
    expected = np.asarray(cga.interpolate(jnp.asarray(motors[0]), cga.align(jnp.asarray(motors[1]),
                                                                            jnp.asarray(motors[0])), 0.5).coeffs)
    np.testing.assert_allclose(np.abs(mean[0] @ expected), 1.0, atol=1e-6)
    assert 0.49 < float(position[0, 0]) < 0.51 and np.allclose(np.abs(quaternion[0, 0]), 1.0, atol=1e-6)


def test_the_oracle_takes_the_training_frame_nearest_in_position():
    train_t = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0]])
    train_q = np.eye(4)[:3]
    t, q, index = retrieval.nearest_position_oracle(train_t, train_q, np.array([[9.0, 1.0, 0.0], [1.0, 4.0, 0.0]]))
    np.testing.assert_array_equal(index, [1, 0])
    np.testing.assert_array_equal(t, train_t[[1, 0]])
    np.testing.assert_array_equal(q, train_q[[1, 0]])
