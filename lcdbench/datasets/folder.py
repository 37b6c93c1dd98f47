"""The `folder` dataset: a folder of scans with a trajectory (`--dataset folder:PATH[,KEY=VALUE...]`).

    PATH/*.pcd | *.ply | *.bin | *.npy   one scan a file, in name order (one extension a folder)
    PATH/poses.txt                       KITTI (12 values a line) or TUM (`t x y z qx qy qz qw`)
    PATH/times.txt                       optional: one timestamp (s) a scan

A folder without scans whose subfolders hold scans is a dataset of several sequences, one a
subfolder. Scan times come from times.txt, else from file names that are timestamps
(`1614012345.123456.pcd`, or nanoseconds), else none. A KITTI trajectory has one pose a scan; a
TUM trajectory is paired with the scans by timestamp (lcdbench.datasets.poses.pair_poses), and
scans without a pose are dropped and counted. Options:

    poses=FILE|odometry   the trajectory (default poses.txt); `odometry`: KISS-ICP (drifts!)
    format=auto|kitti|tum the trajectory's format (default: detected)
    times=FILE            scan timestamps (default times.txt when present)
    calib=FILE            a KITTI calib.txt: camera poses become LiDAR poses with its Tr (default:
                          calib.txt beside a KITTI-format poses file, when there is one)
    frame=auto|camera|lidar  the poses' frame (auto: KITTI-format poses that look like camera
                          poses with no calib are an error; lidar: as given, no calib; camera:
                          a calib is required); TUM poses are taken as given
    tolerance=SECONDS     pairing tolerance (default poses.POSE_TOLERANCE_S)
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from ..dataset import RecordingDataset, RecordingSequence, file_stats, options_key
from ..errors import DataError
from . import poses as P
from .scan_files import SCAN_EXTENSIONS, read_scan
from .spec import split_spec

__all__ = ["FOLDER_OPTIONS", "FolderDataset", "ScanFolderSequence", "scan_files", "split_spec", "times_from_names"]

log = logging.getLogger(__name__)


FOLDER_OPTIONS: dict[str, Any] = {"poses": "poses.txt", "format": "auto", "times": None, "calib": None,
                                  "tolerance": P.POSE_TOLERANCE_S, "frame": "auto"}
#: Options added after the first release, at their defaults left out of a sequence's identity.
ADDED_OPTIONS: dict[str, Any] = {"frame": "auto"}


# -- the sequence -------------------------------------------------------------------------
def scan_files(folder: Path) -> list[Path]:
    """The scans of a folder in name order; DataError when they mix extensions."""
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in SCAN_EXTENSIONS and p.is_file())
    exts = sorted({p.suffix.lower() for p in files})
    if len(exts) > 1:
        raise DataError(f"{folder}: scans of several formats ({', '.join(exts)}); keep one a folder")
    return files


def times_from_names(files: list[Path]) -> np.ndarray | None:
    """Scan times from file names that are timestamps (seconds with a fraction, or >= 1e9 s, or
    nanoseconds), else None."""
    out = []
    for f in files:
        stem = f.stem
        if not ("." in stem or len(stem) >= 10):
            return None
        try:
            t = float(stem)
        except ValueError:
            return None
        out.append(t / 1e9 if t > 1e14 else t)
    times = np.array(out)
    return times if len(times) and np.all(np.diff(times) > 0) else None


class ScanFolderSequence(RecordingSequence):
    """One folder of scans with its trajectory, read lazily (scans on demand).

    `dropped_points` counts invalid points dropped so far, `unposed_scans` the scans dropped
    for want of a pose; `notes` is what a run records about where the poses came from.
    """

    kind = "folder"

    def __init__(self, folder: Path, seq_id: str, opts: dict[str, Any]) -> None:
        super().__init__(seq_id)
        self.dir = folder
        self.opts = opts
        files = scan_files(folder)
        if not files:
            raise DataError(f"{folder}: no scans ({', '.join(SCAN_EXTENSIONS)})")
        self._paths = [folder / p if p and p != "odometry" else None for p in (opts["poses"], opts["times"])]
        times_path = self._paths[1] or (folder / "times.txt")
        scan_times = None
        if opts["times"] or times_path.exists():
            from .kitti import read_times

            scan_times = read_times(times_path)
            if len(scan_times) != len(files):
                raise DataError(f"{times_path}: {len(scan_times)} timestamps but {len(files)} scans in {folder}")
            self._paths[1] = times_path
        else:
            scan_times = times_from_names(files)
        self.notes["scans"] = len(files)
        self.calib_file: Path | None = None
        if opts["poses"] == "odometry":
            from .odometry import OdometryPoses

            self.files = files
            self._times = scan_times if scan_times is not None else np.arange(len(files)) * P.DEFAULT_PERIOD_S
            self._odometry = OdometryPoses(self)
            self.unposed_scans = 0
            self.notes.update(self._odometry.notes())
            return
        from .pose_frames import to_lidar_frame

        traj = P.read_trajectory(self._paths[0], opts["format"])
        self.calib_file = to_lidar_frame(traj, folder / opts["calib"] if opts["calib"] else None, opts["frame"])
        poses, times, keep = P.attach_poses(str(folder), scan_times, traj, len(files), opts["tolerance"])
        self.files = [files[k] for k in keep]
        self._poses, self._times = poses, times
        self.unposed_scans = len(files) - len(keep)
        self.notes.update(pose_source=f"{self._paths[0].name} ({traj.format})", unposed_scans=self.unposed_scans)
        if self.calib_file is not None:
            self.notes["calib"] = str(self.calib_file)

    def read_points(self, i: int) -> tuple[np.ndarray, int]:
        return read_scan(self.files[i])

    def scan_name(self, i: int) -> str:
        return f"{self.files[i]} (sequence {self.id})"

    def identity_chunks(self) -> Iterable[bytes]:
        yield options_key(self.opts, ADDED_OPTIONS)
        yield "".join(s + ";" for s in file_stats(self.files)).encode()
        for p in self._paths:
            if p is not None:
                yield p.read_bytes()
        if self.calib_file is not None:
            yield self.calib_file.read_bytes()


class FolderDataset(RecordingDataset):
    """Scans in a folder with a KITTI or TUM trajectory (`--dataset folder:PATH[,KEY=VALUE...]`);
    a folder of such folders holds one sequence each."""

    name = "folder"
    spec_options = FOLDER_OPTIONS
    param_docs = {
        "poses": "the trajectory file in the folder (KITTI or TUM), or 'odometry' (kiss-icp from the scans)",
        "format": "the trajectory's format: auto (from the line length), kitti or tum",
        "times": "a file of scan times in seconds (default: times.txt, else the file names)",
        "calib": "a KITTI calib.txt whose Tr turns camera poses into LiDAR poses (default: calib.txt beside KITTI poses)",
        "tolerance": "seconds within which a pose is paired with a scan's time",
        "frame": "the poses' frame: auto (camera-like KITTI poses without calib are an error), camera or lidar",
    }

    def __init__(self, arg: str | None = None) -> None:
        super().__init__(arg)
        self.root, self.opts = split_spec("folder", arg, FOLDER_OPTIONS)
        if not self.root.is_dir():
            raise DataError(f"{self.root}: not a folder of scans")

    def members(self) -> dict[str, Path]:
        if scan_files(self.root):
            return {Path(os.path.abspath(self.root)).name: self.root}
        subs = {p.name: p for p in sorted(self.root.iterdir()) if p.is_dir() and scan_files(p)}
        if not subs:
            raise DataError(f"{self.root}: no scans ({', '.join(SCAN_EXTENSIONS)}) in it or its subfolders")
        return subs

    def describe(self) -> str:
        return f"folder dataset {self.root}"

    def open_member(self, path: Path, sequence: str) -> ScanFolderSequence:
        return ScanFolderSequence(path, sequence, self.opts)
