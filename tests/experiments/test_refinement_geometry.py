"""The refinement's geometry and matching against independent forms: COLMAP's own pose conventions,
exact epipolar correspondences, and hand-made descriptors (no dataset, no network)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from experiments.refinement import features, geometry
from experiments.refinement import refine as refine_lib

import pycolmap  # noqa: E402  (installed with the test extra)


def random_poses(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    position = rng.uniform(-10, 10, (n, 3))
    quaternion = Rotation.random(n, random_state=seed).as_quat(canonical=True)[:, [3, 0, 1, 2]]
    return position, quaternion


def test_cam_from_world_is_colmaps_and_round_trips():
    position, quaternion = random_poses(5)
    r_cw, t = geometry.cam_from_world(position, quaternion)
    for k in range(5):
        rigid = pycolmap.Rigid3d(pycolmap.Rotation3d(r_cw[k]), t[k])
        np.testing.assert_allclose(rigid.inverse().translation, position[k], atol=1e-9)  # the centre
        back_position, back_quaternion = geometry.pose_from_cam_from_world(r_cw[k], t[k])
        np.testing.assert_allclose(back_position, position[k], atol=1e-9)
        assert abs(abs(np.dot(back_quaternion, quaternion[k])) - 1.0) < 1e-12
    # a world point in front of an OpenCV camera has positive depth: camera +z is the viewing direction
    axes = geometry.viewing_directions(quaternion)
    ahead = position + 3.0 * axes
    depth = np.einsum("nij,nj->ni", r_cw, ahead) + t
    np.testing.assert_allclose(depth, np.tile([0.0, 0.0, 3.0], (5, 1)), atol=1e-9)


def test_sampson_distance_is_zero_for_true_correspondences_and_grows_off_the_epipolar_line():
    rng = np.random.default_rng(1)
    position = np.array([[0.0, 0.0, 0.0], [1.0, 0.2, 0.1]])
    quaternion = np.array([[1.0, 0, 0, 0], Rotation.from_euler("y", 8, degrees=True).as_quat()[[3, 0, 1, 2]]])
    r_cw, t = geometry.cam_from_world(position, quaternion)
    k = geometry.calibration_matrix([400.0, 400.0, 227.0, 127.5])
    points = rng.uniform([-3, -2, 6], [3, 2, 12], (50, 3))

    def project(i):
        cam = points @ r_cw[i].T + t[i]
        uv = cam @ k.T
        return uv[:, :2] / uv[:, 2:]

    a, b = project(0), project(1)
    exact = geometry.sampson_distances(a, b, (r_cw[0], t[0]), (r_cw[1], t[1]), k, k)
    assert np.max(exact) < 1e-6
    shifted = b + np.array([0.0, 5.0])  # 5 px off, across a roughly horizontal epipolar line
    off = geometry.sampson_distances(a, shifted, (r_cw[0], t[0]), (r_cw[1], t[1]), k, k)
    assert np.median(off) > 2.0


def test_pose_distance_tells_views_of_one_place_from_opposite_views():
    centres = np.zeros((3, 3))
    directions = np.array([[1.0, 0, 0], [-1.0, 0, 0], [1.0, 0, 0]])
    centres[2] = [0.5, 0, 0]
    d = geometry.pose_distance(centres, directions, centres, directions, depth=10.0)
    np.testing.assert_allclose(d[0, 1], 20.0)  # same place, opposite ways: 2 depth apart
    np.testing.assert_allclose(d[0, 2], 1.0)  # 0.5 m apart, same way: twice the shift
    np.testing.assert_allclose(d, d.T)
    nearest = geometry.nearest_frames(np.array([[3.0, 1.0, 2.0, np.inf], [0.0, 5.0, np.inf, 4.0]]), 3)
    np.testing.assert_array_equal(nearest, [[1, 2, 0], [0, 3, 1]])


def test_matches_are_mutual_nearest_neighbours_that_pass_the_ratio_test():
    rng = np.random.default_rng(2)
    base = rng.uniform(0, 1, (20, 128)).astype(np.float32)
    base /= np.linalg.norm(base, axis=1, keepdims=True)
    a = np.clip(np.round(base * features.DESCRIPTOR_SCALE), 0, 255).astype(np.uint8)
    order = rng.permutation(20)
    noisy = base[order] + rng.normal(0, 0.005, base.shape)
    b = np.clip(np.round(noisy / np.linalg.norm(noisy, axis=1, keepdims=True) * features.DESCRIPTOR_SCALE), 0, 255)
    pairs = features.match(a, b.astype(np.uint8), ratio=0.8)
    assert len(pairs) == 20
    np.testing.assert_array_equal(order[pairs[:, 1]], pairs[:, 0])
    twins = np.concatenate([a[:1], a[:1]])  # two equally near candidates: ambiguous, refused by the ratio test
    assert len(features.match(a[:1], twins, ratio=0.8)) == 0
    assert features.match(a[:0], b.astype(np.uint8), 0.8).shape == (0, 2)


def test_query_intrinsics_scale_with_the_photo_or_come_from_the_map_or_name_the_flag():
    class FakeMap:
        def camera_of_size(self, width, height):
            return np.array([100.0, 100.0, 49.5, 29.5]) if (width, height) == (100, 60) else None

    given = np.array([400.0, 400.0, 199.5, 119.5])  # a 400 x 240 photo, centred principal point
    scaled = refine_lib.query_intrinsics(FakeMap(), (100, 60), given, (400, 240), "photo.png")
    np.testing.assert_allclose(scaled, [100.0, 100.0, 49.5, 29.5])  # still centred after the resize
    np.testing.assert_allclose(refine_lib.query_intrinsics(FakeMap(), (100, 60), None, (400, 240), "p"),
                               [100.0, 100.0, 49.5, 29.5])
    with pytest.raises(ValueError, match="photo.png.*--intrinsics"):
        refine_lib.query_intrinsics(FakeMap(), (90, 60), None, (300, 200), "photo.png")


def test_covariance_sigmas_propagate_to_the_camera_centre():
    position, quaternion = random_poses(1, seed=3)
    r_cw, t = geometry.cam_from_world(position, quaternion)
    covariance = np.diag([0.0, 0.0, 0.0, 0.01 ** 2, 0.02 ** 2, 0.0])  # translation only
    position_sigma, rotation_sigma = refine_lib._sigmas(r_cw[0], t[0], covariance)
    np.testing.assert_allclose(position_sigma, np.hypot(0.01, 0.02))  # c = -R^T t: a rotation keeps the norm
    assert rotation_sigma == 0.0
    rotation_only = np.diag([np.radians(1.0) ** 2, 0, 0, 0, 0, 0])
    _, degrees = refine_lib._sigmas(r_cw[0], t[0], rotation_only)
    np.testing.assert_allclose(degrees, 1.0)
