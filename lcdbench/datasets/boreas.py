"""The `boreas` dataset (`--dataset boreas:PATH[,KEY=VALUE...]`), Boreas (Burnett et al., IJRR
2023), read with kiss-icp's `BoreasDataset`:

    SEQ/lidar/<t_us>.bin              float32 x, y, z, intensity, laser id, time (24 bytes a point)
    SEQ/applanix/lidar_poses.csv      a header line, then GPSTime (us), x, y, z, vx, vy, vz, roll,
                                      pitch, heading, wz, wy, wx of the LiDAR (ENU), one row a scan

PATH is one sequence (e.g. `boreas-2020-11-26-13-58`) or a folder of them. The poses are
kiss-icp's: the Applanix poses of the LiDAR itself, relative to the first one (its
`get_transformation_matrix`, the Boreas devkit's convention). Where lcdbench departs: kiss-icp
pairs rows and scans by position and asserts their counts agree; lcdbench checks every row's
GPSTime against its scan's name (within `tolerance`), and reads the points with their intensity.
kiss-icp keeps these poses in float32 (a fraction of a millimetre at the routes' kilometres).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DataError
from .kissicp import (ALPHA_PRIME, COMMON_OPTIONS, FieldDataset, FieldSequence, finish, kiss_reader,
                      name_times, need, read_records)

POINT = np.dtype([(n, "<f4") for n in ("x", "y", "z", "intensity", "laser", "time")])
POSES = "applanix/lidar_poses.csv"


def read_boreas_scan(path: Path) -> tuple[np.ndarray, int]:
    """One Boreas scan as (N, 4) float32 x, y, z, intensity, invalid points dropped (and counted)."""
    return read_records(path, POINT)


class BoreasDataset(FieldDataset):
    """Boreas sequences (Velodyne Alpha Prime scans, Applanix poses of the LiDAR), read with kiss-icp."""

    name = "boreas"
    marker = "lidar"
    spec_options: dict[str, Any] = dict(COMMON_OPTIONS)
    param_docs = {"tolerance": "seconds within which a pose row's GPSTime must match its scan's name"}

    def open_member(self, path: Path, sequence: str) -> FieldSequence:
        poses_file = need(path / POSES, "Boreas LiDAR poses file")
        files = sorted((path / "lidar").glob("*.bin"), key=lambda f: (len(f.stem), f.stem))
        if not files:
            raise DataError(f"{path / 'lidar'}: no scans (*.bin)")
        scan_times = name_times(files, 1e-6, path / "lidar")
        try:
            rows = np.loadtxt(poses_file, delimiter=",", skiprows=1, usecols=0, ndmin=1) * 1e-6
        except ValueError as e:
            raise DataError(f"{poses_file}: not Boreas poses ({e})") from None
        if len(rows) != len(files):
            raise DataError(f"{poses_file}: {len(rows)} poses but {len(files)} scans in {path / 'lidar'}")
        off = np.abs(rows - scan_times)
        if np.any(off > self.opts["tolerance"]):
            k = int(np.argmax(off))
            raise DataError(f"{poses_file}: row {k + 2} is at {rows[k]:.6f} s but its scan {files[k].name} "
                            f"at {scan_times[k]:.6f} s (poses do not cover the scans)")
        kiss = kiss_reader("boreas", "BoreasDataset", poses_file, str(path))
        return finish("boreas", sequence, files, scan_times, np.asarray(kiss.gt_poses, np.float64),
                      np.arange(len(files)), read_boreas_scan, [poses_file], self.opts,
                      f"{POSES} (Applanix poses of the LiDAR, relative to the first)", ALPHA_PRIME)
