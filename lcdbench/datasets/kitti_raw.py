"""The `kitti-raw` dataset (`--dataset kitti-raw:ROOT[,KEY=VALUE...]`), the KITTI raw recordings
(Geiger et al., IJRR 2013) of the odometry sequences 00-10 (03's drive is not published), with
their OXTS GPS/INS poses, read with kiss-icp's `KITTIRawDataset` conventions:

    ROOT/<date>/calib_imu_to_velo.txt, calib_velo_to_cam.txt, calib_cam_to_cam.txt
    ROOT/<date>/<drive>_sync/velodyne_points/data/%010d.bin    float32 x, y, z, reflectance
    ROOT/<date>/<drive>_sync/velodyne_points/timestamps.txt    one `YYYY-MM-DD HH:MM:SS.ns` a scan
    ROOT/<date>/<drive>_sync/oxts/data/%010d.txt               one OXTS packet a scan

Sequences are the odometry ids (kiss-icp's `__raw_to_odometry_mapping__`), `range=odometry`
(default) the odometry benchmark's frames of the drive (kiss-icp's `get_benchmark_indices`),
`range=drive` every frame of it. The poses are kiss-icp's (`load_oxts_packets_and_poses`:
Mercator position, roll-pitch-yaw attitude, relative to the first packet; `imu_pose_to_lidar`),
the timestamps the Velodyne's own. Where lcdbench departs: kiss-icp applies its own vertical
angle correction to every scan (`_correct_kitti_scan`), which the odometry benchmark's scans do
not have; lcdbench reads the scans as recorded (`kitti.read_bin`), with their reflectance. A
drive with fewer frames than the range needs is an error, where kiss-icp silently shortens it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, DataError
from .kissicp import HDL64E, FieldDataset, FieldSequence, finish, kiss_module, need, read_datetimes
from .kitti import read_bin

RANGES = ("odometry", "drive")
CALIB_FILES = ("calib_imu_to_velo.txt", "calib_velo_to_cam.txt", "calib_cam_to_cam.txt")


class KittiRawDataset(FieldDataset):
    """KITTI raw drives of the odometry sequences (Velodyne HDL-64E, OXTS poses on the Velodyne), kiss-icp's conventions."""

    name = "kitti-raw"
    spec_options: dict[str, Any] = {"range": "odometry"}
    param_docs = {"range": "odometry: the odometry benchmark's frames of the drive; drive: all of them"}

    def __init__(self, arg: str | None = None) -> None:
        super().__init__(arg)
        if self.opts["range"] not in RANGES:
            raise ConfigError(f"kitti-raw dataset: range must be one of {', '.join(RANGES)}, got {self.opts['range']!r}")

    def _module(self) -> Any:
        return kiss_module("kitti_raw", self.root)

    def members(self) -> dict[str, Path]:
        mapping = self._module().__raw_to_odometry_mapping__
        found = {seq: self.root / drive for seq, drive in sorted(mapping.items())
                 if (self.root / drive / "velodyne_points" / "data").is_dir()}
        if not found:
            raise DataError(f"{self.root}: no KITTI raw drive of an odometry sequence "
                            f"(e.g. {self.root / mapping['00']}velodyne_points/data)")
        return found

    def open_member(self, path: Path, sequence: str) -> FieldSequence:
        mod = self._module()
        date_dir = path.parent
        calib = [need(date_dir / f, "KITTI raw calibration file") for f in CALIB_FILES]
        vel = path / "velodyne_points"
        files = sorted((vel / "data").glob("*.bin"))
        oxts = sorted(need(path / "oxts" / "data", "OXTS folder", folder=True).glob("*.txt"))
        times = read_datetimes(vel / "timestamps.txt")
        if self.opts["range"] == "odometry":
            first, last = mod.KITTIRawDataset.get_benchmark_indices(sequence)
            for what, have in (("scans", len(files)), ("OXTS packets", len(oxts)), ("timestamps", len(times))):
                if have <= last:
                    raise DataError(f"{path}: {have} {what}, but odometry sequence {sequence} is frames {first}-{last} "
                                    "of the drive (range=drive reads the drive as it is)")
            files, oxts, times = files[first:last + 1], oxts[first:last + 1], times[first:last + 1]
        if not files:
            raise DataError(f"{vel / 'data'}: no scans (*.bin)")
        if len(oxts) != len(files):
            raise DataError(f"{path / 'oxts' / 'data'}: {len(oxts)} OXTS packets but {len(files)} scans in {vel / 'data'}")
        if len(times) != len(files):
            raise DataError(f"{vel / 'timestamps.txt'}: {len(times)} timestamps but {len(files)} scans in {vel / 'data'}")
        kiss = mod.KITTIRawDataset.__new__(mod.KITTIRawDataset)  # kiss-icp's conversions, without its scan correction
        kiss.calib_path = str(date_dir)
        try:
            kiss.calibration = kiss._load_calib()
        except (OSError, ValueError, KeyError) as e:
            raise DataError(f"{date_dir}: kiss-icp's kitti_raw reader cannot read the calibration ({type(e).__name__}: {e})") from None
        try:
            _, imu = kiss.load_oxts_packets_and_poses([str(f) for f in oxts])
        except (OSError, ValueError, TypeError, IndexError) as e:
            raise DataError(f"{path / 'oxts' / 'data'}: kiss-icp's kitti_raw reader cannot read the OXTS packets "
                            f"({type(e).__name__}: {e})") from None
        if len(imu) != len(files):
            raise DataError(f"{path / 'oxts' / 'data'}: {len(imu)} OXTS packets read for {len(files)} scans")
        lidar = np.asarray(kiss.imu_pose_to_lidar(np.asarray(imu)), np.float64)
        return finish("kitti-raw", sequence, files, times, lidar, np.arange(len(files)), read_bin,
                      [*calib, vel / "timestamps.txt", *oxts], self.opts,
                      "oxts/data (OXTS GPS/INS poses moved onto the Velodyne, relative to the first packet)", HDL64E,
                      range=self.opts["range"])
