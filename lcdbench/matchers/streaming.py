"""Streaming matching: distances computed block by block of query rows and matched at once, so
memory is O(block x n_ref), never the (n_query, n_ref) matrix.

A `RowSource` serves distance rows and their candidate mask on demand: `FeatureRows` computes
them from features with a descriptor's distance (`Descriptor.row_distances`), `MatrixRows`
slices a matrix already in memory. `stream_match` runs any matcher that has the streaming
capability of `lcdbench.matcher.Matcher` over it: the matcher's `stream_plan` says which rows
and columns the match of a query reads (`StreamPlan`), each block of queries is handed exactly
those (`RowBlock`) through `match_block`, and `finish_stream` combines the blocks' parts. So:

- `nearest`: each block of rows is matched on its own (the default `_match_block`).
- `seqslam` / `openseqslam`: a block comes with the ds query rows its windows reach (contrast
  enhancement needs only the query's own row); each block's best anchor, its cost and the
  second best cost are kept, the global minimum of step 1 is combined at the end
  (`SeqSLAM._scores`, the full-matrix path's own last step).

In revisit mode a query's candidates are the references before it (outside the exclusion
window), so a block of queries needs only the columns up to its rows' last candidate (plus
the plan's `cols_after`: for SeqSLAM the trajectory's reach and half a contrast window): the
distances and the trajectory sums of the other columns, all masked, are never computed, half
of the work of the full matrix. Those columns could only hold infinite costs (a trajectory
through a masked entry is no candidate), and everything the full path computes over whole
rows (window statistics, a row's mean) is computed over the same values in the same order,
so the matches and scores are bit for bit those of `matcher.match` on the full matrix
(tests/test_streaming.py). A block's context rows are also rows of its neighbours: blocks are
at least twice their context (`block_rows`), so they are read and enhanced again at most half
as often as the block's own.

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
from ..matcher import MatchGeometry, Matcher, Matches, RowBlock, StreamPlan, check_geometry, unmatched
from ..threads import kernel_threads, one_blas_thread

log = logging.getLogger(__name__)

#: Bytes of distance rows (float64 temporaries included) a reader computes at once.
CHUNK_BYTES = 256 << 20
#: Query blocks per task when matching on an executor, per worker.
TASKS_PER_WORKER = 4
#: Bytes of float32 distance rows (a block's context included) a matcher is handed at once.
BLOCK_BYTES = 4 << 20
#: Granularity of query ranges and blocks, in query rows.
_BLOCK_ROWS = 16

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
        (BLAS may round the same product differently in differently shaped calls). Reads move
        forward: chunks that end before a read's first row are dropped."""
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
                cache[k] = d
            return cache[k]

        def read(lo: int, hi: int, n: int) -> tuple[np.ndarray, np.ndarray | None]:
            for old in [k for k in cache if (k + 1) * size <= lo]:
                del cache[old]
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


# -- driver -----------------------------------------------------------------------------------
@dataclass
class _Job:
    """Everything a range of queries needs (sent once to every dask worker)."""

    matcher: Matcher
    source: RowSource
    plan: StreamPlan
    block_rows: int


def block_rows(plan: StreamPlan, n_ref: int) -> int:
    """Queries per block: BLOCK_BYTES of rows with their context, at least twice the context
    and _BLOCK_ROWS, a multiple of _BLOCK_ROWS."""
    context = plan.rows_before + plan.rows_after
    rows = max(BLOCK_BYTES // (4 * max(1, n_ref)) - context, 2 * context, _BLOCK_ROWS)
    return -(-rows // _BLOCK_ROWS) * _BLOCK_ROWS


def _read_block(job: _Job, read: Reader, q0: int, q1: int) -> RowBlock:
    """The rows and columns of queries q0..q1 - 1 that their plan reads."""
    src, plan = job.source, job.plan
    nq, nr = src.shape
    r0, r1 = max(0, q0 - plan.rows_before), min(nq, q1 + plan.rows_after)
    n = nr
    if src.masked:
        n = min(nr, max(src.max_candidate(r0, r1) + 1 + plan.cols_after, plan.min_cols, 1))
    d, w = read(r0, r1, n)
    return RowBlock(q0, q1, r0, d, w, nq, nr)


def _run_range(job: _Job, q_lo: int, q_hi: int) -> list[Any]:
    """The parts of the blocks of queries q_lo..q_hi - 1, in order."""
    read = job.source.reader()
    return [job.matcher.match_block(_read_block(job, read, q0, min(q_hi, q0 + job.block_rows)))
            for q0 in range(q_lo, q_hi, job.block_rows)]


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
    defaults.STREAMING_FRAMES, for the matchers that have one (`Matcher.can_stream`)."""
    from .. import defaults

    return matcher.can_stream() and n_frames > defaults.STREAMING_FRAMES


def stream_match(matcher: Matcher, source: RowSource, geometry: MatchGeometry | None = None,
                 executor: Any = None) -> Matches:
    """Matches of every query of `source`, equal to `matcher.match` on the full matrix and mask;
    blocks on this process's threads, or with `executor` (an `Executor`; a `DaskExecutor`
    gets the job scattered to its workers once) as its tasks. BLAS runs on one thread in every
    block (the blocks are the parallelism), so the distances, and the matches, are the same
    bits wherever a block runs."""
    with one_blas_thread():
        return _stream_match(matcher, source, geometry, executor)


def _no_stream(matcher: Matcher) -> ConfigError:
    return ConfigError(f"matcher {matcher.name!r} has no streaming path (it does not implement "
                       "Matcher._stream_plan; see CONTRIBUTING.md)")


def _stream_match(matcher: Matcher, source: RowSource, geometry: MatchGeometry | None, executor: Any) -> Matches:
    if not matcher.can_stream():
        raise _no_stream(matcher)
    nq, nr = source.shape
    check_geometry(geometry, nq, nr)
    if nq == 0 or nr == 0:
        return unmatched(nq, nr)
    plan = matcher.stream_plan(geometry, nq, nr, source.masked)
    if plan is None:
        raise _no_stream(matcher)
    present = source.present()
    if not present.any():
        return unmatched(nq, nr)
    job = _Job(matcher, source, plan, block_rows(plan, nr))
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
    return matcher.finish_stream([p for r in sorted(got) for p in got[r]], nq, nr)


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
