"""Pose frames: KITTI camera poses are told from LiDAR poses, and a folder or bag of KITTI camera
poses needs its calib.txt (beside the poses or `calib=`), unless `frame=lidar` says otherwise."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from recordings import Frames, kitti_layout, sim_frames

from lcdbench.cli import cli
from lcdbench.datasets.folder import FolderDataset
from lcdbench.datasets.kitti import SIM_CALIB, KittiDataset, camera_to_lidar, lidar_to_camera, read_calib, read_poses
from lcdbench.datasets.pose_frames import check_pose_frame, looks_like_camera_frame
from lcdbench.datasets.poses import write_tum
from lcdbench.errors import ConfigError, DataError

REAL_FRAMES = (94, 95, 198, 199)


@pytest.fixture(scope="module")
def frames() -> Frames:
    return sim_frames(12)


def _planar_xy(n: int = 60, heading_rate: float = 0.05) -> np.ndarray:
    """LiDAR poses (z up) driving an arc in the x-y plane at 1 m a frame, heading along it."""
    yaw = heading_rate * np.arange(n)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 0], poses[:, 0, 1], poses[:, 1, 0], poses[:, 1, 1] = np.cos(yaw), -np.sin(yaw), np.sin(yaw), np.cos(yaw)
    poses[:, 0, 3] = np.cumsum(np.cos(yaw))
    poses[:, 1, 3] = np.cumsum(np.sin(yaw))
    poses[:, 2, 3] = 1.73 + 0.02 * np.sin(np.arange(n))
    return poses


@pytest.mark.parametrize("heading_rate", [0.0, 0.05, 0.2])
def test_planar_xy_lidar_poses_pass_and_their_camera_poses_do_not(heading_rate: float) -> None:
    lidar = _planar_xy(heading_rate=heading_rate)
    assert not looks_like_camera_frame(lidar)
    check_pose_frame("p.txt", lidar, calib_given=False)
    assert looks_like_camera_frame(lidar_to_camera(lidar, SIM_CALIB["Tr"]))


def test_real_kitti_camera_poses_are_camera_poses(kitti_root: Path) -> None:
    for f in sorted((kitti_root / "poses").glob("*.txt")):
        cam = read_poses(f)
        calib = kitti_root / "calib" / ("calib_00-02.txt" if f.stem <= "02" else "calib_04-12.txt")
        assert looks_like_camera_frame(cam), f.name
        assert looks_like_camera_frame(cam[:200]), f.name
        assert not looks_like_camera_frame(camera_to_lidar(cam, read_calib(calib)["Tr"])), f.name
        with pytest.raises(DataError, match=rf"{f.name}: .*camera poses.*calib="):
            check_pose_frame(f, cam, calib_given=False)
        check_pose_frame(f, cam, calib_given=True)
        check_pose_frame(f, cam, calib_given=False, frame="lidar")
        check_pose_frame(f, cam, calib_given=False, fmt="tum")  # TUM files are taken as given


def test_too_little_motion_is_not_judged() -> None:
    still = np.tile(np.eye(4), (5, 1, 1))
    still[:, 2, 3] = np.arange(5) * 0.1  # 0.4 m along z: camera-like, but too short to tell
    assert not looks_like_camera_frame(still)
    still[:, 2, 3] = np.arange(5) * 0.3
    assert looks_like_camera_frame(still)


def test_frame_camera_needs_a_calibration() -> None:
    with pytest.raises(DataError, match="p.txt: frame=camera needs .*calib="):
        check_pose_frame("p.txt", _planar_xy(), calib_given=False, frame="camera")
    check_pose_frame("p.txt", _planar_xy(), calib_given=True, frame="camera")


# -- folders ------------------------------------------------------------------------------
def _camera_folder(root: Path, kitti: Path) -> Path:
    """A folder of the KITTI layout's scans with its camera poses and times, without calib.txt."""
    root.mkdir(parents=True)
    for f in sorted((kitti / "sequences/00/velodyne").glob("*.bin")):
        os.symlink(f.resolve(), root / f.name)
    (root / "poses.txt").write_text((kitti / "poses/00.txt").read_text())
    (root / "times.txt").write_text((kitti / "sequences/00/times.txt").read_text())
    return root


def _real_layout(kitti: Path, root: Path) -> Path:
    """Four real KITTI frames in the KITTI layout under root (symlinks and copies in tmp only)."""
    vel = root / "sequences/00/velodyne"
    vel.mkdir(parents=True)
    for k, f in enumerate(REAL_FRAMES):
        os.symlink(kitti / f"sequences/00/velodyne/{f:06d}.bin", vel / f"{k:06d}.bin")
    (root / "sequences/00/calib.txt").write_text((kitti / "calib/calib_00-02.txt").read_text())
    poses = (kitti / "poses/00.txt").read_text().splitlines()
    times = (kitti / "times/00.txt").read_text().splitlines()
    (root / "poses").mkdir()
    (root / "poses/00.txt").write_text("".join(poses[f] + "\n" for f in REAL_FRAMES))
    (root / "sequences/00/times.txt").write_text("".join(times[f] + "\n" for f in REAL_FRAMES))
    return root


def _cli_run(spec: str, out: Path):
    return CliRunner().invoke(cli, ["run", "-d", "sad", "-p", "T1_R1", "--dataset", spec, "-o", str(out)])


@pytest.fixture(params=["simulated", "real"])
def layout(request: pytest.FixtureRequest, frames: Frames, tmp_path: Path) -> Path:
    """A KITTI layout (camera poses, calib.txt) of simulated or of real KITTI frames."""
    if request.param == "real":
        return _real_layout(request.getfixturevalue("kitti_root"), tmp_path / "kitti")
    few = Frames("00", [s[:500] for s in frames.scans], frames.poses, frames.times)
    return kitti_layout(tmp_path / "kitti", few)


def test_camera_poses_without_calib_are_a_one_line_error(layout: Path, tmp_path: Path) -> None:
    d = _camera_folder(tmp_path / "d", layout)
    r = _cli_run(f"folder:{d}", tmp_path / "out")
    assert r.exit_code == 2, r.output
    assert len(r.output.strip().splitlines()) == 1, r.output
    assert f"{d / 'poses.txt'}: " in r.output and "calib=" in r.output and "frame=lidar" in r.output
    assert not (tmp_path / "out").exists()


def test_calib_beside_the_poses_gives_the_kitti_readers_poses(layout: Path, tmp_path: Path) -> None:
    d = _camera_folder(tmp_path / "d", layout)
    (d / "calib.txt").write_text((layout / "sequences/00/calib.txt").read_text())
    ref = KittiDataset(str(layout)).open("00")
    seq = FolderDataset(str(d)).open("d")
    np.testing.assert_allclose(seq.poses, ref.poses, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(seq.times, ref.times)
    assert seq.notes["calib"] == str(d / "calib.txt")
    assert seq.identity() != FolderDataset(f"{d},frame=lidar").open("d").identity()
    # the same as naming it, from another folder
    (d / "calib.txt").rename(tmp_path / "elsewhere.txt")
    np.testing.assert_allclose(FolderDataset(f"{d},calib={tmp_path / 'elsewhere.txt'}").open("d").poses, ref.poses,
                               rtol=0, atol=1e-9)


def test_frame_lidar_overrides_the_check(layout: Path, tmp_path: Path) -> None:
    d = _camera_folder(tmp_path / "d", layout)
    seq = FolderDataset(f"{d},frame=lidar").open("d")
    np.testing.assert_allclose(seq.poses, read_poses(d / "poses.txt"), rtol=0, atol=0)  # as given
    assert "calib" not in seq.notes
    (d / "calib.txt").write_text((layout / "sequences/00/calib.txt").read_text())
    np.testing.assert_allclose(FolderDataset(f"{d},frame=lidar").open("d").poses, read_poses(d / "poses.txt"))
    with pytest.raises(ConfigError, match="calib= and frame=lidar contradict"):
        FolderDataset(f"{d},frame=lidar,calib=calib.txt").open("d")


def test_frame_camera(frames: Frames, tmp_path: Path) -> None:
    few = Frames("00", [s[:500] for s in frames.scans], frames.poses, frames.times)
    d = _camera_folder(tmp_path / "d", kitti_layout(tmp_path / "kitti", few))
    r = _cli_run(f"folder:{d},frame=camera", tmp_path / "out")
    assert r.exit_code == 2 and "frame=camera needs" in r.output and "calib=" in r.output, r.output
    (d / "calib.txt").write_text((tmp_path / "kitti/sequences/00/calib.txt").read_text())
    np.testing.assert_allclose(FolderDataset(f"{d},frame=camera").open("d").poses, few.poses, rtol=0, atol=1e-9)
    r = _cli_run(f"folder:{d},frame=up", tmp_path / "out")
    assert r.exit_code == 2 and "frame must be one of auto, camera, lidar" in r.output, r.output


def test_tum_poses_are_taken_as_given(frames: Frames, tmp_path: Path) -> None:
    """A TUM file of camera poses, even with a calib.txt beside it, is read as it is."""
    few = Frames("00", [s[:500] for s in frames.scans], frames.poses, frames.times)
    d = _camera_folder(tmp_path / "d", kitti_layout(tmp_path / "kitti", few))
    cam = lidar_to_camera(few.poses, SIM_CALIB["Tr"])
    write_tum(d / "poses.txt", few.times, cam)
    (d / "calib.txt").write_text((tmp_path / "kitti/sequences/00/calib.txt").read_text())
    seq = FolderDataset(str(d)).open("d")
    np.testing.assert_allclose(seq.poses, cam, atol=1e-9)
    assert "calib" not in seq.notes


def test_a_bag_with_a_kitti_poses_file(frames: Frames, tmp_path: Path) -> None:
    pytest.importorskip("rosbags")
    from recordings import write_bag

    from lcdbench.datasets.poses import write_kitti
    from lcdbench.datasets.rosbag import RosbagDataset

    few = Frames("00", [s[:500] for s in frames.scans], frames.poses, frames.times)
    bag = write_bag(tmp_path / "drive.bag", few, ros=1, poses="none")
    write_kitti(tmp_path / "gt.txt", lidar_to_camera(few.poses, SIM_CALIB["Tr"]))
    with pytest.raises(DataError, match=r"gt.txt: .*camera poses.*calib="):
        RosbagDataset(f"{bag},poses=gt.txt").open("drive")
    lidar_view = RosbagDataset(f"{bag},poses=gt.txt,frame=lidar").open("drive")
    assert np.abs(lidar_view.poses - few.poses).max() > 0.01
    kitti_layout(tmp_path / "kitti", few)
    (tmp_path / "calib.txt").write_text((tmp_path / "kitti/sequences/00/calib.txt").read_text())
    seq = RosbagDataset(f"{bag},poses=gt.txt").open("drive")
    np.testing.assert_allclose(seq.poses, few.poses, rtol=0, atol=1e-9)
    assert seq.notes["calib"] == str(tmp_path / "calib.txt")
    with pytest.raises(ConfigError, match="frame= applies to poses=FILE only"):
        RosbagDataset(f"{bag},poses=odometry,frame=lidar").open("drive")
