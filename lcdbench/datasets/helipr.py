"""The `helipr` dataset (`--dataset helipr:PATH[,sensor=NAME,...]`), HeLiPR (Jung et al., IJRR
2024), read with kiss-icp's `HeLiPRDataset`:

    SEQ/LiDAR/<sensor>/<t_ns>.bin              packed records, per sensor (kiss-icp's formats)
    SEQ/LiDAR_GT/global_<sensor>_gt.txt        t_ns x y z qx qy qz qw of that LiDAR, one a scan

PATH is one sequence (e.g. `Roundabout01`) or a folder of them; `sensor=` picks the LiDAR
(Ouster, default; Velodyne, Aeva, Avia). The poses are kiss-icp's (`load_poses`: the ground
truth of the LiDAR itself, in the dataset's global frame) and so is each sensor's record layout
(`format_string`, `intensity_channel`). Where lcdbench departs: kiss-icp pairs rows and scans
by position; lcdbench checks every row's time against its scan's name (within `tolerance`).
It reads the records with numpy in kiss-icp's layout rather than with kiss-icp's loop, which
stops one record short and so loses every scan's last point (kiss-icp's own reader is kept for
the Aeva's early files, whose layout it chooses by time).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..dataset import drop_invalid_points
from ..errors import ConfigError, DataError
from .kissicp import (OS2_128, VLP16, COMMON_DOCS, COMMON_OPTIONS, FieldDataset, FieldSequence, Sensor, finish,
                      fixed_size_scan, kiss_reader, name_times, need)

SENSORS: dict[str, Sensor] = {"Ouster": OS2_128, "Velodyne": VLP16, "Aeva": Sensor("Aeva Aeries II (FMCW)"),
                              "Avia": Sensor("Livox Avia (non-repetitive scan)")}
_NUMPY = {"f": "<f4", "I": "<u4", "L": "<u4", "l": "<i4", "i": "<i4", "H": "<u2", "h": "<i2", "B": "u1", "b": "i1"}


def record_dtype(format_string: str) -> np.dtype:
    """The packed numpy record of a struct format ('=' sizes, no padding); fields c0, c1, ..."""
    return np.dtype([(f"c{k}", _NUMPY[ch]) for k, ch in enumerate(format_string)])


def read_helipr(path: Path, format_string: str, intensity_channel: int | None) -> tuple[np.ndarray, int]:
    """One HeLiPR scan as (N, 4) float32 x, y, z, intensity (0 without one), invalid points
    dropped, and how many were."""
    dt = record_dtype(format_string)
    n = fixed_size_scan(path, dt.itemsize)
    rec = np.fromfile(path, dtype=dt, count=n)
    pts = np.zeros((n, 4), np.float32)
    for k in range(3):
        pts[:, k] = rec[f"c{k}"]
    if intensity_channel is not None:
        pts[:, 3] = rec[f"c{intensity_channel}"]
    return drop_invalid_points(pts)


class HeliprDataset(FieldDataset):
    """HeLiPR sequences (one of its four LiDARs, with that LiDAR's ground truth), read with kiss-icp."""

    name = "helipr"
    spec_options: dict[str, Any] = {**COMMON_OPTIONS, "sensor": "Ouster"}
    param_docs = {**COMMON_DOCS, "sensor": "the LiDAR: Ouster (OS2-128), Velodyne (VLP-16), Aeva (Aeries II) or Avia (Livox)"}

    def __init__(self, arg: str | None = None) -> None:
        super().__init__(arg)
        if self.opts["sensor"] not in SENSORS:
            raise ConfigError(f"helipr dataset: sensor must be one of {', '.join(SENSORS)}, got {self.opts['sensor']!r}")

    def sequence_marker(self) -> str:
        return f"LiDAR/{self.opts['sensor']}"

    def open_member(self, path: Path, sequence: str) -> FieldSequence:
        sensor = self.opts["sensor"]
        scans = need(path / "LiDAR" / sensor, f"HeLiPR {sensor} scan folder", folder=True)
        gt_file = need(path / "LiDAR_GT" / f"global_{sensor}_gt.txt", f"HeLiPR {sensor} ground-truth file")
        files = sorted(scans.glob("*.bin"))
        if not files:
            raise DataError(f"{scans}: no scans (*.bin)")
        scan_times = name_times(files, 1e-9, scans)
        try:
            rows = np.loadtxt(gt_file, delimiter=" ", usecols=0, ndmin=1) * 1e-9
        except ValueError as e:
            raise DataError(f"{gt_file}: not HeLiPR ground truth ({e})") from None
        if len(rows) != len(files):
            raise DataError(f"{gt_file}: {len(rows)} poses but {len(files)} scans in {scans}")
        off = np.abs(rows - scan_times)
        if np.any(off > self.opts["tolerance"]):
            k = int(np.argmax(off))
            raise DataError(f"{gt_file}: line {k + 1} is at {rows[k]:.6f} s but its scan {files[k].name} "
                            f"at {scan_times[k]:.6f} s (poses do not cover the scans)")
        kiss = kiss_reader("helipr", "HeLiPRDataset", gt_file, str(path), sensor)
        if sensor == "Aeva":
            index = {str(f): k for k, f in enumerate(files)}

            def reader(p: Path) -> tuple[np.ndarray, int]:
                data = kiss.get_data(index[str(p)])
                pts = np.zeros((len(data), 4), np.float32)
                pts[:, :3] = data[:, :3]
                if kiss.intensity_channel is not None:
                    pts[:, 3] = data[:, kiss.intensity_channel]
                return drop_invalid_points(pts)
        else:
            def reader(p: Path) -> tuple[np.ndarray, int]:
                return read_helipr(p, kiss.format_string, kiss.intensity_channel)
        return finish("helipr", sequence, files, scan_times, np.asarray(kiss.gt_poses, np.float64),
                      np.arange(len(files)), reader, [gt_file], self.opts,
                      f"LiDAR_GT/{gt_file.name} (ground truth of the {sensor} itself)", SENSORS[sensor], lidar=sensor)
