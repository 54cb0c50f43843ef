"""C3VD: poses (column-major, camera-to-world, mm), depth decoding, the paper's split, and the
real pose and calibration files."""

from __future__ import annotations

import numpy as np
import pytest

from prism.datasets.c3vd import read_poses, sequence_name, split_of
from prism.datasets.c3vd_depth import decode_depth
from prism.core.errors import InputError


def _pose_line(m: np.ndarray) -> str:
    return ",".join(repr(float(v)) for v in m.T.flatten())


def _rigid(angle: float, t) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    m = np.eye(4)
    m[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    m[:3, 3] = t
    return m


def test_pose_file_is_read_column_major(tmp_path):
    poses = [_rigid(0.1 * i, [i, 2.0 * i, -3.0]) for i in range(3)]
    path = tmp_path / "pose.txt"
    path.write_text("\n".join(_pose_line(p) for p in poses) + "\n")
    np.testing.assert_allclose(read_poses(path), np.stack(poses), atol=1e-15)


def test_pose_line_with_15_values_names_the_line(tmp_path):
    lines = [_pose_line(_rigid(0.0, [0, 0, i])) for i in range(5)]
    lines[3] = lines[3].rsplit(",", 1)[0]
    path = tmp_path / "pose.txt"
    path.write_text("\n".join(lines))
    with pytest.raises(InputError, match=r"pose.txt: line 4: 15 values, expected 16"):
        read_poses(path)


def test_row_major_pose_file_is_rejected_as_not_rigid(tmp_path):
    m = _rigid(0.3, [10.0, 20.0, 30.0])
    path = tmp_path / "pose.txt"
    path.write_text(",".join(repr(float(v)) for v in m.flatten()))  # row-major: translation in the last row
    with pytest.raises(InputError, match="line 1: not a rigid camera-to-world pose"):
        read_poses(path)


def test_depth_codes_0_and_65535_are_invalid_and_the_rest_scale_to_100_mm():
    code = np.array([[0, 1, 32768], [65534, 65535, 655]], np.uint16)
    depth = decode_depth(code)
    assert depth.dtype == np.float32
    np.testing.assert_allclose(depth, np.array([[0, 100 / 65535, 32768 * 100 / 65535],
                                                [65534 * 100 / 65535, 0, 655 * 100 / 65535]]), rtol=1e-6)
    with pytest.raises(InputError, match="16-bit"):
        decode_depth(code.astype(np.uint8))


@pytest.mark.parametrize("name, split", [
    ("cecum_t4_b", "test"), ("desc_t4_a", "test"), ("sigmoid_t3_b", "test"), ("trans_t4_b", "test"),
    ("cecum_t4_a", "val"), ("sigmoid_t3_a", "val"), ("trans_t4_a", "val"),
    ("cecum_t1_a", "train"), ("trans_t2_c", "train"),
    ("trans_t4_b_under_review", "test"), ("cecum_t4_a_under_review", "val"), ("sigmoid_t1_a_under_review", "train"),
])
def test_paper_split_of_each_sequence_including_older_names(name, split):
    assert split_of(name) == split


def test_older_names_map_to_the_same_sequence():
    assert sequence_name("desc_t4_a_under_review") == "desc_t4_a" and sequence_name("desc_t4_a") == "desc_t4_a"


def test_real_pose_file_is_276_rigid_camera_to_world_poses(shared_data):
    path = shared_data / "c3vd" / "cecum_t1_a" / "pose.txt"
    if not path.is_file():
        pytest.skip("real C3VD pose file absent")
    poses = read_poses(path)
    assert poses.shape == (276, 4, 4)
    rotations = poses[:, :3, :3]
    np.testing.assert_allclose(np.einsum("nji,njk->nik", rotations, rotations), np.broadcast_to(np.eye(3), (276, 3, 3)),
                               atol=1e-4)
    np.testing.assert_allclose(np.linalg.det(rotations), 1.0, atol=1e-4)
    np.testing.assert_array_equal(poses[:, 3], np.broadcast_to([0.0, 0.0, 0.0, 1.0], (276, 4)))
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    assert steps.max() < 3.0 and steps.mean() > 0.05  # the camera moves, by a few mm at most per frame
    # Row-major reading would put the translation in the last row, which is (0, 0, 0, 1) here.
    np.testing.assert_allclose(poses[0, :3, 3], [55.2977, 39.3949, -109.741])


def test_real_calibration_file_is_the_official_camera(shared_data):
    path = shared_data / "c3vd" / "calibration" / "cfhq190l_omnidirectional_values.txt"
    if not path.is_file():
        pytest.skip("real C3VD calibration absent")
    from prism.core.cameras import load_c3vd_calibration
    from prism.datasets.c3vd import C3VD_CAMERA

    camera = load_c3vd_calibration(path)
    for key in ("width", "height", "cx", "cy", "c", "d", "e"):
        assert getattr(camera, key) == pytest.approx(getattr(C3VD_CAMERA, key), abs=1e-9), key
    np.testing.assert_allclose(camera.poly, C3VD_CAMERA.poly, rtol=1e-12)
    assert camera.cx == pytest.approx(679.544839263292 - 1)  # the file is 1-based
