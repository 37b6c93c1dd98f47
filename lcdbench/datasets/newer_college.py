"""The `newer-college` dataset (`--dataset newer-college:PATH[,KEY=VALUE...]`), the Newer College
dataset (Ramezani et al., IROS 2020), with kiss-icp's `NewerCollegeDataset` conventions:

    SEQ/raw_format/ouster_scan/cloud_<sec>_<nsec>.pcd    Ouster OS1-64 scans
    SEQ/ground_truth/registered_poses.csv                 sec, nsec, x, y, z, qx, qy, qz, qw

PATH is one sequence (e.g. `01_short_experiment`) or a folder of them. The poses are
kiss-icp's (`load_gt_poses`: the base poses moved onto the Ouster
with the dataset's base-to-LiDAR extrinsic, relative to the first pose). Where lcdbench departs:
kiss-icp gives the i-th pose to the i-th scan whatever their times; lcdbench pairs them by time
(the poses' sec, nsec against the scans' names, within `tolerance` seconds, interpolating between
poses), dropping and counting the scans without one. The scans are read by lcdbench's PCD reader
(`scan_files.read_scan`, with their intensity) rather than kiss-icp's, which needs pyntcloud.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DataError
from .kissicp import OS1_64, COMMON_OPTIONS, FieldDataset, FieldSequence, finish, kiss_module, need
from .poses import MIN_COVERAGE, pair_poses
from .scan_files import read_scan

SCANS = "raw_format/ouster_scan"
POSES = "ground_truth/registered_poses.csv"
_NAME = re.compile(r"^cloud_(\d+)_(\d+)\.pcd$")


class NewerCollegeDataset(FieldDataset):
    """Newer College sequences (Ouster OS1-64 scans, ground truth moved onto the LiDAR), kiss-icp's conventions."""

    name = "newer-college"
    marker = SCANS
    spec_options: dict[str, Any] = dict(COMMON_OPTIONS)
    param_docs = {"tolerance": "seconds within which a scan is paired with the ground truth's poses"}

    def open_member(self, path: Path, sequence: str) -> FieldSequence:
        mod = kiss_module("ncd", path)
        scans = need(path / SCANS, "Ouster scan folder", folder=True)
        poses_file = need(path / POSES, "Newer College ground-truth file")
        names = [n.name for n in scans.iterdir() if _NAME.match(n.name)]
        if not names:
            raise DataError(f"{scans}: no scans (cloud_<sec>_<nsec>.pcd)")
        names.sort(key=lambda n: tuple(int(g) for g in _NAME.match(n).groups()))  # kiss-icp's order: by time
        files = [scans / n for n in names]
        scan_times = np.array([int(a) + int(b) * 1e-9 for a, b in (_NAME.match(n).groups() for n in names)])
        try:
            rows = np.genfromtxt(poses_file, delimiter=",", usecols=(0, 1), dtype=np.float64, ndmin=2)
            gt = np.asarray(mod.NewerCollegeDataset.load_gt_poses(str(poses_file)), np.float64)
        except (ValueError, IndexError) as e:
            raise DataError(f"{poses_file}: not Newer College ground truth ({e})") from None
        pose_times = rows[:, 0] + rows[:, 1] * 1e-9
        if len(pose_times) != len(gt) or not np.all(np.isfinite(gt)) or np.any(np.diff(pose_times) <= 0):
            raise DataError(f"{poses_file}: expected increasing times and finite poses, one a row")
        poses, keep = pair_poses(scan_times, pose_times, gt, self.opts["tolerance"])
        if len(keep) < max(2, MIN_COVERAGE * len(files)):
            raise DataError(
                f"{poses_file}: poses do not cover the scans: {len(keep)} of {len(files)} scans have a pose within "
                f"{self.opts['tolerance']:g} s (poses {pose_times[0]:.3f}..{pose_times[-1]:.3f} s, "
                f"scans {scan_times[0]:.3f}..{scan_times[-1]:.3f} s)")
        return finish("newer-college", sequence, files, scan_times, poses, keep, read_scan, [poses_file], self.opts,
                      f"{POSES} (base poses moved onto the Ouster, paired by time)", OS1_64)
