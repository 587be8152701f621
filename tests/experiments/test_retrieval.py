"""``experiments.evaluation.retrieval`` on hand-made features and poses: cosine neighbours, the retrieved motors
(nearest, and the cga.mean of the k nearest), and the nearest-training-pose oracle."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import cga
from configs import default
from datasets import frames, streams
from datasets.seven_scenes import dummy_data_generation as seven_scenes_dummy
from experiments.core import sharding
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


def test_a_bagged_member_retrieves_from_every_training_walk(tmp_path, monkeypatch):
    """A member of an ensemble bagged by walk trains on half the walks; its retrieval database and the
    oracle still hold every training frame, as the map and the mean-pose baseline do."""
    config = default.get_config()
    config.update(dataset="seven_scenes/chess", data_dir=str(tmp_path), manual_dir=str(seven_scenes_dummy.DUMMY_DIR),
                  validation_mode="sequences", validation_sequences=("seq-06",), image_size=16, eval_batch_size=4,
                  num_workers=0, position_normalization="center", train_sequence_share=0.5, lam=10.0)
    everything = frames.select_frames(config, "train", all_sequences=True)
    assert len(frames.select_frames(config, "train")) < len(everything)  # the member leaves a walk out
    references = []

    def neighbours(reference, queries, k):
        references.append(len(reference))
        return np.zeros((len(queries), k), np.int64), np.ones((len(queries), k))

    monkeypatch.setattr(retrieval, "make_feature_fn", lambda state: lambda images: images.reshape(images.shape[0], -1))
    monkeypatch.setattr(retrieval, "cosine_neighbours", neighbours)
    oracle = {}

    def summarize(name, motors, position, quaternion):
        oracle[name] = position
        return {}

    left_out = everything.take(np.flatnonzero(~np.isin(everything.image_path,
                                                       frames.select_frames(config, "train").image_path)))
    test = {"position": left_out.position, "features": np.ones((len(left_out), 16 * 16 * 3), np.float32)}
    retrieval.evaluate_retrieval(config, None, streams.training_normalization(config), sharding.make_mesh(), test,
                                 (1,), summarize)
    assert references == [len(everything)]
    np.testing.assert_allclose(oracle["nearest_training_pose_oracle"], left_out.position, atol=1e-9)
