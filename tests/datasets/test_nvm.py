"""reconstruction.nvm: parsing and cleaning on a hand-written file, and what the Cambridge builder stores."""

from __future__ import annotations

import pathlib
import sys

import numpy as np
import pytest

from datasets import frames, nvm
from datasets import points as points_lib
from datasets.cambridge_landmarks import dummy_data_generation

sys.path.insert(0, str(pathlib.Path(__file__).parent))  # test folders are not packages
import builder_harness  # noqa: E402

DUMMY = pathlib.Path(dummy_data_generation.DUMMY_DIR)
K = 128

# Camera 0 has a quaternion of norm 2, camera 2 a nan centre; point lines 10 (nan) and 11 (2e4 m) are outliers.
NVM = """NVM_V3

3
seq1/frame00001.jpg 1600 2 0 0 0 1 2 3 0.1 0
seq1/frame00002.jpg 1700 0 0 0 1 4 5 6 0 0
seq2/frame00001.jpg 1800 1 0 0 0 nan 0 0 0 0

5
1 2 3 255 0 0 2 0 0 10 10 1 0 -5 5
nan 0 0 0 0 0 1 0 1 0 0
20000 0 0 0 0 0 1 1 2 0 0
4 5 6 0 255 0 2 1 3 0 0 2 0 1 1
7 8 9 0 0 255 1 0 4 0 0
"""


def test_outlier_points_are_dropped_and_counted_with_their_lines():
    model = nvm.parse_nvm(NVM, file="x.nvm")
    np.testing.assert_array_equal(model.points, [[1, 2, 3], [4, 5, 6], [7, 8, 9]])
    np.testing.assert_array_equal(model.colors, [[255, 0, 0], [0, 255, 0], [0, 0, 255]])
    assert model.cleaning["num_points"] == 5 and model.cleaning["num_points_dropped"] == 2
    assert [(d["line"], d["reason"].split()[0]) for d in model.cleaning["points_dropped"]] == [(10, "non-finite"),
                                                                                                (11, "|X|")]


def test_cameras_are_cleaned_like_poses_non_unit_quaternion_normalised_nan_camera_dropped():
    model = nvm.parse_nvm(NVM, file="x.nvm")
    assert sorted(model.cameras) == [0, 1]
    cameras = model.cleaning["cameras"]
    assert cameras["num_renormalised_quaternions"] == 1 and cameras["num_dropped"] == 1
    assert cameras["dropped"][0]["line"] == 6
    # camera-to-world = conjugate of the file's world-to-camera quaternion, normalised, canonical sign.
    np.testing.assert_allclose(model.cameras[0].orientation, [1, 0, 0, 0])
    np.testing.assert_allclose(model.cameras[1].orientation, [0, 0, 0, 1])
    np.testing.assert_allclose(model.cameras[1].position, [4, 5, 6])
    assert model.cameras[1].focal == 1700.0


def test_observations_map_to_images_by_name_without_the_extension():
    by_image = nvm.parse_nvm(NVM, file="x.nvm").by_image()
    assert set(by_image) == {"seq1/frame00001", "seq1/frame00002"}  # the nan camera is gone
    assert nvm.image_key("seq1/frame00001.png") == nvm.image_key("seq1\\frame00001.jpg") == "seq1/frame00001"
    np.testing.assert_array_equal(by_image["seq1/frame00001"][1], [0, 2])  # file points 0 and 4
    np.testing.assert_array_equal(by_image["seq1/frame00002"][1], [0, 1])  # file points 0 and 3


@pytest.mark.parametrize("text, message", [
    ("NVM_V2\n", "line 1: expected the header 'NVM_V3'"),
    ("NVM_V3\n\n1\nseq1/a.jpg 1 1 0 0\n", "line 4: expected a camera line"),
    ("NVM_V3\n\n1\nseq1/a.jpg 1 1 0 0 0 0 0 0 0 0\n\n1\n1 2 3 0 0 0 2 0 0 0 0\n", "line 7: expected a point line"),
    ("NVM_V3\n\n1\nseq1/a.jpg 1 1 0 0 0 0 0 0 0 0\n\n1\n1 2 3 0 0 0 1 5 0 0 0\n", "line 7: expected camera indices"),
    ("NVM_V3\n\n2\nseq1/a.jpg 1 1 0 0 0 0 0 0 0 0\n", "ended before camera 1 of 2"),
])
def test_malformed_nvm_is_an_error_naming_file_and_line(text, message):
    with pytest.raises(ValueError, match="bad.nvm.*" + message.replace("(", r"\(").replace("'", ".")):
        nvm.parse_nvm(text, file="bad.nvm")


def _dummy_nvm_points(scene: str, camera: int) -> np.ndarray:
    """The finite, near points of the dummy nvm of ``scene`` observed by ``camera``, read line by line."""
    lines = (DUMMY / scene / "reconstruction.nvm").read_text().splitlines()
    count = int(lines[2])
    out = []
    for line in lines[3 + count + 2:]:
        tokens = line.split()
        if len(tokens) < 7:
            continue
        xyz = np.array(tokens[:3], float)
        if np.all(np.isfinite(xyz)) and np.linalg.norm(xyz) <= 1e4 and str(camera) in tokens[7::4]:
            out.append(xyz)
    return np.array(out)


@pytest.fixture(scope="module")
def shop_facade(tmp_path_factory):
    return builder_harness.preparer("cambridge_landmarks")("shop_facade", tmp_path_factory.mktemp("tfds"), DUMMY)


def test_cambridge_frames_store_the_points_their_camera_observes(shop_facade):
    example = builder_harness.examples(shop_facade, "train")["seq2/frame00001.png"]  # nvm camera 0
    expected = _dummy_nvm_points("ShopFacade", 0)
    assert len(expected) == 6 and example["points"].shape == (K, 3) and example["points"].dtype == np.float32
    np.testing.assert_array_equal(example["points_valid"], np.arange(K) < 6)
    np.testing.assert_allclose(example["points"][:6], expected, atol=1e-6)
    np.testing.assert_array_equal(example["points"][6:], 0.0)


def test_cambridge_intrinsics_scale_the_nvm_focal_to_the_stored_image(shop_facade):
    example = builder_harness.examples(shop_facade, "test")["seq1/frame00001.png"]
    # 16x9 frames with focal 14 px, stored at 455x256: fx = 14 * 455 / 16, fy = 14 * 256 / 9, centre.
    np.testing.assert_allclose(example["intrinsics"], [398.125, 398.2222222, 227.0, 127.5], rtol=1e-6)


def test_cambridge_frame_without_an_nvm_camera_stores_no_points_and_is_listed(shop_facade):
    example = builder_harness.examples(shop_facade, "train")["seq4/frame00100.png"]
    assert not example["points_valid"].any() and not example["points"].any()
    meta = shop_facade.info.metadata["points"]
    assert meta["frames_without_camera"] == {"train": ["seq4/frame00100.png"], "test": []}
    assert meta["num_points_dropped"] == 2 and meta["cameras"]["num_renormalised_quaternions"] == 1
    assert meta["fallback_focal_px"] == 14.0
    np.testing.assert_allclose(example["intrinsics"][:2], [398.125, 398.2222222], rtol=1e-6)


def test_cambridge_scene_cloud_is_the_cleaned_nvm_with_colours(shop_facade):
    cloud = points_lib.read_scene_points(shop_facade.data_path)
    assert cloud["points"].shape == (12, 3) and cloud["colors"].shape == (12, 3)  # 4 cameras x 3, outliers out
    assert shop_facade.info.metadata["points"]["num_scene_points"] == 12


def test_load_scene_points_reads_the_prepared_cloud(pipeline_config):
    cloud = points_lib.load_scene_points(frames.prepare(pipeline_config))
    lines = (pathlib.Path(pipeline_config.manual_dir) / "ShopFacade" / "reconstruction.nvm").read_text().splitlines()
    count = int(lines[2])
    rows = [np.array(l.split()[:3], float) for l in lines[3 + count + 2:] if len(l.split()) > 6]
    kept = [r for r in rows if np.all(np.isfinite(r)) and np.linalg.norm(r) <= 1e4]
    assert cloud.dtype == np.float64 and len(kept) == len(rows) - 2
    np.testing.assert_array_equal(cloud, np.array(kept))
