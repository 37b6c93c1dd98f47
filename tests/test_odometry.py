"""`poses=odometry`: KISS-ICP poses when a recording has no ground truth.

Stated tolerance: on 30 simulated frames (about 23 m of driving), the odometry's position stays
within 5 % of the distance travelled of the true relative position and its heading within
2 degrees; on two consecutive real KITTI scans the registered motion is within 0.1 m and
0.5 degrees of the ground truth's.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from recordings import Frames, sim_frames

pytest.importorskip("kiss_icp")

from lcdbench.cli import cli  # noqa: E402
from lcdbench.datasets.folder import FolderDataset  # noqa: E402
from lcdbench.datasets.odometry import GROUND_TRUTH_NOTE, run_kiss_icp  # noqa: E402

FRAMES = 30


def _yaw(T: np.ndarray) -> np.ndarray:
    return np.arctan2(T[..., 1, 0], T[..., 0, 0])


@pytest.fixture(scope="module")
def frames() -> Frames:
    return sim_frames(FRAMES)


def test_odometry_follows_the_true_motion(frames: Frames) -> None:
    odo = run_kiss_icp(frames, FRAMES)
    true = np.linalg.inv(frames.poses[0]) @ frames.poses
    travelled = np.linalg.norm(np.diff(true[:, :3, 3], axis=0), axis=1).sum()
    assert travelled > 15.0
    drift = np.linalg.norm(odo[:, :3, 3] - true[:, :3, 3], axis=1)
    assert drift.max() < 0.05 * travelled, (drift.max(), travelled)
    dyaw = np.angle(np.exp(1j * (_yaw(odo) - _yaw(true))))
    assert np.abs(dyaw).max() < np.deg2rad(2.0)


def test_odometry_on_real_kitti_scans(kitti_root: Path) -> None:
    from lcdbench.datasets.kitti import camera_to_lidar, read_bin, read_calib, read_poses

    scans = [read_bin(kitti_root / "sequences" / "00" / "velodyne" / f"{i:06d}.bin")[0] for i in (94, 95)]
    gt = camera_to_lidar(read_poses(kitti_root / "poses" / "00.txt")[[94, 95]],
                         read_calib(kitti_root / "calib" / "calib_00-02.txt")["Tr"])
    pair = Frames("00", scans, gt, np.array([0.0, 0.1]))
    odo = run_kiss_icp(pair, 2)
    rel_true = np.linalg.inv(gt[0]) @ gt[1]
    assert np.linalg.norm(rel_true[:3, 3]) > 0.3  # the car moves (0.47 m) between the two scans
    assert np.linalg.norm(odo[1][:3, 3] - rel_true[:3, 3]) < 0.1
    assert abs(_yaw(odo[1]) - _yaw(rel_true)) < np.deg2rad(0.5)


def test_folder_with_odometry_poses_says_it_is_not_ground_truth(frames: Frames, tmp_path: Path) -> None:
    from test_folder_dataset import write_folder

    few = Frames("00", frames.scans[:12], frames.poses[:12], frames.times[:12])
    folder = write_folder(tmp_path / "drive", few, ".bin", "kitti")
    (folder / "poses.txt").unlink()  # no ground truth at all
    seq = FolderDataset(f"{folder},poses=odometry").open("drive")
    assert seq.notes["ground_truth"] == GROUND_TRUTH_NOTE and "drift" in GROUND_TRUTH_NOTE
    first = seq.poses
    np.testing.assert_allclose(first[0], np.eye(4), atol=1e-9)  # the first scan's frame is the world
    # a second open reads the cached trajectory
    np.testing.assert_array_equal(FolderDataset(f"{folder},poses=odometry").open("drive").poses, first)
    r = CliRunner().invoke(cli, ["run", "-d", "sad", "-p", "T1_R1", "--matcher", "nearest",  # 12 frames: no SeqSLAM window
                                 "--dataset", f"folder:{folder},poses=odometry", "-o", str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    data = json.loads((tmp_path / "out" / "result.json").read_text())
    assert data["dataset_notes"]["drive"]["ground_truth"] == GROUND_TRUTH_NOTE
    assert data["dataset_notes"]["drive"]["pose_source"].startswith("odometry (KISS-ICP")
    rep = CliRunner().invoke(cli, ["report", str(tmp_path / "out"), "-o", str(tmp_path / "report" / "README.md")])
    assert rep.exit_code == 0, rep.output
    assert "POSES FROM ODOMETRY, NOT GROUND TRUTH" in (tmp_path / "report" / "README.md").read_text()
