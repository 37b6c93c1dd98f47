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
    calib=FILE            a KITTI calib.txt: KITTI camera poses become LiDAR poses with its Tr
    tolerance=SECONDS     pairing tolerance (default poses.POSE_TOLERANCE_S)
"""

from __future__ import annotations

import hashlib
import logging
import os
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, DataError
from ..frames import Dataset, Sequence
from . import poses as P

log = logging.getLogger(__name__)

SCAN_EXTENSIONS = (".pcd", ".ply", ".bin", ".npy")
#: Frame period assumed when a folder gives no scan times (KITTI's 10 Hz).
DEFAULT_PERIOD_S = 0.1
#: A trajectory that gives poses to fewer than this share of the scans is an error, not a drop.
MIN_COVERAGE = 0.5

FOLDER_OPTIONS: dict[str, Any] = {"poses": "poses.txt", "format": "auto", "times": None, "calib": None,
                                  "tolerance": P.POSE_TOLERANCE_S}


def split_spec(what: str, arg: str | None, known: dict[str, Any]) -> tuple[Path, dict[str, Any]]:
    """`PATH[,KEY=VALUE...]` into the path and the options merged over `known`'s defaults."""
    if not arg:
        raise ConfigError(f"{what} dataset needs a path: --dataset {what}:PATH[,KEY=VALUE...]")
    path, *items = arg.split(",")
    opts = dict(known)
    for item in items:
        key, sep, val = item.partition("=")
        key = key.strip()
        if not sep or key not in known:
            raise ConfigError(f"{what} dataset: unknown option {item!r} (known: {', '.join(known)})")
        opts[key] = val.strip()
    if opts.get("tolerance") is not None:
        try:
            opts["tolerance"] = float(opts["tolerance"])
        except ValueError:
            raise ConfigError(f"{what} dataset: tolerance must be a number of seconds, got {opts['tolerance']!r}") from None
        if not opts["tolerance"] >= 0:
            raise ConfigError(f"{what} dataset: tolerance must be >= 0")
    return Path(path).expanduser(), opts


# -- scan readers ------------------------------------------------------------------------
def _finite_xyzi(path: Path, xyz: np.ndarray, intensity: np.ndarray | None) -> tuple[np.ndarray, int]:
    n = len(xyz)
    pts = np.zeros((n, 4), dtype=np.float32)
    pts[:, :3] = xyz
    if intensity is not None:
        pts[:, 3] = np.asarray(intensity, dtype=np.float32).reshape(n)
    ok = np.isfinite(pts).all(axis=1)
    dropped = int(n - ok.sum())
    return (np.ascontiguousarray(pts[ok]) if dropped else pts), dropped


def _read_npy(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    try:
        a = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise DataError(f"{path}: cannot read scan ({e})") from None
    if a.ndim != 2 or a.shape[1] < 3 or not np.issubdtype(a.dtype, np.number):
        raise DataError(f"{path}: expected a numeric (N, 3) or (N, 4+) array, got {a.dtype} {a.shape}")
    return a[:, :3], (a[:, 3] if a.shape[1] > 3 else None)


def _read_pcd(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    try:
        from pypcd4 import PointCloud
    except ImportError:
        return _read_open3d(path)
    try:
        pc = PointCloud.from_path(path)
        data = pc.pc_data
    except Exception as e:  # noqa: BLE001 - a broken file raises anything in the parser
        raise DataError(f"{path}: cannot read PCD scan ({type(e).__name__}: {e})") from None
    names = data.dtype.names or ()
    if not {"x", "y", "z"} <= set(names):
        raise DataError(f"{path}: PCD has no x, y, z fields (fields: {', '.join(names)})")
    xyz = np.stack([data[k].astype(np.float64).reshape(-1) for k in "xyz"], axis=1)
    return xyz, (data["intensity"].reshape(-1) if "intensity" in names else None)


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def _read_ply(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """The vertices of a PLY file (ascii or binary), checked against the header's count: Open3D
    returns a full-size cloud of garbage for a truncated file, so it is not used here."""
    data = path.read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise DataError(f"{path}: not a PLY file (no 'ply' ... 'end_header' header)")
    body = data.index(b"\n", end) + 1
    fmt, count, props, first = None, None, [], True
    for line in data[:end].decode("ascii", "replace").splitlines()[1:]:
        w = line.split()
        if not w or w[0] in ("comment", "obj_info"):
            continue
        if w[0] == "format":
            fmt = w[1]
        elif w[0] == "element":
            if count is not None:
                break  # only the vertex element (first) is read
            if w[1] != "vertex":
                raise DataError(f"{path}: PLY's first element is {w[1]!r}, not 'vertex'")
            count = int(w[2])
        elif w[0] == "property" and count is not None:
            if w[1] == "list" or w[1] not in _PLY_TYPES:
                raise DataError(f"{path}: PLY vertex property {' '.join(w[1:])!r} is not supported")
            props.append((w[2], _PLY_TYPES[w[1]]))
    names = [n for n, _ in props]
    if count is None or not {"x", "y", "z"} <= set(names):
        raise DataError(f"{path}: PLY has no vertex element with x, y, z")
    if fmt == "ascii":
        rows = data[body:].decode("ascii", "replace").split("\n")[:count]
        try:
            arr = np.array([r.split()[: len(props)] for r in rows], dtype=np.float64)
        except ValueError:
            arr = np.zeros((0, 0))
        if arr.shape != (count, len(props)):
            raise DataError(f"{path}: PLY holds fewer than its {count} vertices (truncated?)")
        cols = {n: arr[:, k] for k, n in enumerate(names)}
    elif fmt in ("binary_little_endian", "binary_big_endian"):
        e = "<" if fmt == "binary_little_endian" else ">"
        dt = np.dtype([(n, e + t) for n, t in props])
        if len(data) - body < count * dt.itemsize:
            raise DataError(f"{path}: PLY holds {len(data) - body} bytes of vertices, "
                            f"{count * dt.itemsize} expected (truncated?)")
        arr = np.frombuffer(data, dtype=dt, count=count, offset=body)
        cols = {n: arr[n] for n in names}
    else:
        raise DataError(f"{path}: unknown PLY format {fmt!r}")
    xyz = np.stack([cols[k].astype(np.float64) for k in "xyz"], axis=1)
    return xyz, cols.get("intensity")


def _read_open3d(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    import open3d as o3d

    if path.stat().st_size == 0:
        raise DataError(f"{path}: empty scan file")
    pc = o3d.t.io.read_point_cloud(str(path), remove_nan_points=False, remove_infinite_points=False)
    if "positions" not in pc.point or len(pc.point.positions) == 0:
        raise DataError(f"{path}: cannot read scan (no points parsed; truncated or not a point cloud?)")
    xyz = pc.point.positions.numpy()
    inten = pc.point.intensity.numpy() if "intensity" in pc.point else None
    return xyz, inten


def read_scan(path: str | Path) -> tuple[np.ndarray, int]:
    """A scan file (.pcd, .ply, .bin, .npy) as (N, 4) float32 x, y, z, intensity without its
    non-finite points, and how many were dropped. Intensity is 0 where the file has none."""
    from .kitti import read_bin

    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".bin":
        return read_bin(path)
    if not path.is_file():
        raise DataError(f"{path}: cannot read scan (no such file)")
    if ext == ".npy":
        xyz, inten = _read_npy(path)
    elif ext == ".pcd":
        xyz, inten = _read_pcd(path)
    elif ext == ".ply":
        xyz, inten = _read_ply(path)
    else:
        raise DataError(f"{path}: unknown scan format (known: {', '.join(SCAN_EXTENSIONS)})")
    return _finite_xyzi(path, xyz, inten)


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


def attach_poses(where: str, scan_times: np.ndarray | None, traj: P.Trajectory, n: int,
                 tolerance_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses for n scans from a trajectory: (poses, times, kept scan indices). A KITTI trajectory
    has one pose a scan; a timed one is paired by timestamp. Too few poses is a DataError."""
    src = traj.path or where
    if traj.times is None:
        if len(traj) != n:
            raise DataError(f"{src}: {len(traj)} poses but {n} scans in {where}")
        times = scan_times if scan_times is not None else np.arange(n) * DEFAULT_PERIOD_S
        return traj.poses, times, np.arange(n)
    if scan_times is None:
        if len(traj) != n:
            raise DataError(f"{src}: a timed trajectory of {len(traj)} poses for {n} scans without times "
                            f"(add times.txt to {where} or name the scans by timestamp)")
        return traj.poses, traj.times, np.arange(n)
    poses, keep = P.pair_poses(scan_times, traj.times, traj.poses, tolerance_s)
    if len(keep) < max(2, MIN_COVERAGE * n):
        raise DataError(
            f"{src}: poses do not cover the scans: {len(keep)} of {n} scans have a pose within {tolerance_s:g} s "
            f"(poses {traj.times[0]:.3f}..{traj.times[-1]:.3f} s, scans {scan_times[0]:.3f}..{scan_times[-1]:.3f} s)"
        )
    if len(keep) < n:
        log.warning("%s: %d of %d scans have no pose within %g s in %s and are dropped", where, n - len(keep), n,
                    tolerance_s, src)
    return poses, scan_times[keep], keep


class ScanFolderSequence(Sequence):
    """One folder of scans with its trajectory, read lazily (scans on demand).

    `dropped_points` counts non-finite points dropped so far, `unposed_scans` the scans dropped
    for want of a pose; `notes` is what a run records about where the poses came from.
    """

    def __init__(self, folder: Path, seq_id: str, opts: dict[str, Any]) -> None:
        self.id = seq_id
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
        self.dropped_points = 0
        self.dropped_by_frame: dict[int, int] = {}
        self.notes: dict[str, Any] = {"scans": len(files)}
        if opts["poses"] == "odometry":
            from .odometry import OdometryPoses

            self.files = files
            self._times = scan_times if scan_times is not None else np.arange(len(files)) * DEFAULT_PERIOD_S
            self._odometry = OdometryPoses(self, opts)
            self._poses = None
            self.unposed_scans = 0
            self.notes.update(self._odometry.notes())
            return
        traj = P.read_trajectory(self._paths[0], opts["format"])
        if opts["calib"]:
            from .kitti import camera_to_lidar, read_calib

            traj.poses = camera_to_lidar(traj.poses, read_calib(folder / opts["calib"])["Tr"])
        poses, times, keep = attach_poses(str(folder), scan_times, traj, len(files), opts["tolerance"])
        self.files = [files[k] for k in keep]
        self._poses, self._times = poses, times
        self.unposed_scans = len(files) - len(keep)
        self.notes.update(pose_source=f"{self._paths[0].name} ({traj.format})", unposed_scans=self.unposed_scans)

    @property
    def poses(self) -> np.ndarray:
        if self._poses is None:
            self._poses = self._odometry.poses()
        return self._poses

    @property
    def times(self) -> np.ndarray:
        return self._times

    def __len__(self) -> int:
        return len(self.files)

    def points(self, i: int) -> np.ndarray:
        pts, dropped = read_scan(self.files[i])
        if dropped:
            i %= len(self)
            if i not in self.dropped_by_frame:
                self.dropped_by_frame[i] = dropped
                self.dropped_points += dropped
            log.warning("%s: dropped %d non-finite points (%d so far in sequence %s)",
                        self.files[i], dropped, self.dropped_points, self.id)
        return pts

    def identity(self) -> str:
        h = hashlib.sha256(repr(sorted((k, str(v)) for k, v in self.opts.items())).encode())
        for f in self.files:
            st = f.stat()
            h.update(f"{f.name}:{st.st_size}:{st.st_mtime_ns};".encode())
        for p in self._paths:
            if p is not None:
                h.update(p.read_bytes())
        if self.opts["calib"]:
            h.update((self.dir / self.opts["calib"]).read_bytes())
        return "folder-" + h.hexdigest()[:16]


class FolderDataset(Dataset):
    """Scans in a folder with a KITTI or TUM trajectory (`--dataset folder:PATH[,KEY=VALUE...]`);
    a folder of such folders holds one sequence each."""

    name = "folder"

    def __init__(self, arg: str | None = None) -> None:
        super().__init__(arg)
        self.root, self.opts = split_spec("folder", arg, FOLDER_OPTIONS)
        if not self.root.is_dir():
            raise DataError(f"{self.root}: not a folder of scans")

    def _folders(self) -> dict[str, Path]:
        if scan_files(self.root):
            return {Path(os.path.abspath(self.root)).name: self.root}
        subs = {p.name: p for p in sorted(self.root.iterdir()) if p.is_dir() and scan_files(p)}
        if not subs:
            raise DataError(f"{self.root}: no scans ({', '.join(SCAN_EXTENSIONS)}) in it or its subfolders")
        return subs

    def sequences(self) -> list[str]:
        return list(self._folders())

    def default_sequences(self) -> list[str]:
        """Every sequence of the folder (the protocol's test sequence ids mean nothing here)."""
        return self.sequences()

    def open(self, sequence: str) -> ScanFolderSequence:
        folders = self._folders()
        if sequence not in folders:
            raise ConfigError(f"folder dataset {self.root} has no sequence {sequence!r}; known: {', '.join(folders)}")
        return ScanFolderSequence(folders[sequence], sequence, self.opts)
