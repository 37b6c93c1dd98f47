"""Trajectory files (KITTI, TUM) and pairing poses with scans by timestamp."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lcdbench.datasets.poses import detect_format, pair_poses, read_trajectory, write_kitti, write_tum
from lcdbench.errors import DataError


def _yaw_pose(x: float, y: float, yaw: float) -> np.ndarray:
    T = np.eye(4)
    T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    T[:3, 3] = [x, y, 0.5]
    return T


def _traj(n: int = 5) -> np.ndarray:
    return np.stack([_yaw_pose(2.0 * i, -1.0 * i, 0.3 * i) for i in range(n)])


def test_kitti_and_tum_round_trip(tmp_path: Path) -> None:
    poses = _traj()
    write_kitti(tmp_path / "k.txt", poses)
    write_tum(tmp_path / "t.txt", 100.0 + np.arange(5) * 0.1, poses)
    assert detect_format(tmp_path / "k.txt") == "kitti" and detect_format(tmp_path / "t.txt") == "tum"
    k, t = read_trajectory(tmp_path / "k.txt"), read_trajectory(tmp_path / "t.txt")
    assert k.times is None and k.format == "kitti"
    np.testing.assert_array_equal(k.poses, poses)
    np.testing.assert_allclose(t.poses, poses, atol=1e-12)
    np.testing.assert_allclose(t.times, 100.0 + np.arange(5) * 0.1)


def test_tum_comments_and_unnormalised_quaternion(tmp_path: Path) -> None:
    (tmp_path / "t.txt").write_text("# timestamp tx ty tz qx qy qz qw\n1.0 1 2 3 0 0 0 1.0000001\n2.0 1 2 3 0 0 0 1\n")
    t = read_trajectory(tmp_path / "t.txt")
    np.testing.assert_allclose(t.poses[0, :3, 3], [1, 2, 3])
    np.testing.assert_allclose(t.poses[0, :3, :3], np.eye(3), atol=1e-6)


@pytest.mark.parametrize("text, message", [
    ("1 2 3 4 5\n", "t.txt:1: unknown pose format: 5 values"),
    ("1 0 0 0 0 0 0 1\n2 0 0 0 0 0 0\n", "t.txt:2: expected 8 values (tum), got 7"),
    ("1 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n", "t.txt:2: timestamps not increasing"),
    ("1 0 0 0 0 0 0 2\n", "t.txt:1: quaternion norm 2 is not 1"),
    ("1 0 0 0 0 0 nan 1\n", "t.txt:1: non-finite value"),
    ("# only a comment\n", "t.txt: empty poses file"),
])
def test_bad_files_name_file_and_line(tmp_path: Path, text: str, message: str) -> None:
    (tmp_path / "t.txt").write_text(text)
    with pytest.raises(DataError, match="^" + str(tmp_path).replace("\\", "/") + "/" + message.replace("(", r"\(").replace(")", r"\)")):
        read_trajectory(tmp_path / "t.txt")


def test_pairing_exact_interpolated_nearest_and_dropped() -> None:
    times = np.array([10.0, 10.1, 10.2, 10.3])
    poses = np.stack([_yaw_pose(0, 0, 0), _yaw_pose(1, 0, 0.2), _yaw_pose(2, 0, 0.4), _yaw_pose(3, 0, 0.6)])
    scans = np.array([9.5, 9.96, 10.1, 10.15, 10.32, 10.5])
    got, keep = pair_poses(scans, times, poses, tolerance_s=0.06)
    # 9.5 and 10.5: no pose within 0.06 s; 9.96 / 10.32: the nearest end pose; 10.1 exact; 10.15 halfway
    np.testing.assert_array_equal(keep, [1, 2, 3, 4])
    np.testing.assert_array_equal(got[0], poses[0])
    np.testing.assert_array_equal(got[1], poses[1])
    np.testing.assert_allclose(got[2][:3, 3], [1.5, 0, 0.5], atol=1e-12)
    np.testing.assert_allclose(got[2][:3, :3], _yaw_pose(0, 0, 0.3)[:3, :3], atol=1e-12)
    np.testing.assert_array_equal(got[3], poses[3])


def test_pairing_sparse_poses_take_the_nearest_not_a_far_interpolation() -> None:
    times = np.array([0.0, 1.0])
    poses = np.stack([_yaw_pose(0, 0, 0), _yaw_pose(10, 0, 0)])
    got, keep = pair_poses(np.array([0.05, 0.5, 0.97]), times, poses, tolerance_s=0.1)
    np.testing.assert_array_equal(keep, [0, 2])
    np.testing.assert_array_equal(got[0], poses[0])
    np.testing.assert_array_equal(got[1], poses[1])


def test_dense_poses_are_interpolated_in_rotation_too() -> None:
    t = np.linspace(0, 1, 101)
    poses = np.stack([_yaw_pose(5 * s, 0, 1.2 * s) for s in t])
    scans = np.array([0.123, 0.456, 0.789])
    got, keep = pair_poses(scans, t, poses)
    assert len(keep) == 3
    for s, T in zip(scans, got):
        np.testing.assert_allclose(T, _yaw_pose(5 * s, 0, 1.2 * s), atol=1e-9)
