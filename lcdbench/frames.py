"""Sequence helpers: frame slices, timing, read-ahead, pose and array digests. The dataset
contract itself (`Sequence`, `Dataset`, ...) lives in `lcdbench.dataset` and is re-exported here."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from .hashing import bytes_digest
from .dataset import (Dataset, DropCounter, Frame, RecordingDataset, RecordingSequence, Sequence,
                      drop_invalid_points)

__all__ = ["Dataset", "DropCounter", "Frame", "HeadSequence", "RecordingDataset", "RecordingSequence", "Sequence",
           "SlicedSequence", "TimedSequence", "drop_invalid_points", "dropped_points", "hash_arrays",
           "iter_points", "pose_xy_yaw"]

class SlicedSequence(Sequence):
    """The frames `frames` (a slice: start, stop, step >= 1) of another sequence; frame i here
    is frame `start + i * step` there. Its identity is the base's with `[start:stop:step]`,
    `[:stop]` for a head (as HeadSequence always wrote it)."""

    def __init__(self, base: Sequence, frames: slice) -> None:
        from .errors import ConfigError

        if frames.step is not None and frames.step < 1:
            raise ConfigError(f"frame slice step must be >= 1, got {frames.step}")
        self.base = base
        self.id = base.id
        r = range(len(base))[frames]
        # one form for one set of frames: stop just past the last one, step 1 when one frame
        self.range = range(r.start, r[-1] + 1, r.step if len(r) > 1 else 1) if r else range(0)
        self.start, self.stop, self.step = self.range.start, self.range.stop, self.range.step

    @property
    def poses(self) -> np.ndarray:
        return self.base.poses[self.start : self.stop : self.step]

    @property
    def times(self) -> np.ndarray:
        return self.base.times[self.start : self.stop : self.step]

    def __len__(self) -> int:
        return len(self.range)

    def points(self, i: int) -> np.ndarray:
        if not 0 <= i < len(self.range):
            raise IndexError(i)
        return self.base.points(self.range[i])

    def identity(self) -> str:
        if self.start == 0 and self.step == 1:
            return f"{self.base.identity()}[:{self.stop}]"
        return f"{self.base.identity()}[{self.start}:{self.stop}:{self.step}]"

    @property
    def concurrent_points(self) -> bool:  # type: ignore[override]
        return self.base.concurrent_points


class HeadSequence(SlicedSequence):
    """The first `n` frames of another sequence (quick runs and tests)."""

    def __init__(self, base: Sequence, n: int) -> None:
        super().__init__(base, slice(0, max(0, int(n))))
        self.n = len(self)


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
    parts = []
    for a in arrays:
        a = np.ascontiguousarray(a)
        parts += [str((a.shape, a.dtype.str)).encode(), a.tobytes()]
    return bytes_digest(*parts)


def pose_xy_yaw(poses: np.ndarray) -> np.ndarray:
    """Ground-plane position and heading (n, 3) of sensor-to-world poses (n, 4, 4)."""
    poses = np.asarray(poses, dtype=np.float64)
    yaw = np.arctan2(poses[:, 1, 0], poses[:, 0, 0])
    return np.stack([poses[:, 0, 3], poses[:, 1, 3], yaw], axis=1)
