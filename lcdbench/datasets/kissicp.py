"""What the field's datasets (mulran, nclt, kitti360, kitti-raw, boreas, newer-college, helipr)
share: kiss-icp's maintained readers (`kiss_icp.datasets`, extra `lcdbench[odometry]`) built
with one-line errors, a sequence of scans with LiDAR poses, and the checks every such reader
makes (files present and whole, poses covering the scans).

Each dataset module lists where its reader departs from kiss-icp's and why; what every one of
them does differently: points are read with their intensity (kiss-icp's readers return x, y, z
only), invalid points are dropped and counted, and where poses are paired with scans by time,
a scan without a pose within `tolerance` seconds is dropped and counted instead of taking the
nearest pose however far it is.
"""

from __future__ import annotations

import datetime as _dt
import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..dataset import RecordingDataset, RecordingSequence, drop_invalid_points, file_stats, options_key
from ..errors import ConfigError, DataError
from .poses import MIN_COVERAGE, POSE_TOLERANCE_S
from .spec import split_spec

log = logging.getLogger(__name__)

#: Options every field dataset takes.
COMMON_OPTIONS: dict[str, Any] = {"tolerance": POSE_TOLERANCE_S}
COMMON_DOCS = {"tolerance": "seconds within which a scan must have a ground-truth pose (else it is dropped and counted)"}


@dataclass(frozen=True)
class Sensor:
    """A LiDAR's beam model as far as the datasets' papers and the maker's sheets state it."""

    name: str
    beams: int | None = None
    vertical_fov_deg: tuple[float, float] | None = None  # (top, bottom)

    def note(self) -> dict[str, Any]:
        """The sensor as `dataset_notes` records it."""
        out: dict[str, Any] = {"name": self.name}
        if self.beams is not None:
            out["beams"] = self.beams
        if self.vertical_fov_deg is not None:
            out["vertical_fov_deg"] = list(self.vertical_fov_deg)
        return out


HDL64E = Sensor("Velodyne HDL-64E", 64, (2.0, -24.8))
HDL32E = Sensor("Velodyne HDL-32E", 32, (10.67, -30.67))
VLP16 = Sensor("Velodyne VLP-16", 16, (15.0, -15.0))
OS1_64 = Sensor("Ouster OS1-64 (gen 1)", 64, (16.6, -16.6))
OS2_128 = Sensor("Ouster OS2-128", 128, (11.25, -11.25))
ALPHA_PRIME = Sensor("Velodyne Alpha Prime", 128, (15.0, -25.0))


def kiss_module(module: str, where: Path) -> Any:
    """`kiss_icp.datasets.<module>`, or a ConfigError saying how to install it."""
    import importlib

    try:
        return importlib.import_module(f"kiss_icp.datasets.{module}")
    except ImportError as e:
        raise ConfigError(f"{where}: this dataset is read with kiss-icp's readers: "
                          f"pip install \"lcdbench[odometry]\" ({e})") from None


def kiss_reader(module: str, cls: str, where: Path, *args: Any) -> Any:
    """kiss-icp's reader `kiss_icp.datasets.<module>.<cls>(*args)`; its failures (a file it
    could not parse, its own assertions) become one DataError naming `where`."""
    try:
        return getattr(kiss_module(module, where), cls)(*args)
    except (OSError, ValueError, IndexError, KeyError, AssertionError, SystemExit) as e:
        raise DataError(f"{where}: kiss-icp's {module} reader failed: {type(e).__name__}: {e}".rstrip(": ")) from None


def need(path: Path, what: str, folder: bool = False) -> Path:
    """`path` itself, or a DataError saying that the `what` it should be is missing."""
    if not (path.is_dir() if folder else path.is_file()):
        raise DataError(f"{path}: missing {what}")
    return path


def fixed_size_scan(path: Path, point_bytes: int) -> int:
    """The number of points of a scan of `point_bytes`-byte records; DataError when it cannot
    be read or is not a whole number of records."""
    try:
        size = path.stat().st_size
    except OSError as e:
        raise DataError(f"{path}: cannot read scan ({e.strerror})") from None
    if size % point_bytes:
        raise DataError(f"{path}: size {size} bytes is not a multiple of {point_bytes} (truncated scan?)")
    return size // point_bytes


def read_records(path: Path, dtype: np.dtype, intensity: str | None = "intensity",
                 xyz: tuple[str, str, str] = ("x", "y", "z")) -> tuple[np.ndarray, int]:
    """A scan of fixed-size records as (N, 4) float32 x, y, z, intensity (0 without one), invalid
    points dropped, and how many were."""
    n = fixed_size_scan(path, dtype.itemsize)
    rec = np.fromfile(path, dtype=dtype, count=n)
    pts = np.zeros((n, 4), np.float32)
    for k, name in enumerate(xyz):
        pts[:, k] = rec[name]
    if intensity is not None:
        pts[:, 3] = rec[intensity]
    return drop_invalid_points(pts)


def name_times(files: list[Path], scale: float, where: Path) -> np.ndarray:
    """Scan times (s) from file names that are integer timestamps in units of `scale` seconds."""
    try:
        return np.array([int(f.stem) * scale for f in files], dtype=np.float64)
    except ValueError:
        raise DataError(f"{where}: scan file names are not integer timestamps "
                        f"(e.g. {files[0].name})") from None


def read_datetimes(path: Path) -> np.ndarray:
    """KITTI's timestamps.txt (`2011-09-26 13:02:25.964389445` a line) as (n,) Unix seconds; the
    nanoseconds are kept (datetime parses microseconds only)."""
    need(path, "timestamps file")
    out = []
    for lineno, ln in enumerate(path.read_text().splitlines(), 1):
        if not ln.strip():
            continue
        try:
            day, _, frac = ln.strip().partition(".")
            t = _dt.datetime.strptime(day, "%Y-%m-%d %H:%M:%S").replace(tzinfo=_dt.timezone.utc).timestamp()
            out.append(t + (float("0." + frac) if frac else 0.0))
        except ValueError:
            raise DataError(f"{path}:{lineno}: not a timestamp 'YYYY-MM-DD HH:MM:SS.fraction'") from None
    return np.array(out, dtype=np.float64)


def covered(where: Path, scan_times: np.ndarray, pose_times: np.ndarray, tolerance_s: float) -> np.ndarray:
    """Indices of the scans with a pose time within `tolerance_s`; DataError when fewer than
    poses.MIN_COVERAGE of the scans (or fewer than 2) have one."""
    pose_times = np.sort(np.asarray(pose_times, dtype=np.float64))
    n = len(scan_times)
    if len(pose_times) == 0:
        raise DataError(f"{where}: no poses")
    at = np.clip(np.searchsorted(pose_times, scan_times), 1, max(1, len(pose_times) - 1))
    gap = np.abs(pose_times[at - 1] - scan_times)
    if len(pose_times) > 1:
        gap = np.minimum(gap, np.abs(pose_times[at] - scan_times))
    keep = np.nonzero(gap <= tolerance_s)[0]
    if len(keep) < max(2, MIN_COVERAGE * n):
        raise DataError(
            f"{where}: poses do not cover the scans: {len(keep)} of {n} scans have a pose within {tolerance_s:g} s "
            f"(poses {pose_times[0]:.3f}..{pose_times[-1]:.3f} s, scans {scan_times[0]:.3f}..{scan_times[-1]:.3f} s)")
    if len(keep) < n:
        log.warning("%s: %d of %d scans have no pose within %g s and are dropped", where, n - len(keep), n, tolerance_s)
    return keep


class FieldSequence(RecordingSequence):
    """One sequence of a field dataset: scan files with their times and LiDAR poses (z up),
    read lazily with `reader(path) -> (points, dropped)`; `aux` are the pose, time and
    calibration files its identity digests beside the scans' names, sizes and times."""

    def __init__(self, kind: str, seq_id: str, files: list[Path], times: np.ndarray, poses: np.ndarray,
                 reader: Callable[[Path], tuple[np.ndarray, int]], aux: list[Path], opts: dict[str, Any],
                 notes: dict[str, Any]) -> None:
        super().__init__(seq_id)
        self.kind = kind
        if not (len(files) == len(times) == len(poses)):
            raise DataError(f"{kind} sequence {seq_id}: {len(files)} scans, {len(times)} times, {len(poses)} poses")
        self.files, self._times, self._poses = files, np.asarray(times, np.float64), np.asarray(poses, np.float64)
        self._reader, self._aux, self.opts = reader, aux, opts
        self.notes.update(notes)

    def read_points(self, i: int) -> tuple[np.ndarray, int]:
        return self._reader(self.files[i])

    def scan_name(self, i: int) -> str:
        return f"{self.files[i]} ({self.kind} sequence {self.id})"

    def identity_chunks(self) -> Iterable[bytes]:
        yield options_key(self.opts)
        yield "".join(s + ";" for s in file_stats(self.files)).encode()
        for p in self._aux:
            yield "".join(file_stats([p])).encode()


def finish(kind: str, seq_id: str, files: list[Path], scan_times: np.ndarray, poses: np.ndarray,
           keep: np.ndarray, reader: Callable[[Path], tuple[np.ndarray, int]], aux: list[Path],
           opts: dict[str, Any], pose_source: str, sensor: Sensor, **extra: Any) -> FieldSequence:
    """The sequence of the scans `keep` (their poses `poses`, one a kept scan), with the notes
    every field dataset records: scans, unposed scans, where the poses came from, the sensor."""
    keep = np.asarray(keep, dtype=np.int64)
    notes = {"scans": len(files), "unposed_scans": int(len(files) - len(keep)), "pose_source": pose_source,
             "sensor": sensor.note(), **extra}
    return FieldSequence(kind, seq_id, [files[k] for k in keep], scan_times[keep], poses, reader, aux, opts, notes)


class FieldDataset(RecordingDataset):
    """A field dataset under PATH (`--dataset NAME:PATH[,KEY=VALUE...]`): PATH is one sequence
    or a folder of them; subclasses say what marks a sequence folder (`marker`) and open one."""

    #: Options (with defaults) of the dataset's spec: COMMON_OPTIONS and the dataset's own.
    spec_options: dict[str, Any] = COMMON_OPTIONS
    #: What a sequence folder holds (relative path), how PATH's subfolders are recognised.
    marker: str = ""

    def __init__(self, arg: str | None = None) -> None:
        super().__init__(arg)
        self.root, self.opts = split_spec(self.name, arg, self.spec_options)
        if not self.root.is_dir():
            raise DataError(f"{self.root}: not a folder (expected the {self.name} layout)")

    def sequence_marker(self) -> str:
        """The marker for these options (a subclass may make it depend on them)."""
        return self.marker

    def members(self) -> dict[str, Path]:
        mark = self.sequence_marker()
        if (self.root / mark).is_dir():
            return {self.root.resolve().name: self.root}
        subs = {p.name: p for p in sorted(self.root.iterdir()) if p.is_dir() and (p / mark).is_dir()}
        if not subs:
            raise DataError(f"{self.root}: no {self.name} sequence (a folder holding {mark}/) in it or its subfolders")
        return subs

    def describe(self) -> str:
        return f"{self.name} dataset {self.root}"
