"""Label parsing and cleaning (datasets.labels): formats, conventions and every error message."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from datasets import labels, rotations

HEADER = "Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\n"
KW = dict(max_abs_position=1e4, unit_tolerance=1e-3)


def parse(body: str, drops=None, header: str = HEADER):
    return labels.parse_cambridge_labels(header + body, file="dataset_train.txt", drops=drops or labels.DropLog(), **KW)


def test_cambridge_line_gives_camera_centre_and_conjugated_quaternion():
    (record,) = parse("seq7/frame00039.png -13.182436 -18.442966 1.724784 0.678307 0.569025 -0.308146 0.348075\n")
    assert (record.image_path, record.sequence, record.frame) == ("seq7/frame00039.png", "seq7", 39)
    np.testing.assert_array_equal(record.position, [-13.182436, -18.442966, 1.724784])
    q = np.array([0.678307, -0.569025, 0.308146, -0.348075])
    np.testing.assert_allclose(record.orientation, q / np.linalg.norm(q), atol=1e-15)
    assert record.source == "dataset_train.txt:4"


def test_camera_to_world_rotation_maps_the_camera_axis_into_the_world():
    # World-to-camera R_wc from the file; camera-to-world must be its transpose: R_cw @ R_wc = I.
    (record,) = parse("seq1/frame00001.png 0 0 0 0.9 0.1 -0.3 0.3\n")
    file_q = np.array([0.9, 0.1, -0.3, 0.3]) / np.linalg.norm([0.9, 0.1, -0.3, 0.3])
    r_wc = Rotation.from_quat([*file_q[1:], file_q[0]]).as_matrix()
    w, x, y, z = record.orientation
    r_cw = Rotation.from_quat([x, y, z, w]).as_matrix()
    np.testing.assert_allclose(r_cw @ r_wc, np.eye(3), atol=1e-12)


def test_blank_lines_crlf_and_exponent_notation_are_accepted():
    records = parse("seq1/frame00001.png 1.0e+001 -2.5E-001 3 1 0 0 0\r\n\r\nseq1/frame00002.png 1 2 3 1 0 0 0\r\n")
    assert [r.frame for r in records] == [1, 2]
    np.testing.assert_allclose(records[0].position, [10.0, -0.25, 3.0])


def test_quaternions_are_normalised_counted_and_given_the_canonical_sign():
    drops = labels.DropLog()
    body = "".join(
        f"seq1/frame0000{i}.png 0 0 0 {wpqr}\n"
        for i, wpqr in enumerate(["0 0 1.045 0", "-2.01 0 0 0", "-0.6 0 0.8 0", "0 0 0 -1"], start=1)
    )
    a, b, c, d = parse(body, drops)
    np.testing.assert_allclose(a.orientation, [0, 0, 1, 0])  # conjugate (0, 0, -1.045, 0): w = 0, first non-zero > 0
    np.testing.assert_allclose(b.orientation, [1, 0, 0, 0])  # conjugate (-2.01, 0, 0, 0): w < 0 flips
    np.testing.assert_allclose(c.orientation, [0.6, 0, 0.8, 0])  # conjugate (-0.6, 0, -0.8, 0): w < 0 flips
    np.testing.assert_allclose(d.orientation, [0, 0, 0, 1])  # conjugate (0, 0, 0, 1): already canonical
    assert drops.renormalised == 2 and drops.max_quaternion_norm_error == pytest.approx(1.01)


@pytest.mark.parametrize(
    "line, reason",
    [
        ("seq1/frame00001.png 3e9 0 0 1 0 0 0", "|position| = 3e+09 m > 10000 m"),
        ("seq1/frame00001.png nan 0 0 1 0 0 0", "non-finite pose values"),
        ("seq1/frame00001.png 0 0 0 1 inf 0 0", "non-finite pose values"),
        ("seq1/frame00001.png 0 0 0 0 0 0 0", "zero quaternion"),
    ],
)
def test_bad_poses_are_dropped_with_file_line_and_reason(line, reason, caplog):
    drops = labels.DropLog()
    with caplog.at_level("WARNING"):
        assert parse(f"seq1/frame00002.png 0 0 0 1 0 0 0\n{line}\n", drops)[0].frame == 2
    (dropped,) = drops.dropped
    assert dropped["file"] == "dataset_train.txt" and dropped["line"] == 5
    assert reason in dropped["reason"]
    assert "dataset_train.txt line 5" in caplog.text
    assert drops.to_dict()["num_dropped"] == 1


@pytest.mark.parametrize(
    "body, message",
    [
        ("seq1/frame00001.png 1 2 3 1 0 0\n", r"dataset_train\.txt line 4: expected .* got 7 fields"),
        ("seq1/frame00001.png 1 2 3 1 0 0 0 9\n", r"dataset_train\.txt line 4: expected .* got 9 fields"),
        ("seq1/frame00001.png 1 2 x 1 0 0 0\n", r"dataset_train\.txt line 4: cannot parse numbers .*'x'"),
        ("frame00001.png 1 2 3 1 0 0 0\n", r"dataset_train\.txt line 4: expected an image path like seq1/frame00001"),
        ("seq1/frame.png 1 2 3 1 0 0 0\n", r"line 4: expected an image path like seq1/frame00001\.png, got 'seq1/frame"),
        (
            "seq1/frame00001.png 1 2 3 1 0 0 0\n\nseq1/frame00001.png 1 2 3 1 0 0 0\n",
            r"dataset_train\.txt line 6: image 'seq1/frame00001\.png' is already labelled on line 4",
        ),
    ],
)
def test_unparseable_lines_raise_naming_file_and_line(body, message):
    with pytest.raises(ValueError, match=message):
        parse(body)


def test_missing_header_is_an_error_naming_the_file():
    with pytest.raises(ValueError, match=r"dataset_train\.txt: expected the 3 header lines .*Visual Landmark"):
        parse("seq1/frame00001.png 1 2 3 1 0 0 0\n", header="")


def test_split_file_reads_whole_sequence_numbers():
    assert labels.parse_split_file("sequence3\nsequence12\n\nSequence14\n", file="TestSplit.txt") == {3: 1, 12: 2, 14: 4}


@pytest.mark.parametrize(
    "text, message",
    [
        ("sequence1\nsequence 2\n", r"TestSplit\.txt line 2: expected 'sequence<N>' \(e\.g\. sequence12\), got 'sequence 2'"),
        ("sequence4\nsequence4\n", r"TestSplit\.txt line 2: sequence 4 is listed twice \(first on line 1\)"),
        ("\n\n", r"TestSplit\.txt: expected at least one 'sequence<N>' line, the file is empty"),
    ],
)
def test_bad_split_files_raise_naming_file_and_line(text, message):
    with pytest.raises(ValueError, match=message):
        labels.parse_split_file(text, file="TestSplit.txt")


S = np.sqrt(0.5)


@pytest.mark.parametrize(
    "matrix, quaternion",
    [
        (np.eye(3), [1, 0, 0, 0]),
        ([[0, -1, 0], [1, 0, 0], [0, 0, 1]], [S, 0, 0, S]),  # +90 deg about z
        ([[1, 0, 0], [0, 0, 1], [0, -1, 0]], [S, -S, 0, 0]),  # -90 deg about x
        ([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], [0.5, -0.5, 0.5, -0.5]),  # 120 deg about (-1, 1, -1)
        ([[1, 0, 0], [0, -1, 0], [0, 0, -1]], [0, 1, 0, 0]),  # 180 deg about x
        ([[-1, 0, 0], [0, 1, 0], [0, 0, -1]], [0, 0, 1, 0]),  # 180 deg about y
        ([[-1, 0, 0], [0, 0, -1], [0, -1, 0]], [0, 0, S, -S]),  # 180 deg about (0, -1, 1): y > 0 decides
    ],
)
def test_quaternion_of_a_rotation_matrix_is_scalar_first_with_canonical_sign(matrix, quaternion):
    np.testing.assert_allclose(rotations.quaternion_from_matrix(matrix), quaternion, atol=1e-15)


def test_rotation_conversions_take_batches_and_keep_our_scalar_first_order():
    matrices = np.array([np.eye(3), [[0, -1, 0], [1, 0, 0], [0, 0, 1]]], np.float64)
    np.testing.assert_allclose(rotations.quaternion_from_matrix(matrices), [[1, 0, 0, 0], [S, 0, 0, S]], atol=1e-15)
    # (w, x, y, z) = 90 deg about z turns x into y; scaled and negated quaternions are the same rotation.
    for q in ([S, 0, 0, S], [-3 * S, 0, 0, -3 * S]):
        np.testing.assert_allclose(rotations.from_wxyz(q).apply([1.0, 0.0, 0.0]), [0, 1, 0], atol=1e-15)
        np.testing.assert_allclose(rotations.to_wxyz(rotations.from_wxyz(q)), [S, 0, 0, S], atol=1e-15)


def seven_scenes_pose(text: str, drops=None):
    return labels.parse_seven_scenes_pose(
        text, file="frame-000000.pose.txt", image_path="seq-01/frame-000000.color.png",
        drops=drops or labels.DropLog(), max_abs_position=1e4, orthogonality_tolerance=1e-2,
    )


def _official(value: float) -> str:
    mantissa, exponent = f"{value:.7e}".split("e")
    return f"{mantissa}e{int(exponent):+04d}"


def test_seven_scenes_pose_file_in_exponent_notation():
    matrix = np.eye(4)
    matrix[:3, :3] = Rotation.from_rotvec([0.01, -0.03, 0.02]).as_matrix()
    matrix[:3, 3] = [-0.044663385, 0.019521436, 0.1312542]
    text = "".join("\t".join(_official(v) for v in row) + "\t\n" for row in matrix)
    assert text.startswith("9.99") and "e-001" in text and "e+000" in text
    position, orientation = seven_scenes_pose(text)
    np.testing.assert_allclose(position, matrix[:3, 3], atol=1e-12)
    w, x, y, z = orientation
    np.testing.assert_allclose(Rotation.from_quat([x, y, z, w]).as_matrix(), matrix[:3, :3], atol=1e-7)


def test_seven_scenes_rotation_block_is_projected_on_the_nearest_rotation():
    # KinectFusion matrices are orthonormal only approximately; the quaternion is that of U V^T.
    rotation = Rotation.from_rotvec([0.3, -0.2, 0.1]).as_matrix()
    noisy = rotation + 1e-4 * np.random.default_rng(0).standard_normal((3, 3))
    text = "\n".join(" ".join(repr(float(v)) for v in row) for row in np.block([[noisy, np.ones((3, 1))], [np.eye(4)[3]]]))
    _, orientation = seven_scenes_pose(text)
    u, _, vt = np.linalg.svd(noisy)
    w, x, y, z = orientation
    np.testing.assert_allclose(Rotation.from_quat([x, y, z, w]).as_matrix(), u @ vt, atol=1e-12)


def test_seven_scenes_non_rotation_and_non_finite_poses_are_dropped():
    drops = labels.DropLog()
    assert seven_scenes_pose("2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", drops) is None
    assert seven_scenes_pose("1 0 0 nan\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", drops) is None
    assert seven_scenes_pose("-1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", drops) is None  # reflection
    reasons = [d["reason"] for d in drops.dropped]
    assert "not a rotation" in reasons[0] and "non-finite" in reasons[1] and "not a rotation" in reasons[2]
    assert all(d["file"] == "frame-000000.pose.txt" for d in drops.dropped)


@pytest.mark.parametrize(
    "text, message",
    [
        ("1 0 0 0\n0 1 0 0\n0 0 1 0\n", r"frame-000000\.pose\.txt: expected a 4x4 .* got rows of \[4, 4, 4\]"),
        ("1 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", r"got rows of \[3, 4, 4, 4\] numbers"),
        ("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 1 1\n", r"frame-000000\.pose\.txt line 4: expected '0 0 0 1'"),
        ("1 0 0 0\n0 1 0 0\n0 0 one 0\n0 0 0 1\n", r"frame-000000\.pose\.txt line 3: cannot parse numbers"),
    ],
)
def test_malformed_seven_scenes_pose_files_raise_naming_the_file(text, message):
    with pytest.raises(ValueError, match=message):
        seven_scenes_pose(text)


def test_natural_order_of_sequence_names():
    assert sorted(["seq10", "seq2", "seq1"], key=labels.natural_key) == ["seq1", "seq2", "seq10"]
    assert sorted(["seq-11", "seq-03", "seq-10"], key=labels.natural_key) == ["seq-03", "seq-10", "seq-11"]
    assert sorted(["img_west", "img", "img_east"], key=labels.natural_key) == ["img", "img_east", "img_west"]
