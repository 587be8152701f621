"""datasets.targets: the position normalisation and the motor labels (against the clifford oracle)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import motor_oracle
from datasets import targets


def _positions(n=50, seed=0):
    return np.random.default_rng(seed).normal([3.0, -2.0, 1.5], [10.0, 4.0, 0.5], size=(n, 3))


def test_center_scale_gives_zero_mean_and_unit_rms():
    positions = _positions()
    normalization = targets.PositionNormalization.from_positions(positions, "center_scale")
    encoded = normalization.encode(positions)
    np.testing.assert_allclose(encoded.mean(axis=0), 0.0, atol=1e-12)
    assert np.sqrt(np.mean(np.sum(encoded**2, axis=-1))) == pytest.approx(1.0)
    np.testing.assert_allclose(normalization.decode(encoded), positions, atol=1e-12)


def test_center_only_subtracts_the_centroid_and_none_is_the_identity():
    positions = _positions()
    center = targets.PositionNormalization.from_positions(positions, "center")
    assert center.scale == 1.0
    np.testing.assert_allclose(center.encode(positions), positions - positions.mean(axis=0), atol=1e-12)
    identity = targets.PositionNormalization.from_positions(positions, "none")
    np.testing.assert_array_equal(identity.encode(positions), positions)


def test_normalization_survives_json_and_compares_with_matches():
    normalization = targets.PositionNormalization.from_positions(_positions(), "center_scale")
    restored = targets.PositionNormalization.from_dict(json.loads(json.dumps(normalization.to_dict())))
    np.testing.assert_array_equal(restored.mean, normalization.mean)
    assert restored.scale == normalization.scale and restored.matches(normalization)
    assert targets.PositionNormalization.from_dict(json.dumps(normalization.to_dict())).matches(normalization)
    moved = targets.PositionNormalization(normalization.mean + 0.1, normalization.scale)
    assert not moved.matches(normalization)


def test_bad_normalization_mode_or_statistics_are_errors():
    with pytest.raises(ValueError, match=r"config.position_normalization: expected one of .*got 'median'"):
        targets.PositionNormalization.from_positions(_positions(), "median")
    with pytest.raises(ValueError, match=r"expected finite mean \(3,\) and scale > 0"):
        targets.PositionNormalization(np.zeros(3), 0.0)


def test_motor_labels_are_the_motors_of_the_normalised_poses():
    positions = _positions(12)
    xyzw = Rotation.random(12, random_state=3).as_quat()
    orientation = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=-1)
    normalization = targets.PositionNormalization.from_positions(positions, "center_scale")
    labels = targets.motor_labels(positions, orientation, 2.5, normalization)
    assert {k: (v.shape, v.dtype) for k, v in labels.items()} == {
        "motor": ((12, 8), np.float32), "target_position": ((12, 3), np.float32),
        "position": ((12, 3), np.float32), "orientation": ((12, 4), np.float32)}
    encoded = (positions - positions.mean(axis=0)) / normalization.scale
    np.testing.assert_allclose(labels["target_position"], encoded, atol=1e-6)
    for k in range(12):
        np.testing.assert_allclose(labels["motor"][k], motor_oracle.motor(encoded[k], orientation[k], 2.5), atol=2e-6)


def test_motor_labels_refuse_a_non_positive_lam():
    with pytest.raises(ValueError, match=r"non-finite motor labels for lam=0.0"):
        targets.motor_labels(_positions(3), np.tile([1.0, 0, 0, 0], (3, 1)), 0.0,
                             targets.PositionNormalization.identity())
