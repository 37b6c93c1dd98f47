"""Streaming matching: distances computed block by block of query rows and matched at once, so
memory is O(block x n_ref), never the (n_query, n_ref) matrix.

A `RowSource` serves distance rows and their candidate mask on demand: `FeatureRows` computes
them from features with a descriptor's distance (`Descriptor.row_distances`), `MatrixRows`
slices a matrix already in memory. `stream_match` runs a matcher over it:

- `seqslam` / `openseqslam`: the enhanced rows go straight into SeqSLAM's rolling window
  (its contrast enhancement needs only the query's own row, the trajectory search ds + 1 rows);
  each block's best anchor, its cost and the second best cost are kept, the global minimum of
  step 1 is combined at the end (`SeqSLAM._scores`, the full-matrix path's own last step).
- `nearest`: each block of rows is matched on its own.

In revisit mode a query's candidates are the references before it (outside the exclusion
window), so a block of queries needs only the columns up to its last candidate (plus the
trajectory's reach and half a contrast window): the distances and the trajectory sums of the
other columns, all masked, are never computed, half of the work of the full matrix. Those
columns could only hold infinite costs (a trajectory through a masked entry is no candidate),
and everything the full path computes over whole rows (window statistics, a row's mean) is
computed over the same values in the same order, so the matches and scores are bit for bit
those of `matcher.match` on the full matrix (tests/test_streaming.py).

Blocks of queries are independent given the features: `stream_match` runs runs of blocks on
threads, or, with an executor (`lcdbench.executors_dask.DaskExecutor`), as tasks on
dask.distributed workers; a block whose task fails on the cluster (a worker lost more often than
the scheduler retries) is computed again in this process, so nothing finished is lost.
"""

from __future__ import annotations

import logging
import os
from abc import ABC, abstractmethod
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ConfigError, LcdError
from ..matcher import MatchGeometry, Matcher, Matches
from ..threads import kernel_threads, one_blas_thread
from .nearest import Nearest
from .seqslam import _BLOCK_ROWS, SeqSLAM, _best_and_second, _enhance_rows

log = logging.getLogger(__name__)

#: Bytes of distance rows (float64 temporaries included) a reader computes at once.
CHUNK_BYTES = 256 << 20
#: Query blocks per task when matching on an executor, per worker.
TASKS_PER_WORKER = 4

Reader = Callable[[int, int, int], tuple[np.ndarray, "np.ndarray | None"]]


class RowSource(ABC):
    """Distances (lower = more similar) and candidates of an (n_query, n_ref) problem, served
    by blocks of query rows."""

    n_query: int
    n_ref: int
    #: Whether some references are not candidates of some queries.
    masked: bool

    @property
    def shape(self) -> tuple[int, int]:
        """(n_query, n_ref)."""
        return self.n_query, self.n_ref

    @abstractmethod
    def last_candidates(self) -> np.ndarray:
        """Per query, the largest index of a candidate reference (-1: none)."""

    def present(self) -> np.ndarray:
        """Per query, whether it has a candidate reference."""
        return self.last_candidates() >= 0

    def max_candidate(self, lo: int, hi: int) -> int:
        """The largest candidate index of queries lo..hi - 1 (clipped to the sequence), -1 if none."""
        lo, hi = max(lo, 0), min(hi, self.n_query)
        return int(self.last_candidates()[lo:hi].max()) if hi > lo else -1

    @abstractmethod
    def reader(self) -> Reader:
        """A function (lo, hi, n) -> distances (hi - lo, n) float32 of queries lo..hi - 1 to
        references 0..n - 1, and their candidate mask (None: all); entries that are not
        candidates may hold any finite value. One reader per thread (it may cache)."""


class MatrixRows(RowSource):
    """Rows of a distance matrix in memory, with an optional candidate mask (n_query, n_ref)."""

    def __init__(self, dist: np.ndarray, allowed: np.ndarray | None = None) -> None:
        self.dist = np.asarray(dist)
        if self.dist.ndim != 2:
            raise LcdError(f"distance matrix must be 2-D, got shape {self.dist.shape}")
        if allowed is not None:
            allowed = np.asarray(allowed, dtype=bool)
            if allowed.shape != self.dist.shape:
                raise LcdError(f"candidate mask shape {allowed.shape} != distance shape {self.dist.shape}")
        self.allowed = allowed
        self.n_query, self.n_ref = self.dist.shape
        self.masked = allowed is not None
        if allowed is None:
            self._last = np.full(self.n_query, self.n_ref - 1, np.int64)
        else:
            any_ = allowed.any(axis=1)
            self._last = np.where(any_, self.n_ref - 1 - np.argmax(allowed[:, ::-1], axis=1), -1).astype(np.int64)

    def last_candidates(self) -> np.ndarray:
        """Per query, the largest candidate index (-1: none)."""
        return self._last

    def reader(self) -> Reader:
        """Slices of the matrix and mask."""
        def read(lo: int, hi: int, n: int) -> tuple[np.ndarray, np.ndarray | None]:
            d = self.dist[lo:hi, :n]
            if not np.isfinite(d).all():
                raise LcdError("the distance matrix contains NaN or infinite values")
            return d, None if self.allowed is None else self.allowed[lo:hi, :n]

        return read


@dataclass
class FeatureRows(RowSource):
    """Distance rows computed from features: query (n_query, d) against ref (n_ref, d) with
    `descriptor`'s distance. `exclusion` set: revisit mode, reference r is a candidate of query
    q when r < q - exclusion (Protocol.candidates); None: every reference is."""

    descriptor: Any
    query: np.ndarray
    ref: np.ndarray
    exclusion: int | None = None

    def __post_init__(self) -> None:
        if self.query.ndim != 2 or self.ref.ndim != 2 or self.query.shape[1] != self.ref.shape[1]:
            raise LcdError(f"feature shapes do not match: {self.query.shape} vs {self.ref.shape}")
        self.n_query, self.n_ref = len(self.query), len(self.ref)
        self.masked = self.exclusion is not None

    def last_candidates(self) -> np.ndarray:
        """Per query, the largest candidate index (-1: none)."""
        q = np.arange(self.n_query, dtype=np.int64)
        if self.exclusion is None:
            return np.full(self.n_query, self.n_ref - 1, np.int64)
        last = np.minimum(q - self.exclusion - 1, self.n_ref - 1)
        return np.where(last >= 0, last, -1)

    def max_candidate(self, lo: int, hi: int) -> int:
        """The largest candidate index of queries lo..hi - 1 (clipped to the sequence), -1 if none."""
        lo, hi = max(lo, 0), min(hi, self.n_query)
        if hi <= lo:
            return -1
        if self.exclusion is None:
            return self.n_ref - 1
        return max(-1, min(hi - 2 - self.exclusion, self.n_ref - 1))

    def chunk_rows(self) -> int:
        """Query rows whose distances are computed in one call (CHUNK_BYTES, a multiple of 16)."""
        rows = CHUNK_BYTES // (32 * max(1, self.n_ref))
        return int(max(_BLOCK_ROWS, min(1024, rows // _BLOCK_ROWS * _BLOCK_ROWS)))

    def reader(self) -> Reader:
        """Distances by chunks of `chunk_rows` queries, each up to its last candidate, on a
        fixed grid of rows (chunk k: rows k * chunk_rows ..), so that every distance comes from
        the same computation however the queries are split into ranges, threads or tasks
        (BLAS may round the same product differently in differently shaped calls); the last
        two chunks are kept."""
        distance = self.descriptor.row_distances(self.ref)
        size = self.chunk_rows()
        cache: dict[int, np.ndarray] = {}

        def chunk(k: int) -> np.ndarray:
            if k not in cache:
                a, b = k * size, min(self.n_query, (k + 1) * size)
                cols = self.max_candidate(a, b) + 1
                d = distance(self.query[a:b], cols) if cols > 0 else np.zeros((b - a, 0), np.float32)
                if not np.isfinite(d).all():
                    raise LcdError(f"descriptor {self.descriptor.name!r}: non-finite distances")
                for old in sorted(cache)[:-1]:
                    del cache[old]
                cache[k] = d
            return cache[k]

        def read(lo: int, hi: int, n: int) -> tuple[np.ndarray, np.ndarray | None]:
            out = np.zeros((hi - lo, n), np.float32)
            for k in range(lo // size, (hi - 1) // size + 1 if hi > lo else 0):
                d = chunk(k)
                a = max(lo, k * size)
                b = min(hi, k * size + len(d))
                cols = min(n, d.shape[1])
                out[a - lo : b - lo, :cols] = d[a - k * size : b - k * size, :cols]
            if self.exclusion is None:
                return out, None
            return out, np.arange(n)[None, :] < (np.arange(lo, hi) - self.exclusion)[:, None]

        return read


# -- SeqSLAM ---------------------------------------------------------------------------------
@dataclass
class _SeqSLAMPart:
    """What a range of queries contributes: per query the best anchor, its cost and the second
    best cost; the minimum of step 1 over its rows; enhanced rows of queries without a finite
    trajectory."""

    best: np.ndarray
    best_val: np.ndarray
    second: np.ndarray
    gmin: float
    lone_rows: dict[int, np.ndarray]


def _seqslam_range(m: SeqSLAM, src: RowSource, read: Reader, present: np.ndarray, q_lo: int, q_hi: int,
                   half: int, spatial: dict[str, Any]) -> _SeqSLAMPart:
    """SeqSLAM's `_match_rows` on rows served by `read`, each block's columns cut after its
    last candidate (module docstring); window rows hold exactly the full path's values in
    every column a block reads."""
    nq, nr = src.shape
    c, ds, B, pl, pr = m.centre, m.ds, _BLOCK_ROWS, m.pad_left, m.pad_right
    cw = m.contrast_window
    h = cw // 2 if cw > 0 else 0
    span = min(2 * h + 1, nr) if cw > 0 else 1
    n = q_hi - q_lo
    best, best_val, second = np.zeros(n, np.int64), np.full(n, np.inf), np.full(n, np.inf)
    lone: dict[int, np.ndarray] = {}
    gmin = np.inf
    R = B + ds
    window = np.zeros((R, pl + nr + pr), np.float32)
    neutral = np.zeros(R)  # per window row: the value of its pads (0 for a dropped frame)
    live = np.zeros(R, bool)  # per window row: a frame with candidates
    scratch = (np.empty(nr, np.float32), np.empty(nr, np.float32))
    total = np.empty(B * nr, np.float32)
    n_eff = valid = 0
    ref_xy = spatial.get("ref_xy")
    for q0 in range(q_lo, q_hi, B):
        b = min(B, q_hi - q0)
        top = src.max_candidate(q0 - c, q0 - c + R)  # the window's frames
        if src.masked:
            n_eff = max(n_eff, min(nr, max(top + 1 + max(pr, h), span)))
        else:
            n_eff = nr
        need = min(nr, n_eff + pr)
        new = 0
        if q0 > q_lo and ds:  # the last ds rows stay (SeqSLAM._match_rows)
            window[:ds] = window[B:]
            neutral[:ds], live[:ds] = neutral[B:], live[B:]
            # columns that were beyond the kept rows' last candidate: masked in those rows
            window[:ds, pl + valid : pl + need] = np.where(live[:ds], np.float32(np.inf), np.float32(0))[:, None]
            new = ds
        gmin = min(gmin, _fill_rows(m, read, present, q0 + new - c, n_eff, need, window[new:], neutral[new:],
                                    live[new:]))
        valid = need
        if need == nr:
            window[:, pl + nr :] = neutral[:, None]
        if top < 0:
            continue  # no candidate in the window: no query of the block is present
        cost = m._block_costs(window, b, n_eff, scratch, total[: B * n_eff].reshape(B, n_eff))
        sp = {} if ref_xy is None else {"ref_xy": ref_xy[:n_eff], "radius_m": spatial["radius_m"]}
        bb, bv, sv = _best_and_second(cost, half, **sp)
        i0 = q0 - q_lo
        best[i0 : i0 + b], best_val[i0 : i0 + b], second[i0 : i0 + b] = bb, bv, sv
        for i in np.nonzero(present[q0 : q0 + b] & ~np.isfinite(bv))[0]:
            row = np.full(nr, np.inf, np.float32)
            row[:need] = window[c + i, pl : pl + need]
            lone[q0 + int(i)] = row
    return _SeqSLAMPart(best, best_val, second, gmin, lone)


def _fill_rows(m: SeqSLAM, read: Reader, present: np.ndarray, a: int, n_eff: int, need: int,
               rows: np.ndarray, neutral: np.ndarray, live: np.ndarray) -> float:
    """SeqSLAM._fill for the window rows `rows` of frames a, a + 1, .., columns up to `need`:
    the enhanced first n_eff columns, masked (+inf) ones up to `need`, the left pad; `neutral`
    and `live` per row. Returns the minimum over candidate entries."""
    pl = m.pad_left
    nq, nr, count = len(present), rows.shape[1] - pl - m.pad_right, len(rows)
    rows[...] = 0.0
    neutral[...] = 0.0
    live[...] = False
    lo, hi = max(a, 0), min(a + count, nq)
    if hi <= lo:
        return np.inf
    d, w = read(lo, hi, n_eff)
    mid = rows[lo - a : hi - a]
    inner = mid[:, pl : pl + n_eff]
    gmin = _enhance_rows(d, w, 0, hi - lo, m.contrast_window, inner)
    mid[:, pl + n_eff : pl + need] = np.inf
    if w is None:
        nt = inner.mean(axis=1, dtype=np.float64)
    else:
        # the full path's row sum over all nr columns (the same pairwise sum, bit for bit)
        full = np.zeros((hi - lo, nr), np.float32)
        full[:, :n_eff] = np.where(w, inner, 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            nt = full.sum(axis=1, dtype=np.float64) / w.sum(axis=1)
    pres = present[lo:hi]
    nt = np.where(pres, nt, 0.0)
    mid[:, :pl] = nt[:, None]
    mid[~pres] = 0.0
    neutral[lo - a : hi - a], live[lo - a : hi - a] = nt, pres
    return gmin


# -- nearest ----------------------------------------------------------------------------------
@dataclass
class _NearestPart:
    pred: np.ndarray
    score: np.ndarray


def _nearest_range(m: Nearest, src: RowSource, read: Reader, q_lo: int, q_hi: int, chunk: int) -> _NearestPart:
    """Nearest._match on chunks of rows, each cut after its last candidate."""
    pred, score = np.full(q_hi - q_lo, -1, np.int64), np.full(q_hi - q_lo, -np.inf)
    for a in range(q_lo, q_hi, chunk):
        b = min(q_hi, a + chunk)
        top = src.max_candidate(a, b)
        if top < 0:
            continue
        d, w = read(a, b, top + 1)
        got = m._match(d, w)
        pred[a - q_lo : b - q_lo], score[a - q_lo : b - q_lo] = got.pred_ref, got.score
    return _NearestPart(pred, score)


# -- driver -----------------------------------------------------------------------------------
@dataclass
class _Job:
    """Everything a range of queries needs (sent once to every dask worker)."""

    matcher: Matcher
    source: RowSource
    present: np.ndarray
    half: int
    spatial: dict[str, Any]


def _run_range(job: _Job, q_lo: int, q_hi: int, read: Reader | None = None) -> Any:
    read = read or job.source.reader()
    if isinstance(job.matcher, SeqSLAM):
        return _seqslam_range(job.matcher, job.source, read, job.present, q_lo, q_hi, job.half, job.spatial)
    chunk = job.source.chunk_rows() if isinstance(job.source, FeatureRows) else 256
    return _nearest_range(job.matcher, job.source, read, q_lo, q_hi, chunk)


def match_range(task: tuple[_Job, int, int]) -> Any:
    """The part of the matches of queries q_lo..q_hi - 1 (task = (job, q_lo, q_hi)): a task
    that runs anywhere (a thread, a dask worker)."""
    job, q_lo, q_hi = task
    with one_blas_thread():
        return _run_range(job, q_lo, q_hi)


def query_ranges(n_query: int, parts: int, masked: bool) -> list[tuple[int, int]]:
    """`parts` ranges of whole blocks covering the queries, of about equal work: equal counts,
    or with a revisit mask (work growing with the query index) equal areas."""
    n_blocks = -(-n_query // _BLOCK_ROWS)
    parts = max(1, min(parts, n_blocks))
    frac = np.sqrt(np.arange(parts + 1) / parts) if masked else np.arange(parts + 1) / parts
    edges = sorted({min(n_query, _BLOCK_ROWS * int(round(n_blocks * f))) for f in frac} | {0, n_query})
    return [(a, b) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def streams(matcher: Matcher, n_frames: int) -> bool:
    """Whether `lcdbench run` matches a sequence of `n_frames` by the streaming path: above
    defaults.STREAMING_FRAMES, for the matchers that have one."""
    from .. import defaults

    return isinstance(matcher, (SeqSLAM, Nearest)) and n_frames > defaults.STREAMING_FRAMES


def stream_match(matcher: Matcher, source: RowSource, geometry: MatchGeometry | None = None,
                 executor: Any = None) -> Matches:
    """Matches of every query of `source`, equal to `matcher.match` on the full matrix and mask;
    blocks on this process's threads, or with `executor` (an `Executor`; a `DaskExecutor`
    gets the job scattered to its workers once) as its tasks. BLAS runs on one thread in every
    block (the blocks are the parallelism), so the distances, and the matches, are the same
    bits wherever a block runs."""
    with one_blas_thread():
        return _stream_match(matcher, source, geometry, executor)


def _stream_match(matcher: Matcher, source: RowSource, geometry: MatchGeometry | None, executor: Any) -> Matches:
    if not isinstance(matcher, (SeqSLAM, Nearest)):
        raise ConfigError(f"matcher {matcher.name!r} has no streaming path (seqslam, openseqslam and nearest have)")
    nq, nr = source.shape
    if geometry is not None and (len(geometry.ref_xy) != nr or len(geometry.query_xy) != nq):
        raise LcdError(f"match geometry has {len(geometry.query_xy)} x {len(geometry.ref_xy)} frames, distances {(nq, nr)}")
    if nq == 0 or nr == 0:
        return Matches(np.full(nq, -1, np.int64), np.full(nq, -np.inf))
    matcher._prepare(geometry)
    present = source.present()
    if not present.any():
        return Matches(np.full(nq, -1, np.int64), np.full(nq, -np.inf))
    seqslam = isinstance(matcher, SeqSLAM)
    half = matcher.rwindow // 2 if seqslam else 0
    job = _Job(matcher, source, present, half, matcher._spatial() if seqslam else {})
    if executor is None:
        threads = kernel_threads(os.cpu_count() or 1)
        ranges = query_ranges(nq, threads, source.masked)
        if len(ranges) == 1:
            parts = [_run_range(job, *ranges[0])]
        else:
            with ThreadPoolExecutor(len(ranges)) as pool:
                parts = list(pool.map(lambda r: _run_range(job, *r), ranges))
        got = dict(zip(ranges, parts))
    else:
        got = _on_executor(executor, job, nq)
    ranges = sorted(got)
    if not seqslam:
        pred = np.concatenate([got[r].pred for r in ranges])
        score = np.concatenate([got[r].score for r in ranges])
        return Matches(pred, score)
    parts = [got[r] for r in ranges]
    lone: dict[int, np.ndarray] = {}
    for p in parts:
        lone.update(p.lone_rows)
    m = matcher._scores(present, np.concatenate([p.best for p in parts]), np.concatenate([p.best_val for p in parts]),
                        np.concatenate([p.second for p in parts]), min(p.gmin for p in parts), lone, half, job.spatial)
    return Matches(m.pred_ref.astype(np.int64), m.score.astype(np.float64))


def _on_executor(executor: Any, job: _Job, nq: int) -> dict[tuple[int, int], Any]:
    """Ranges of queries as tasks of `executor`; a range whose task failed is computed here."""
    client = getattr(executor, "client", None)
    workers = 1
    payload: Any = job
    if client is not None:
        workers = max(1, len(client.scheduler_info().get("workers", {})))
        payload = client.scatter(job, broadcast=True, hash=False)
    ranges = query_ranges(nq, TASKS_PER_WORKER * workers, job.source.masked)
    tasks = [(payload, a, b) for a, b in ranges]
    got: dict[tuple[int, int], Any] = {}
    for (_, a, b), outcome in executor.run(match_range, tasks):
        if isinstance(outcome, LcdError):
            raise outcome
        if isinstance(outcome, BaseException):
            log.warning("queries %d-%d failed on the executor (%s: %s); computing them here", a, b - 1,
                        type(outcome).__name__, outcome)
            outcome = _run_range(job, a, b)
        got[(a, b)] = outcome
    return got
