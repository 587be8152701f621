"""Per-frame 3D points: sampling, intrinsics scaling, depth back-projection, and what 7-Scenes stores."""

from __future__ import annotations

import io
import pathlib
import sys

import numpy as np
from PIL import Image
import pytest

from datasets import points as points_lib
from datasets.seven_scenes import dummy_data_generation

sys.path.insert(0, str(pathlib.Path(__file__).parent))  # test folders are not packages
import builder_harness  # noqa: E402

DUMMY = pathlib.Path(dummy_data_generation.DUMMY_DIR)
K = 128


def _png16(depth) -> bytes:
    out = io.BytesIO()
    Image.fromarray(np.asarray(depth, np.uint16)).save(out, format="PNG")
    return out.getvalue()


def test_depth_png_back_projects_to_hand_computed_world_points_skipping_0_and_65535():
    depth = points_lib.read_depth_png(_png16([[0, 2000, 65535], [1000, 0, 0]]), where="d.png")
    # fx 2, fy 4, principal point (1, 1); camera-to-world: 90 degrees about z (x -> y, y -> -x), centre (1, 2, 3).
    q = [np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]
    pts, valid = points_lib.backproject_depth(depth, (2.0, 4.0, 1.0, 1.0), np.array([1.0, 2.0, 3.0]), q, k=4)
    # (u 1, v 0, 2 m) -> camera (0, -0.5, 2) -> world (1.5, 2, 5); (u 0, v 1, 1 m) -> (-0.5, 0, 1) -> (1, 1.5, 4).
    np.testing.assert_allclose(pts, [[1.5, 2.0, 5.0], [1.0, 1.5, 4.0], [0, 0, 0], [0, 0, 0]], atol=1e-6)
    np.testing.assert_array_equal(valid, [True, True, False, False])


def test_an_8_bit_depth_png_is_an_error_naming_the_file():
    with pytest.raises(ValueError, match=r"d\.png: expected a 16-bit single-channel depth PNG"):
        points_lib.read_depth_png(_rgb_png(), where="d.png")


def _rgb_png() -> bytes:
    out = io.BytesIO()
    Image.fromarray(np.zeros((2, 2, 3), np.uint8)).save(out, format="PNG")
    return out.getvalue()


def test_sample_is_evenly_spaced_distinct_and_padded_never_duplicated():
    np.testing.assert_array_equal(points_lib.sample_rows(10, 4), [0, 2, 5, 7])
    np.testing.assert_array_equal(points_lib.sample_rows(3, 4), [0, 1, 2])
    pts, valid = points_lib.pad_points(np.arange(9.0).reshape(3, 3), k=5)
    np.testing.assert_array_equal(pts[:3], np.arange(9.0).reshape(3, 3))
    np.testing.assert_array_equal(pts[3:], 0.0)
    np.testing.assert_array_equal(valid, [1, 1, 1, 0, 0])


def test_intrinsics_scaling_keeps_pixel_centres_and_the_image_centre():
    # 640x480 -> 320x240: pixel centre u maps to (u + 0.5) / 2 - 0.5; the centre (319.5, 239.5) to (159.5, 119.5).
    np.testing.assert_allclose(points_lib.scale_intrinsics((500, 600, 319.5, 239.5), (640, 480), (320, 240)),
                               [250, 300, 159.5, 119.5])
    np.testing.assert_allclose(points_lib.scale_intrinsics((585, 585, 320, 240), (640, 480), (341, 256)),
                               [585 * 341 / 640, 312.0, 320.5 * 341 / 640 - 0.5, 240.5 * 256 / 480 - 0.5], rtol=1e-6)


@pytest.fixture(scope="module")
def fire(tmp_path_factory):
    return builder_harness.preparer("seven_scenes")("fire", tmp_path_factory.mktemp("tfds"), DUMMY)


def test_seven_scenes_points_are_the_depth_map_back_projected_by_the_label_pose(fire):
    example = builder_harness.examples(fire, "test")["seq-03/frame-000001.color.png"]
    assert example["points_valid"].sum() == 8 * 6 - 2  # every pixel but the 0 and the 65535
    # First valid pixel in raster order: (u 1, v 0), depth 1000 + 10 + 3 + 1 mm, depth intrinsics at 8x6.
    f, cx, cy = 585 * 8 / 640, 320.5 * 8 / 640 - 0.5, 240.5 * 6 / 480 - 0.5
    z = 1.014
    camera = np.array([z * (1 - cx) / f, z * (0 - cy) / f, z])
    matrix = dummy_data_generation.pose_matrix(3, 1)
    np.testing.assert_allclose(example["points"][0], matrix[:3, :3] @ camera + matrix[:3, 3], atol=1e-5)
    # The stored intrinsics are the colour camera's (525 px, version 1.3.0), not the depth camera's above.
    np.testing.assert_allclose(example["intrinsics"], points_lib.scale_intrinsics(
        (525, 525, 320, 240), (640, 480), (341, 256)), rtol=1e-6)


def test_seven_scenes_scene_cloud_is_the_union_of_the_frames_samples(fire):
    cloud = points_lib.read_scene_points(fire.data_path)["points"]
    stored = [e["points"][e["points_valid"]] for split in ("train", "test")
              for e in builder_harness.examples(fire, split).values()]
    assert cloud.shape == (8 * 46, 3)
    np.testing.assert_allclose(np.sort(cloud, axis=0), np.sort(np.concatenate(stored), axis=0), atol=1e-6)
