"""The `nclt` dataset (`--dataset nclt:PATH[,KEY=VALUE...]`), the University of Michigan North
Campus Long-Term dataset (Carlevaris-Bianco et al., IJRR 2016), with kiss-icp's NCLT
conventions (`kiss_icp.datasets.nclt.NCLTDataset`):

    ROOT/<date>/velodyne_sync/<utime>.bin        packed points: uint16 x, y, z (5 mm steps,
                                                 offset -100 m), uint8 intensity, uint8 laser
    ROOT/ground_truth/groundtruth_<date>.csv     utime, x, y, z, roll, pitch, yaw (body, NED)

PATH is ROOT (every date with velodyne_sync/ is a sequence) or one date folder. kiss-icp's
conventions are kept: the pose nearest in time among the ground truth's, scans outside its time
span dropped, z up by flipping y and z (points and poses alike); its own methods turn the rows
into poses (`load_valid_timestamps`, `load_gt_poses`). The ground truth is the body's (the
Segway's) pose, and the velodyne_sync points are in the body frame too (the dataset's devkit,
project_vel_to_cam.py, projects them into the cameras with the body-to-camera transform alone),
so the poses are those of the points' frame with no extrinsic. Where lcdbench departs:

- kiss-icp reads the coordinates as int16, so any coordinate beyond +63.8 m wraps to -264 m;
  NCLT's own read_vel_sync.py reads uint16, as lcdbench does (with the intensity byte).
- rows with non-finite values are left out, and a scan without a ground-truth row within
  `tolerance` seconds is dropped and counted (kiss-icp takes the nearest however far).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..dataset import drop_invalid_points
from ..errors import DataError
from .kissicp import (COMMON_DOCS, COMMON_OPTIONS, HDL32E, FieldDataset, FieldSequence, covered, finish,
                      fixed_size_scan, kiss_module, name_times, need)
from .poses import MIN_COVERAGE

POINT = np.dtype([("x", "<u2"), ("y", "<u2"), ("z", "<u2"), ("intensity", "u1"), ("laser", "u1")])
SCALE_M, OFFSET_M = 0.005, -100.0


def read_velodyne_sync(path: Path) -> tuple[np.ndarray, int]:
    """One velodyne_sync scan as (N, 4) float32 in kiss-icp's z-up frame (x, -y, -z of the
    Velodyne's), intensity as stored (0-255), and how many invalid points were dropped."""
    rec = np.fromfile(path, dtype=POINT, count=fixed_size_scan(path, POINT.itemsize))
    pts = np.empty((len(rec), 4), np.float32)
    for k, (name, sign) in enumerate((("x", 1), ("y", -1), ("z", -1))):
        pts[:, k] = sign * (rec[name] * np.float32(SCALE_M) + np.float32(OFFSET_M))
    pts[:, 3] = rec["intensity"]
    return drop_invalid_points(pts)


def write_velodyne_sync(path: Path, pts: np.ndarray) -> np.ndarray:
    """Write (N, 4) points of the z-up frame as a velodyne_sync scan (points outside the format's
    range are left out); returns what `read_velodyne_sync` reads back."""
    xyz = np.asarray(pts[:, :3], np.float64) * [1.0, -1.0, -1.0]
    q = np.round((xyz - OFFSET_M) / SCALE_M)
    ok = np.all((q >= 0) & (q <= 65535), axis=1)
    rec = np.zeros(int(ok.sum()), POINT)
    for k, name in enumerate("xyz"):
        rec[name] = q[ok, k]
    rec["intensity"] = np.clip(np.round(pts[ok, 3]), 0, 255)
    rec.tofile(path)
    return read_velodyne_sync(path)[0]


def read_ground_truth(path: Path) -> np.ndarray:
    """groundtruth_<date>.csv as (n, 7) rows with finite values (utime, x, y, z, roll, pitch, yaw)."""
    try:
        gt = np.loadtxt(need(path, "NCLT ground-truth file"), delimiter=",", ndmin=2)
    except ValueError as e:
        raise DataError(f"{path}: not NCLT ground truth ({e})") from None
    if gt.shape[1] != 7:
        raise DataError(f"{path}: expected 7 columns (utime, x, y, z, roll, pitch, yaw), got {gt.shape[1]}")
    return gt[np.isfinite(gt).all(axis=1)]


class NcltDataset(FieldDataset):
    """NCLT dates (Velodyne HDL-32E scans in the body frame, the body's ground truth), kiss-icp's conventions."""

    name = "nclt"
    marker = "velodyne_sync"
    spec_options: dict[str, Any] = dict(COMMON_OPTIONS)
    param_docs = dict(COMMON_DOCS)

    def open_member(self, path: Path, sequence: str) -> FieldSequence:
        NCLTDataset = kiss_module("nclt", path).NCLTDataset
        scans_dir = need(path / "velodyne_sync", "velodyne_sync folder", folder=True)
        gt_file = path.resolve().parent / "ground_truth" / f"groundtruth_{path.resolve().name}.csv"
        gt = read_ground_truth(gt_file)
        names = np.array(sorted(p.name for p in scans_dir.iterdir() if p.suffix == ".bin"), dtype=str)
        if not len(names):
            raise DataError(f"{scans_dir}: no scans (*.bin)")
        files = [scans_dir / n for n in names]
        scan_times = name_times(files, 1e-6, scans_dir)
        kiss = NCLTDataset.__new__(NCLTDataset)  # kiss-icp's conversions on the rows read above
        try:
            kiss.timestamps, inside = kiss.load_valid_timestamps(gt, names)
            poses = np.asarray(kiss.load_gt_poses(gt), np.float64) if len(kiss.timestamps) else np.zeros((0, 4, 4))
        except ValueError as e:
            raise DataError(f"{gt_file}: kiss-icp's nclt reader failed: {e}") from None
        inside_idx = np.nonzero(inside)[0]  # kiss-icp's: strictly inside the ground truth's time span
        keep = np.intersect1d(covered(gt_file, scan_times, gt[:, 0] * 1e-6, self.opts["tolerance"]), inside_idx)
        if len(keep) < max(2, MIN_COVERAGE * len(names)):
            raise DataError(f"{gt_file}: poses do not cover the scans: {len(keep)} of {len(names)} scans inside its time span")
        poses = poses[np.searchsorted(inside_idx, keep)]
        return finish("nclt", sequence, files, scan_times, poses, keep, read_velodyne_sync, [gt_file],
                      self.opts, f"{gt_file.name} (body poses, the frame of the velodyne_sync points, nearest in time)", HDL32E)
