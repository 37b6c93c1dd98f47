"""The `kitti360` dataset (`--dataset kitti360:ROOT[,KEY=VALUE...]`), KITTI-360 (Liao et al.,
TPAMI 2022). kiss-icp has no KITTI-360 reader, so this one is lcdbench's own:

    ROOT/data_3d_raw/<seq>/velodyne_points/data/%010d.bin     float32 x, y, z, reflectance
    ROOT/data_3d_raw/<seq>/velodyne_points/timestamps.txt     one `YYYY-MM-DD HH:MM:SS.ns` a scan
    ROOT/data_poses/<seq>/poses.txt                           frame index, then the 3x4 row-major
                                                              GPS/IMU-to-world pose
    ROOT/calibration/calib_cam_to_pose.txt                    `image_00:` camera 0 -> GPS/IMU (3x4)
    ROOT/calibration/calib_cam_to_velo.txt                    camera 0 -> Velodyne (3x4)

The LiDAR's pose is T_world_imu @ T_imu_cam0 @ inv(T_velo_cam0) (the devkit's composition).
poses.txt does not list every frame: the scans it leaves out get no pose and are dropped and
counted (`unposed_scans`); a listed frame without its scan is an error.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DataError
from .kissicp import HDL64E, FieldDataset, FieldSequence, finish, need, read_datetimes
from .kitti import _lines, _numbers, homogeneous, read_bin
from .poses import MIN_COVERAGE


def read_frame_poses(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """poses.txt as (frame indices (n,), (n, 4, 4) poses)."""
    rows = [_numbers(path, ln, k, 13) for k, ln in _lines(path, "KITTI-360 poses file")]
    if not rows:
        raise DataError(f"{path}: no poses")
    arr = np.array(rows)
    frames = arr[:, 0]
    if np.any(frames != np.round(frames)) or np.any(np.diff(frames) <= 0):
        raise DataError(f"{path}: frame indices are not increasing integers")
    return frames.astype(np.int64), homogeneous(arr[:, 1:].reshape(-1, 3, 4))


def read_calib_entry(path: Path, key: str | None) -> np.ndarray:
    """A 3x4 transform of a KITTI-360 calibration file (the line `key:`; None: the only line) as 4x4."""
    lines = _lines(path, "KITTI-360 calibration file")
    for k, ln in lines:
        name, sep, rest = ln.partition(":")
        if key is None and not sep:
            return homogeneous(_numbers(path, ln, k, 12).reshape(3, 4))
        if sep and name.strip() == key:
            return homogeneous(_numbers(path, rest, k, 12).reshape(3, 4))
    raise DataError(f"{path}: no {key + ' ' if key else ''}3x4 transform")


class Kitti360Dataset(FieldDataset):
    """KITTI-360 sequences (Velodyne HDL-64E scans, GPS/IMU poses moved onto the Velodyne); lcdbench's reader."""

    name = "kitti360"
    spec_options: dict[str, Any] = {}  # poses are indexed by frame, not paired by time
    param_docs: dict[str, str] = {}

    def members(self) -> dict[str, Path]:
        raw = need(self.root / "data_3d_raw", "KITTI-360 data_3d_raw folder", folder=True)
        subs = {p.name: p for p in sorted(raw.iterdir()) if (p / "velodyne_points" / "data").is_dir()}
        if not subs:
            raise DataError(f"{raw}: no sequence with velodyne_points/data")
        return subs

    def open_member(self, path: Path, sequence: str) -> FieldSequence:
        vel = path / "velodyne_points"
        files = sorted((vel / "data").glob("*.bin"))
        if not files:
            raise DataError(f"{vel / 'data'}: no scans (*.bin)")
        times = read_datetimes(vel / "timestamps.txt")
        if len(times) != len(files):
            raise DataError(f"{vel / 'timestamps.txt'}: {len(times)} timestamps but {len(files)} scans in {vel / 'data'}")
        poses_file = self.root / "data_poses" / sequence / "poses.txt"
        frames, imu = read_frame_poses(need(poses_file, "KITTI-360 poses file"))
        calib = self.root / "calibration"
        to_pose = calib / "calib_cam_to_pose.txt"
        to_velo = calib / "calib_cam_to_velo.txt"
        imu_velo = read_calib_entry(to_pose, "image_00") @ np.linalg.inv(read_calib_entry(to_velo, None))
        index = {int(f.stem): k for k, f in enumerate(files) if f.stem.isdigit()}
        missing = [int(f) for f in frames if int(f) not in index]
        if missing:
            raise DataError(f"{poses_file}: frame {missing[0]} has a pose but no scan in {vel / 'data'} "
                            f"({len(missing)} such frames)")
        keep = np.array([index[int(f)] for f in frames], dtype=np.int64)
        if len(keep) < max(2, MIN_COVERAGE * len(files)):
            raise DataError(f"{poses_file}: poses do not cover the scans: {len(keep)} of {len(files)} scans have a pose")
        return finish("kitti360", sequence, files, times, imu @ imu_velo, keep, read_bin, [poses_file, to_pose, to_velo],
                      self.opts, "data_poses poses.txt (GPS/IMU poses moved onto the Velodyne)", HDL64E)
