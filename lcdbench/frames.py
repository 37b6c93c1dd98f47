"""Frames, sequences and datasets: what every data loader yields (DESIGN.md, Dataset)."""

from __future__ import annotations

import hashlib
import logging
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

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
        """Scan i as (N, 4) float32 in the sensor frame (non-finite points already dropped)."""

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


class HeadSequence(Sequence):
    """The first `n` frames of another sequence (quick runs and tests)."""

    def __init__(self, base: Sequence, n: int) -> None:
        self.base = base
        self.n = min(int(n), len(base))
        self.id = base.id

    @property
    def poses(self) -> np.ndarray:
        return self.base.poses[: self.n]

    @property
    def times(self) -> np.ndarray:
        return self.base.times[: self.n]

    def points(self, i: int) -> np.ndarray:
        if not 0 <= i < self.n:
            raise IndexError(i)
        return self.base.points(i)

    def identity(self) -> str:
        return f"{self.base.identity()}[:{self.n}]"

    @property
    def concurrent_points(self) -> bool:  # type: ignore[override]
        return self.base.concurrent_points


class DropCounter:
    """Bookkeeping of the non-finite points a reader drops: `dropped_points` in all,
    `dropped_by_frame` per frame (a frame read twice counts once)."""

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
        log.warning("%s: dropped %d non-finite points (%d so far)", where, dropped, self.dropped_points)


def dropped_points(seq: Sequence) -> int:
    """Non-finite points the underlying reader dropped so far (0 for readers that drop none);
    follows wrappers (`.base`) down to the reader."""
    while seq is not None:
        n = getattr(seq, "dropped_points", None)
        if isinstance(n, int):
            return n
        seq = getattr(seq, "base", None)
    return 0


class TimedSequence(Sequence):
    """Another sequence, counting the seconds spent reading (or simulating) scans."""

    def __init__(self, base: Sequence) -> None:
        self.base = base
        self.id = base.id
        self.read_s = 0.0

    @property
    def poses(self) -> np.ndarray:
        return self.base.poses

    @property
    def times(self) -> np.ndarray:
        return self.base.times

    def points(self, i: int) -> np.ndarray:
        import time

        t0 = time.perf_counter()
        try:
            return self.base.points(i)
        finally:
            self.read_s += time.perf_counter() - t0

    def identity(self) -> str:
        return self.base.identity()

    @property
    def concurrent_points(self) -> bool:  # type: ignore[override]
        return self.base.concurrent_points


def iter_points(seq: Sequence, frames: range, threads: int = 1, ahead: int = 4) -> Iterator[np.ndarray]:
    """The scans of `frames`, in order. With threads > 1 and a sequence whose `points` may run
    concurrently (`concurrent_points`, e.g. the simulator: per-frame seeded, so the bytes do not
    depend on the order), up to `ahead` frames are read ahead on a thread pool; the first frame
    is read here (it may build lazy state). A TimedSequence is charged the time this iterator
    waits for its scans, not the sum over threads."""
    import time
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    timed = seq if isinstance(seq, TimedSequence) else None
    base = timed.base if timed is not None else seq
    if threads <= 1 or len(frames) < 3 or not seq.concurrent_points:
        for i in frames:
            yield seq.points(i)
        return
    yield seq.points(frames[0])
    with ThreadPoolExecutor(threads) as pool:
        pending = deque(pool.submit(base.points, i) for i in frames[1 : 1 + ahead])
        nxt = 1 + ahead
        while pending:
            job = pending.popleft()
            if nxt < len(frames):
                pending.append(pool.submit(base.points, frames[nxt]))
                nxt += 1
            t0 = time.perf_counter()
            pts = job.result()
            if timed is not None:
                timed.read_s += time.perf_counter() - t0
            yield pts


def hash_arrays(*arrays: np.ndarray) -> str:
    """A short, stable hex digest of arrays' bytes, shapes and dtypes."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str((a.shape, a.dtype.str)).encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def pose_xy_yaw(poses: np.ndarray) -> np.ndarray:
    """Ground-plane position and heading (n, 3) of sensor-to-world poses (n, 4, 4)."""
    poses = np.asarray(poses, dtype=np.float64)
    yaw = np.arctan2(poses[:, 1, 0], poses[:, 0, 0])
    return np.stack([poses[:, 0, 3], poses[:, 1, 3], yaw], axis=1)
