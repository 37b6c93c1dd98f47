"""The dataset contract: frames, sequences and datasets, what every data loader yields.

A dataset plugin subclasses `Dataset` (or `RecordingDataset`, one recording a sequence) and
returns `Sequence`s; a reader of recorded files may subclass `RecordingSequence` for the poses,
times, dropped-point bookkeeping and identity digest that every such reader repeats. Readers drop
the points that `drop_invalid_points` rejects and count them (`DropCounter`).
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .hashing import bytes_digest
log = logging.getLogger(__name__)

#: Points farther than this from the sensor (metres) are dropped like non-finite ones: no LiDAR
#: ranges that far, so they are sentinel or corrupt values.
MAX_RANGE_M = 10_000.0


def drop_invalid_points(pts: np.ndarray) -> tuple[np.ndarray, int]:
    """(N, 4) points without the rows that are non-finite or farther than MAX_RANGE_M from the
    sensor, and how many were dropped (the same array when none is)."""
    xyz = pts[:, :3]
    with np.errstate(over="ignore", invalid="ignore"):
        r2 = np.einsum("ij,ij->i", xyz, xyz)
        ok = (r2 <= MAX_RANGE_M**2) & np.isfinite(pts[:, 3])  # a NaN or inf coordinate fails the range test
    dropped = int(len(pts) - np.count_nonzero(ok))
    return (np.ascontiguousarray(pts[ok]) if dropped else pts), dropped


@dataclass(frozen=True)
class Frame:
    """One LiDAR scan: points (N, 4) float32 x, y, z, intensity in the sensor frame,
    the 4x4 sensor-to-world pose and the timestamp in seconds."""

    index: int
    points: np.ndarray
    pose: np.ndarray
    timestamp: float


class Sequence(ABC):
    """An ordered, lazily read run of frames with known sensor-to-world poses."""

    #: Sequence id, e.g. "00".
    id: str

    @property
    @abstractmethod
    def poses(self) -> np.ndarray:
        """All sensor-to-world poses, (n, 4, 4) float64, without reading any scan."""

    @property
    @abstractmethod
    def times(self) -> np.ndarray:
        """Timestamps in seconds, (n,) float64."""

    @abstractmethod
    def points(self, i: int) -> np.ndarray:
        """Scan i as (N, 4) float32 in the sensor frame (invalid points already dropped:
        `drop_invalid_points`)."""

    @abstractmethod
    def identity(self) -> str:
        """A string that changes whenever the scans or poses change (used in cache keys)."""

    #: Whether `points` may be called from several threads at once (iter_points reads ahead).
    concurrent_points: bool = False

    def __len__(self) -> int:
        return int(self.poses.shape[0])

    def frame(self, i: int) -> Frame:
        """Frame i with its points, pose and timestamp."""
        return Frame(i, self.points(i), self.poses[i], float(self.times[i]))

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self.frame(i)


class Dataset(ABC):
    """A dataset plugin: a named source of sequences.

    Built from the `--dataset` spec: `name` or `name:ARG` (e.g. `kitti:/data/kitti/dataset`);
    ARG reaches the constructor as `arg`.
    """

    #: Registry name, e.g. "sim" or "kitti".
    name: str = ""
    #: True for simulated data: every table and figure made from it says SIMULATED.
    simulated: bool = False

    def __init__(self, arg: str | None = None) -> None:
        self.arg = arg

    @abstractmethod
    def sequences(self) -> list[str]:
        """The ids of the sequences available."""

    @abstractmethod
    def open(self, sequence: str) -> Sequence:
        """Open one sequence lazily; raises DataError naming the file when it cannot."""

    def spec(self) -> str:
        """The dataset spec that recreates this dataset (`name` or `name:arg`)."""
        return self.name if self.arg is None else f"{self.name}:{self.arg}"


class RecordingDataset(Dataset):
    """A dataset of recordings, each one sequence (a folder of scans, a bag): subclasses list
    them in `members()` (sequence id -> path) and open one with `open_member`."""

    def describe(self) -> str:
        """The dataset as an error message names it."""
        return f"{self.name} dataset {self.arg}"

    @abstractmethod
    def members(self) -> dict[str, Path]:
        """Sequence id -> the recording's path, in order."""

    @abstractmethod
    def open_member(self, path: Path, sequence: str) -> Sequence:
        """Open the recording at `path` as sequence `sequence`."""

    def sequences(self) -> list[str]:
        return list(self.members())

    def default_sequences(self) -> list[str]:
        """Every recording (the protocol's test sequence ids mean nothing here)."""
        return self.sequences()

    def open(self, sequence: str) -> Sequence:
        from .errors import ConfigError

        members = self.members()
        if sequence not in members:
            raise ConfigError(f"{self.describe()} has no sequence {sequence!r}; known: {', '.join(members)}")
        return self.open_member(members[sequence], sequence)


class DropCounter:
    """Bookkeeping of the invalid points (non-finite or beyond MAX_RANGE_M) a reader drops:
    `dropped_points` in all, `dropped_by_frame` per frame (a frame read twice counts once)."""

    dropped_points: int = 0
    dropped_by_frame: dict[int, int]

    def count_dropped(self, i: int, dropped: int, where: str) -> None:
        """Record `dropped` points of frame `i` (read from `where`) and log it once per frame."""
        if not dropped:
            return
        if not hasattr(self, "dropped_by_frame"):
            self.dropped_by_frame = {}
        if i in self.dropped_by_frame:
            return
        self.dropped_by_frame[i] = dropped
        self.dropped_points += dropped
        log.warning("%s: dropped %d non-finite points or points beyond %g km (%d so far)", where, dropped,
                    MAX_RANGE_M / 1000, self.dropped_points)


def file_stats(files: Iterable[Path]) -> list[str]:
    """`name:size:mtime_ns` of each file, the part of an identity that notices a rewritten scan."""
    out = []
    for f in files:
        st = f.stat()
        out.append(f"{f.name}:{st.st_size}:{st.st_mtime_ns}")
    return out


def options_key(opts: dict[str, Any], defaults: dict[str, Any] | None = None) -> bytes:
    """A reader's options as identity bytes; options named in `defaults` enter only when they
    differ from their default, so adding an option keeps the identities of existing runs."""
    defaults = defaults or {}
    items = [(k, str(v)) for k, v in opts.items() if k not in defaults or v != defaults[k]]
    return repr(sorted(items)).encode()


class RecordingSequence(DropCounter, Sequence):
    """A recorded sequence (a folder of scans, a bag, a KITTI sequence) read from files.

    Subclasses fill `_times` (n,) and `_poses` (n, 4, 4) at open, or leave `_poses` None and set
    `_odometry` (an object with `poses()`, computed on first use); write `read_points(i)` and
    `scan_name(i)` (dropped points are counted here) and `identity_chunks()` (the bytes the
    identity digests, prefixed by `kind`).
    """

    #: The identity's prefix, e.g. "folder".
    kind: str = "recording"

    def __init__(self, seq_id: str) -> None:
        self.id = seq_id
        self.dropped_points = 0
        self.dropped_by_frame: dict[int, int] = {}
        self.notes: dict[str, Any] = {}
        self._poses: np.ndarray | None = None
        self._times: np.ndarray = np.zeros(0)
        self._odometry: Any = None

    @property
    def poses(self) -> np.ndarray:
        if self._poses is None:
            self._poses = self._odometry.poses()
        return self._poses

    @property
    def times(self) -> np.ndarray:
        return self._times

    def __len__(self) -> int:
        return len(self._times)

    def points(self, i: int) -> np.ndarray:
        i = range(len(self))[i]
        pts, dropped = self.read_points(i)
        if dropped:
            self.count_dropped(i, dropped, self.scan_name(i))
        return pts

    @abstractmethod
    def read_points(self, i: int) -> tuple[np.ndarray, int]:
        """Scan i (0 <= i < n) without its invalid points, and how many were dropped."""

    @abstractmethod
    def scan_name(self, i: int) -> str:
        """Where scan i comes from, as a log line names it."""

    @abstractmethod
    def identity_chunks(self) -> Iterable[bytes]:
        """The bytes the identity digests: options, file stats, pose and time files."""

    def identity(self) -> str:
        return f"{self.kind}-{bytes_digest(*self.identity_chunks())}"
