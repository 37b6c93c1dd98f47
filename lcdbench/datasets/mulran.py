"""The `mulran` dataset (`--dataset mulran:PATH[,KEY=VALUE...]`), MulRan (Kim et al., ICRA 2020),
read with kiss-icp's `MulranDataset`:

    SEQ/Ouster/<t_ns>.bin     float32 x, y, z, intensity (16 bytes a point), Ouster OS1-64
    SEQ/global_pose.csv       t_ns, then the 3x4 row-major base-to-world pose (UTM), one a line

PATH is one sequence (e.g. `KAIST01`) or a folder of them. kiss-icp pairs each scan with the
nearest pose in time and moves the base poses onto the LiDAR with the base-to-Ouster extrinsic
of MulRan's `calib_base2ouster.txt` (kiss-icp's `_get_calibration`). Where lcdbench departs:

- kiss-icp conjugates the other way round (`T_lidar_to_base @ P @ T_base_to_lidar`, where the
  LiDAR's pose relative to the first one is `inv(E) @ P @ E` with E the Ouster's pose on the
  base): lcdbench undoes its conjugation and applies the right one. kiss-icp's are the poses of
  a frame E @ E away from the Ouster (3.6 m above it, turned 0.67 degrees in yaw): on level
  ground within about 1 cm of the Ouster's positions, and 3.6 m x the tilt off where the car
  pitches or rolls (6 cm at 1 degree).
- a scan whose nearest pose is more than `tolerance` seconds away gets none (dropped, counted).
- points are read with their intensity (`kitti.read_bin`: the same record layout as KITTI).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DataError
from .kissicp import COMMON_DOCS, COMMON_OPTIONS, OS1_64, FieldDataset, FieldSequence, covered, finish, kiss_reader, need
from .kitti import read_bin

POSES = "global_pose.csv"


def read_pose_times(path: Path) -> np.ndarray:
    """The time column (s) of MulRan's global_pose.csv."""
    try:
        t = np.loadtxt(path, delimiter=",", usecols=0, ndmin=1)
    except (OSError, ValueError) as e:
        raise DataError(f"{path}: cannot read the poses' times ({e})") from None
    return t * 1e-9


class MulranDataset(FieldDataset):
    """MulRan sequences (Ouster OS1-64 scans, base poses moved onto the LiDAR), read with kiss-icp."""

    name = "mulran"
    marker = "Ouster"
    spec_options: dict[str, Any] = dict(COMMON_OPTIONS)
    param_docs = dict(COMMON_DOCS)

    def open_member(self, path: Path, sequence: str) -> FieldSequence:
        need(path / "Ouster", "Ouster scan folder", folder=True)
        poses_file = need(path / POSES, "MulRan poses file")
        kiss = kiss_reader("mulran", "MulranDataset", poses_file, path)
        files = [Path(f) for f in kiss.scan_files]
        if not files:
            raise DataError(f"{path / 'Ouster'}: no scans (*.bin)")
        scan_times = np.array(kiss.scan_timestamps, dtype=np.float64) * 1e-9
        keep = covered(poses_file, scan_times, read_pose_times(poses_file), self.opts["tolerance"])
        e = np.asarray(kiss._get_calibration()[0], dtype=np.float64)  # the Ouster's pose on the base
        ei = np.linalg.inv(e)
        lidar = ei @ ei @ np.asarray(kiss.gt_poses, dtype=np.float64)[keep] @ e @ e  # undo kiss-icp's, apply inv(E) P E
        return finish("mulran", sequence, files, scan_times, lidar, keep, read_bin, [poses_file], self.opts,
                      f"{POSES} (base poses moved onto the Ouster, nearest in time)", OS1_64)
