"""The `kitti` dataset: reader and writer of the KITTI odometry layout.

    ROOT/sequences/SS/velodyne/%06d.bin   float32 x, y, z, reflectance (16 bytes a point)
    ROOT/sequences/SS/calib.txt           P0..P3 and Tr (velodyne -> left camera, 3x4)
    ROOT/sequences/SS/times.txt           one timestamp (s) a frame
    ROOT/poses/SS.txt                     3x4 row-major left-camera-to-world poses

Camera poses P_i (camera i -> camera 0) become LiDAR poses inv(Tr) @ P_i @ Tr: the world is the
first frame's LiDAR frame, so z is up and x-y is the ground plane.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from ..dataset import Dataset, RecordingSequence, Sequence, drop_invalid_points, file_stats
from ..errors import DataError

log = logging.getLogger(__name__)

POINT_BYTES = 16

#: calib.txt written with simulated data: ideal pinhole cameras (f = 720 px) and a level
#: camera 0.27 m ahead of and 0.08 m below the LiDAR (KITTI's mounting, rounded).
SIM_CALIB: dict[str, np.ndarray] = {
    "P0": np.array([[720.0, 0, 620.0, 0.0], [0, 720.0, 188.0, 0], [0, 0, 1, 0]]),
    "P1": np.array([[720.0, 0, 620.0, -388.8], [0, 720.0, 188.0, 0], [0, 0, 1, 0]]),
    "P2": np.array([[720.0, 0, 620.0, 43.2], [0, 720.0, 188.0, 0], [0, 0, 1, 0]]),
    "P3": np.array([[720.0, 0, 620.0, -345.6], [0, 720.0, 188.0, 0], [0, 0, 1, 0]]),
    "Tr": np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, -0.08], [1.0, 0.0, 0.0, -0.27]]),
}


# -- readers ------------------------------------------------------------------------------
def read_bin(path: str | Path) -> tuple[np.ndarray, int]:
    """A velodyne scan (N, 4) float32 without its invalid points (non-finite or beyond
    MAX_RANGE_M: `drop_invalid_points`), and how many were dropped."""
    path = Path(path)
    try:
        size = path.stat().st_size
    except OSError as e:
        raise DataError(f"{path}: cannot read scan ({e.strerror})") from None
    if size % POINT_BYTES:
        raise DataError(f"{path}: size {size} bytes is not a multiple of {POINT_BYTES} (truncated scan?)")
    pts, dropped = drop_invalid_points(np.fromfile(path, dtype="<f4").reshape(-1, 4))
    return np.ascontiguousarray(pts, dtype=np.float32), dropped


def _numbers(path: Path, line: str, lineno: int, count: int | None) -> np.ndarray:
    try:
        vals = np.array([float(v) for v in line.split()], dtype=np.float64)
    except ValueError:
        raise DataError(f"{path}:{lineno}: not a list of numbers") from None
    if count is not None and len(vals) != count:
        raise DataError(f"{path}:{lineno}: expected {count} numbers, got {len(vals)}")
    if not np.isfinite(vals).all():
        raise DataError(f"{path}:{lineno}: non-finite value")
    return vals


def _lines(path: Path, what: str) -> list[tuple[int, str]]:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise DataError(f"{path}: missing {what}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise DataError(f"{path}: cannot read {what} ({e})") from None
    return [(k + 1, ln) for k, ln in enumerate(text.splitlines()) if ln.strip()]


def read_calib(path: str | Path) -> dict[str, np.ndarray]:
    """calib.txt as {name: 3x4 matrix}; `Tr` (or `Tr_velo_to_cam`) is required."""
    path = Path(path)
    out: dict[str, np.ndarray] = {}
    for lineno, ln in _lines(path, "calibration file"):
        key, sep, rest = ln.partition(":")
        if not sep:
            raise DataError(f"{path}:{lineno}: expected 'NAME: values'")
        out[key.strip()] = _numbers(path, rest, lineno, 12).reshape(3, 4)
    if "Tr" not in out and "Tr_velo_to_cam" in out:
        out["Tr"] = out["Tr_velo_to_cam"]
    if "Tr" not in out:
        raise DataError(f"{path}: no 'Tr' (velodyne-to-camera) entry")
    return out


def homogeneous(m34: np.ndarray) -> np.ndarray:
    """3x4 (or (n, 3, 4)) transforms as 4x4 ones."""
    m34 = np.asarray(m34, dtype=np.float64)
    out = np.zeros(m34.shape[:-2] + (4, 4))
    out[..., :3, :] = m34
    out[..., 3, 3] = 1.0
    return out


def read_poses(path: str | Path) -> np.ndarray:
    """A KITTI poses file as (n, 4, 4) camera-to-world transforms."""
    path = Path(path)
    rows = [_numbers(path, ln, k, 12) for k, ln in _lines(path, "poses file")]
    return homogeneous(np.array(rows).reshape(-1, 3, 4))


def read_times(path: str | Path) -> np.ndarray:
    """times.txt as (n,) seconds."""
    path = Path(path)
    return np.array([_numbers(path, ln, k, 1)[0] for k, ln in _lines(path, "times file")], dtype=np.float64)


def camera_to_lidar(cam_poses: np.ndarray, tr: np.ndarray) -> np.ndarray:
    """LiDAR-to-world poses (z up) from KITTI camera poses and Tr (velodyne -> camera)."""
    tr4 = homogeneous(tr) if np.shape(tr) == (3, 4) else np.asarray(tr, dtype=np.float64)
    return np.linalg.inv(tr4) @ cam_poses @ tr4


def lidar_to_camera(lidar_poses: np.ndarray, tr: np.ndarray) -> np.ndarray:
    """Inverse of camera_to_lidar: KITTI camera poses of LiDAR-to-world poses."""
    tr4 = homogeneous(tr) if np.shape(tr) == (3, 4) else np.asarray(tr, dtype=np.float64)
    return tr4 @ lidar_poses @ np.linalg.inv(tr4)


# -- the dataset --------------------------------------------------------------------------
class KittiSequence(RecordingSequence):
    """One sequence of the KITTI odometry layout, read lazily (only file names at open).

    `dropped_points` counts the invalid points dropped so far (per frame in `dropped_by_frame`).
    """

    kind = "kitti"

    def __init__(self, root: str | Path, seq_id: str) -> None:
        super().__init__(seq_id)
        self.root = Path(root)
        self.dir = self.root / "sequences" / seq_id
        vel = self.dir / "velodyne"
        if not vel.is_dir():
            raise DataError(f"{vel}: missing velodyne folder")
        self.files = sorted(vel.glob("*.bin"))
        self.calib_path = self.dir / "calib.txt"
        self.poses_path = self.root / "poses" / f"{seq_id}.txt"
        self.times_path = self.dir / "times.txt"
        self.calib = read_calib(self.calib_path)
        cam = read_poses(self.poses_path)
        times = read_times(self.times_path)
        n = len(self.files)
        if len(cam) != n:
            raise DataError(f"{self.poses_path}: {len(cam)} poses but {n} scans in {vel}")
        if len(times) != n:
            raise DataError(f"{self.times_path}: {len(times)} timestamps but {n} scans in {vel}")
        self._poses = camera_to_lidar(cam, self.calib["Tr"])
        self._times = times

    def read_points(self, i: int) -> tuple[np.ndarray, int]:
        return read_bin(self.files[i])

    def scan_name(self, i: int) -> str:
        return f"{self.files[i]} (sequence {self.id})"

    def identity_chunks(self) -> Iterable[bytes]:
        yield "".join(s + ";" for s in file_stats(self.files)).encode()
        for p in (self.calib_path, self.poses_path, self.times_path):
            yield p.read_bytes()


class KittiDataset(Dataset):
    """KITTI odometry layout under ROOT (`--dataset kitti:ROOT`)."""

    name = "kitti"

    def __init__(self, arg: str | None = None) -> None:
        super().__init__(arg)
        if not arg:
            raise DataError("kitti dataset needs a root folder: --dataset kitti:ROOT")
        self.root = Path(arg).expanduser()
        if not (self.root / "sequences").is_dir():
            raise DataError(f"{self.root / 'sequences'}: missing (expected the KITTI odometry layout)")

    def sequences(self) -> list[str]:
        return sorted(p.name for p in (self.root / "sequences").iterdir() if (p / "velodyne").is_dir())

    def open(self, sequence: str) -> KittiSequence:
        return KittiSequence(self.root, sequence)


# -- the writer ---------------------------------------------------------------------------
def _fmt_row(vals: Iterable[float]) -> str:
    return " ".join(f"{v:.17g}" for v in vals)


def write_calib(path: str | Path, calib: dict[str, np.ndarray]) -> None:
    """Write calib.txt (P0..P3, Tr and any other 3x4 entries)."""
    from ..storage import atomic_write_bytes

    lines = [f"{k}: " + _fmt_row(np.asarray(v, dtype=np.float64).reshape(-1)[:12]) for k, v in calib.items()]
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())


def write_sequence(root: str | Path, seq_id: str, sequence: Sequence, frames: int | None = None,
                   calib: dict[str, np.ndarray] | None = None, show_progress: bool = True) -> Path:
    """Write a sequence in the KITTI odometry layout under root; returns the sequence folder.

    Poses are written in the camera frame (Tr @ T @ inv(Tr)) so that `KittiDataset` reads back
    the sequence's LiDAR poses.
    """
    from ..progress import progress
    from ..storage import atomic_write_bytes

    calib = dict(SIM_CALIB if calib is None else calib)
    if "Tr" not in calib:
        raise DataError("write_sequence: calib has no 'Tr'")
    root = Path(root)
    seq_dir = root / "sequences" / seq_id
    vel = seq_dir / "velodyne"
    vel.mkdir(parents=True, exist_ok=True)
    n = len(sequence) if frames is None else min(int(frames), len(sequence))
    for old in vel.glob("*.bin"):  # a shorter rewrite must not leave stale scans behind
        if not old.stem.isdigit() or int(old.stem) >= n:
            old.unlink()
    it = progress(range(n), desc=f"simulate {seq_id}", total=n, unit="scan") if show_progress else range(n)
    for i in it:
        pts = np.ascontiguousarray(sequence.points(i), dtype="<f4")
        tmp = vel / f".{i:06d}.bin.tmp"
        pts.tofile(tmp)
        os.replace(tmp, vel / f"{i:06d}.bin")
    write_calib(seq_dir / "calib.txt", calib)
    atomic_write_bytes(seq_dir / "times.txt",
                       "".join(f"{t:.9e}\n" for t in sequence.times[:n]).encode())
    cam = lidar_to_camera(sequence.poses[:n], calib["Tr"])
    atomic_write_bytes(root / "poses" / f"{seq_id}.txt",
                       "".join(_fmt_row(p[:3].reshape(-1)) + "\n" for p in cam).encode())
    return seq_dir
