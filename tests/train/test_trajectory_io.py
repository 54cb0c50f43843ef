"""prism.train.trajectory_io: TUM/KITTI files, quaternions, timestamp association."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from prism.core.errors import InputError, ShapeError
from prism.train import trajectory_io as tio
from tests.conftest import shared_data_dir

# The real sample files, wherever they are (../shared/data or $PRISM_SHARED_DATA); absent: tests skip.
EVO_DATA = (shared_data_dir() or Path("/nonexistent")) / "trajectories" / "evo"


def random_poses(rng, n):
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = tio.quat_to_matrix(rng.normal(size=(n, 4)))
    poses[:, :3, 3] = rng.normal(scale=10, size=(n, 3))
    return poses


# --- quaternions ----------------------------------------------------------------------------------


def test_quaternion_of_90_degrees_about_z_is_the_known_matrix():
    s = np.sqrt(0.5)
    rot = tio.quat_to_matrix([0.0, 0.0, s, s])
    np.testing.assert_allclose(rot, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_allclose(tio.matrix_to_quat(rot), [0, 0, s, s], atol=1e-15)


def test_quaternions_are_normalised_and_scalar_last():
    np.testing.assert_allclose(tio.quat_to_matrix([0, 0, 0, 5.0]), np.eye(3))
    with pytest.raises(ValueError):
        tio.quat_to_matrix([0, 0, 0, 0.0])
    with pytest.raises(ShapeError):
        tio.quat_to_matrix([1.0, 0, 0])


def test_matrix_quaternion_round_trip_in_every_branch():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(500, 4))
    # near-180-degree rotations (w ~ 0) exercise the x, y and z branches
    q[:20, 3] = 1e-9
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1
    back = tio.matrix_to_quat(tio.quat_to_matrix(q))
    same_sign = np.where(np.sum(back * q, axis=1, keepdims=True) < 0, -back, back)
    np.testing.assert_allclose(same_sign, q, atol=1e-12)
    assert np.all(back[:, 3] >= 0)
    np.testing.assert_allclose(np.linalg.norm(back, axis=1), 1.0, atol=1e-15)


# --- files --------------------------------------------------------------------------------------


def test_tum_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(1)
    poses = random_poses(rng, 30)
    stamps = 1305031102.0 + np.cumsum(rng.uniform(0.02, 0.04, 30))
    path = tmp_path / "est.txt"
    tio.write_tum(path, poses, stamps)
    traj = tio.read_tum(path)
    np.testing.assert_array_equal(traj.timestamps, stamps)
    np.testing.assert_allclose(traj.poses, poses, atol=1e-12)
    assert traj.source == str(path)


def test_tum_reader_skips_comments_and_blank_lines(tmp_path):
    path = tmp_path / "gt.txt"
    path.write_text("# header\n\n1.0 1 2 3 0 0 0 1\n   \n# mid\n2.0 4 5 6 0 0 1 0\n")
    traj = tio.read_tum(path)
    assert len(traj) == 2
    np.testing.assert_array_equal(traj.poses[1, :3, 3], [4, 5, 6])
    np.testing.assert_allclose(traj.poses[1, :3, :3], np.diag([-1.0, -1.0, 1.0]), atol=1e-15)


def test_kitti_round_trip_is_exact(tmp_path):
    poses = random_poses(np.random.default_rng(2), 12)
    path = tmp_path / "poses.txt"
    tio.write_kitti(path, poses)
    assert len(path.read_text().splitlines()[0].split()) == 12
    np.testing.assert_array_equal(tio.read_kitti(path).poses, poses)
    assert tio.read_kitti(path).timestamps is None


@pytest.mark.parametrize(
    "line, expected",
    [
        ("2.0 1 2 3 0 0 0", "expected 8 numbers"),
        ("2.0 1 2 x 0 0 0 1", "expected 8 numbers"),
        ("2.0 1 2 3 0 0 0 nan", "finite"),
        ("2.0 1 2 3 0 0 0 0", "unit quaternion"),
    ],
)
def test_bad_tum_line_is_an_input_error_naming_file_and_line(tmp_path, line, expected):
    path = tmp_path / "bad.txt"
    path.write_text(f"# c\n1.0 1 2 3 0 0 0 1\n{line}\n")
    with pytest.raises(InputError, match=expected) as info:
        tio.read_tum(path)
    assert info.value.source == f"{path}:3"


def test_bad_kitti_lines_are_input_errors(tmp_path):
    path = tmp_path / "bad.txt"
    path.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(InputError, match="expected 12 numbers") as info:
        tio.read_kitti(path)
    assert info.value.source == f"{path}:2"
    path.write_text("2 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(InputError, match="rotation"):
        tio.read_kitti(path)


def test_empty_or_missing_files_are_input_errors(tmp_path):
    empty = tmp_path / "empty.txt"
    empty.write_text("# only a comment\n")
    with pytest.raises(InputError, match="no poses"):
        tio.read_tum(empty)
    with pytest.raises(InputError, match="no poses"):
        tio.detect_format(empty)
    with pytest.raises(InputError, match="not found"):
        tio.read_kitti(tmp_path / "missing.txt")


def test_format_is_detected_from_the_field_count(tmp_path):
    tum, kitti, odd = tmp_path / "a.txt", tmp_path / "b.txt", tmp_path / "c.txt"
    tum.write_text("# x\n1.0 1 2 3 0 0 0 1\n")
    kitti.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    odd.write_text("1 2 3\n")
    assert tio.detect_format(tum) == "tum"
    assert tio.detect_format(kitti) == "kitti"
    with pytest.raises(InputError, match="8 fields"):
        tio.detect_format(odd)
    assert len(tio.read_trajectory(kitti)) == 1


def test_real_evo_files_read(tmp_path):
    if not EVO_DATA.is_dir():
        pytest.skip("evo test data absent")
    assert len(tio.read_kitti(EVO_DATA / "KITTI_00_gt.txt")) == 4541
    gt = tio.read_tum(EVO_DATA / "freiburg1_xyz-groundtruth.txt")
    assert tio.detect_format(EVO_DATA / "freiburg1_xyz-groundtruth.txt") == "tum"
    assert len(gt) == 3000


# --- association ---------------------------------------------------------------------------------


def test_association_takes_the_nearest_stamp_within_max_diff():
    ref = np.array([0.0, 0.25, 0.5, 0.75, 1.0])  # binary fractions: the tie below is exact
    est = np.array([0.0078125, 0.375, 0.75 - 0.0078125, 3.0])  # 0.375 is 0.125 from two stamps
    idx_ref, idx_est = tio.associate_indices(ref, est, max_diff=0.01)
    np.testing.assert_array_equal(idx_ref, [0, 3])
    np.testing.assert_array_equal(idx_est, [0, 2])
    idx_ref, idx_est = tio.associate_indices(ref, est, max_diff=0.125)
    np.testing.assert_array_equal(idx_ref, [0, 1, 3])  # the tie goes to the earlier stamp
    np.testing.assert_array_equal(idx_est, [0, 1, 2])
    # the shorter list is the query: swapped roles give the same pairs
    idx_est2, idx_ref2 = tio.associate_indices(est, ref, max_diff=0.125)
    np.testing.assert_array_equal(idx_ref2, [0, 1, 3])
    np.testing.assert_array_equal(idx_est2, [0, 1, 2])


def test_association_agrees_with_evo_on_jittered_stamps():
    pytest.importorskip("evo")
    from evo.core import sync
    from evo.core.trajectory import PoseTrajectory3D

    rng = np.random.default_rng(3)
    ref_stamps = np.arange(300) * 0.033 + rng.uniform(-0.002, 0.002, 300)
    est_stamps = np.sort(
        rng.choice(ref_stamps, 120, replace=False) + rng.uniform(-0.015, 0.015, 120)
    )
    poses_ref, poses_est = random_poses(rng, 300), random_poses(rng, 120)
    ours_ref, ours_est = tio.associate(
        tio.Trajectory(poses_ref, ref_stamps), tio.Trajectory(poses_est, est_stamps), max_diff=0.01
    )
    evo_ref, evo_est = sync.associate_trajectories(
        PoseTrajectory3D(poses_se3=list(poses_ref), timestamps=ref_stamps),
        PoseTrajectory3D(poses_se3=list(poses_est), timestamps=est_stamps),
        max_diff=0.01,
    )
    assert 0 < len(ours_ref) < 120
    np.testing.assert_array_equal(ours_ref.timestamps, evo_ref.timestamps)
    np.testing.assert_array_equal(ours_est.timestamps, evo_est.timestamps)
    np.testing.assert_allclose(ours_ref.poses, np.stack(evo_ref.poses_se3), atol=1e-12)


def test_real_tum_pair_associates_like_evo():
    if not EVO_DATA.is_dir():
        pytest.skip("evo test data absent")
    gt = tio.read_tum(EVO_DATA / "freiburg1_xyz-groundtruth.txt")
    est = tio.read_tum(EVO_DATA / "freiburg1_xyz-rgbdslam.txt")
    ref, traj = tio.associate(gt, est)
    assert len(ref) == len(traj) == 785  # evo_ape reports 785 of 788 with max_diff 0.01
    assert np.all(np.abs(ref.timestamps - traj.timestamps) <= 0.01)


def test_timestamps_that_do_not_associate_are_an_input_error():
    a = tio.Trajectory(np.tile(np.eye(4), (3, 1, 1)), [0.0, 1.0, 2.0], "gt.txt")
    b = tio.Trajectory(np.tile(np.eye(4), (3, 1, 1)), [100.0, 101.0, 102.0], "est.txt")
    with pytest.raises(InputError, match="no timestamp is within 0.01 s") as info:
        tio.associate(a, b)
    assert info.value.source == "est.txt"
    with pytest.raises(InputError, match="no timestamps"):
        tio.associate(a, tio.Trajectory(np.tile(np.eye(4), (3, 1, 1)), None, "k.txt"))


def test_a_repeated_timestamp_pairs_by_its_last_line_as_evo_does_in_the_longer_file():
    pytest.importorskip("evo")
    from evo.core import sync
    from evo.core.trajectory import PoseTrajectory3D

    rng = np.random.default_rng(7)
    ref_stamps = np.array([0.0, 0.1, 0.1, 0.2, 0.3, 0.4])  # lines 2 and 3 share 0.1 s
    est_stamps = np.array([0.0, 0.1, 0.2, 0.3])
    poses_ref, poses_est = random_poses(rng, 6), random_poses(rng, 4)
    ref = tio.Trajectory(poses_ref, ref_stamps, "ref.tum", np.arange(2, 8))
    np.testing.assert_array_equal(tio.repeated_timestamps(ref), [1])
    assert ref.line(1) == "ref.tum:3"
    ours_ref, ours_est = tio.associate(ref, tio.Trajectory(poses_est, est_stamps))
    evo_ref, evo_est = sync.associate_trajectories(
        PoseTrajectory3D(poses_se3=list(poses_ref), timestamps=ref_stamps),
        PoseTrajectory3D(poses_se3=list(poses_est), timestamps=est_stamps))
    np.testing.assert_allclose(ours_ref.poses, np.stack(evo_ref.poses_se3), atol=1e-12)
    np.testing.assert_array_equal(ours_ref.lines, [2, 4, 5, 6])  # line 3 (repeated by line 4) is left out
    # In the shorter file the repeat is left out too (evo would pair both lines with one pose).
    short = tio.Trajectory(poses_est, [0.0, 0.1, 0.1, 0.2], "est.tum")
    paired_ref, paired_est = tio.associate(tio.Trajectory(poses_ref, np.arange(6) * 0.1), short)
    np.testing.assert_array_equal(paired_est.timestamps, [0.0, 0.1, 0.2])
    np.testing.assert_allclose(paired_est.poses, poses_est[[0, 2, 3]])
