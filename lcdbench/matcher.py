"""Matcher plugins: a distance matrix in, one reference and a confidence score per query out,
and optionally the query's best references ranked (`Matches.top_refs`, for Recall@N).

A matcher may also stream (`Matcher.stream_plan`): match blocks of query rows handed to it with
the context its plan asks for, so that the (n_query, n_ref) matrix never exists
(`lcdbench.matchers.streaming`)."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .errors import ConfigError, LcdError
from .hashing import digest
from .metrics import TOP_K  # references ranked per query in Matches.top_refs (at most): Recall@N's largest N


@dataclass
class MatchGeometry:
    """Where the frames are, for matchers whose windows are set in metres of travel.

    `ref_xy` / `query_xy` (n, 2): ground-plane positions of the reference and query frames
    (from the poses, or odometry); `d_thresh_m`: the protocol's correctness radius."""

    ref_xy: np.ndarray
    query_xy: np.ndarray
    d_thresh_m: float | None = None

    def frame_spacing_m(self) -> float:
        """Median distance travelled between consecutive reference frames (> 0)."""
        steps = np.linalg.norm(np.diff(np.asarray(self.ref_xy, dtype=np.float64), axis=0), axis=1)
        steps = steps[steps > 1e-6]
        return float(np.median(steps)) if steps.size else 1.0


def check_geometry(geometry: MatchGeometry | None, n_query: int, n_ref: int) -> None:
    """LcdError unless `geometry` (when given) has one position per query and per reference."""
    if geometry is not None and (len(geometry.ref_xy) != n_ref or len(geometry.query_xy) != n_query):
        raise LcdError(f"match geometry has {len(geometry.query_xy)} x {len(geometry.ref_xy)} frames, "
                       f"distances {(n_query, n_ref)}")




@dataclass
class Matches:
    """Per query: the predicted reference index (-1 when no candidate) and a score
    (higher = more confident). Optionally `top_refs` (n_query, min(TOP_K, n_ref)) int64: the
    query's best references, best first by the matcher's own ranking, -1 padded where it has
    fewer candidates; `top_refs[:, 0] == pred_ref`. None: the matcher does not rank."""

    pred_ref: np.ndarray
    score: np.ndarray
    top_refs: np.ndarray | None = None


def unmatched(n_query: int, n_ref: int) -> Matches:
    """The matches of queries without any candidate: pred_ref -1, score -inf, top_refs all -1."""
    return Matches(np.full(n_query, -1, np.int64), np.full(n_query, -np.inf),
                   np.full((n_query, top_k(n_ref)), -1, np.int64))


def top_k(n_ref: int) -> int:
    """The width of `Matches.top_refs` for `n_ref` references: min(TOP_K, n_ref)."""
    return min(TOP_K, max(0, int(n_ref)))


def ranked_refs(cost: np.ndarray, k: int) -> np.ndarray:
    """Per row of `cost` (n, m), the columns of its k lowest finite values, lowest first, ties
    to the lowest column; -1 padded where a row has fewer finite values. (n, k) int64."""
    cost = np.asarray(cost)
    n, m = cost.shape
    out = np.full((n, k), -1, np.int64)
    if n == 0 or m == 0 or k == 0:
        return out
    finite = np.isfinite(cost)
    sel = finite
    if k < m:
        kth = np.partition(np.where(finite, cost, np.inf), k - 1, axis=1)[:, k - 1]
        sel = finite & (cost <= kth[:, None])
    rows, cols = np.nonzero(sel)
    order = np.lexsort((cols, cost[rows, cols], rows))
    rows, cols = rows[order], cols[order]
    rank = np.arange(len(rows)) - np.searchsorted(rows, np.arange(n))[rows]
    keep = rank < k
    out[rows[keep], rank[keep]] = cols[keep]
    return out


def pad_top(top: np.ndarray | None, k: int) -> np.ndarray | None:
    """`top` (n, j <= k) widened to k columns with -1 (a ranking over fewer references)."""
    if top is None or top.shape[1] >= k:
        return top
    return np.concatenate([top, np.full((len(top), k - top.shape[1]), -1, top.dtype)], axis=1)


@dataclass(frozen=True, eq=False)
class StreamPlan:
    """What the match of one query reads, for the streaming path: the distance rows of queries
    q - `rows_before` .. q + `rows_after` (clipped to the sequence), in the reference columns up
    to the last candidate of those rows plus `cols_after`, and at least `min_cols` columns.
    Every block of queries is handed exactly that (`RowBlock`)."""

    rows_before: int = 0
    rows_after: int = 0
    cols_after: int = 0
    min_cols: int = 1


@dataclass
class RowBlock:
    """Distances of the queries q0 .. q1 - 1 with the context rows of their `StreamPlan`: `dist`
    (and the candidate mask `allowed`, None: all) hold rows r0 .. r0 + len(dist) - 1 of the
    (n_query, n_ref) problem in its reference columns 0 .. dist.shape[1] - 1; every candidate
    of those rows lies among these columns, the others are not candidates."""

    q0: int
    q1: int
    r0: int
    dist: np.ndarray
    allowed: np.ndarray | None
    n_query: int
    n_ref: int


class Matcher(ABC):
    """Base class of matchers (`_init` / `_match` behind a validating `match`).

    Subclasses set `name`, `default_conf` (every parameter's one default) and `param_docs`
    (a one-line meaning, with units, of every `default_conf` key; `lcdbench list NAME` shows
    them). Optional capabilities: streaming (`_stream_plan`, and `_match_block` / `_finish`
    where the default ones do not fit) and `warm_up` (compile kernels before a timed match)."""

    name: ClassVar[str] = ""
    default_conf: ClassVar[dict[str, Any]] = {}
    param_docs: ClassVar[dict[str, str]] = {}
    #: Parameters added after runs were recorded, with the value that behaves as before they
    #: existed: left out of `param_hash` at that value, so those runs stay current.
    hash_omit: ClassVar[dict[str, Any]] = {}

    def __init__(self, conf: dict[str, Any] | None = None) -> None:
        conf = dict(conf or {})
        unknown = set(conf) - set(self.default_conf)
        if unknown:
            raise ConfigError(
                f"matcher {self.name!r}: unknown parameter(s) {sorted(unknown)}; known: {sorted(self.default_conf)}"
            )
        self.conf = {**self.default_conf, **conf}
        self._init(self.conf)

    def _init(self, conf: dict[str, Any]) -> None:
        """Validate or precompute from the resolved conf."""

    #: Whether the last `match` (or `stream_plan`) had a candidate mask: revisit protocols, where
    #: the references are the query sequence's own earlier frames. Set before `_prepare`.
    masked: bool = False

    def _prepare(self, geometry: MatchGeometry | None) -> None:
        """Resolve anything that depends on where the frames are, or on `masked` (called
        before each `_match`)."""

    def resolved(self) -> dict[str, Any]:
        """The parameters the last `match` actually used (e.g. windows converted to frames)."""
        return {}

    def window_frames(self) -> int:
        """How many consecutive query frames the last `match` read for one query (1: each query
        on its own). A sequence shorter than this cannot be measured (the run refuses it)."""
        return 1

    def param_hash(self) -> str:
        """Digest of name and conf (less the `hash_omit` parameters at their former behaviour)."""
        conf = {k: v for k, v in self.conf.items()
                if not (k in self.hash_omit and type(v) is type(self.hash_omit[k]) and v == self.hash_omit[k])}
        return digest({"name": self.name, "conf": conf})

    def warm_up(self) -> float:
        """Compile the kernels `match` will call (numba compiles on first call), so that a timed
        match does not include it; returns the seconds spent. Default: nothing to compile, 0.0."""
        return 0.0

    @abstractmethod
    def _match(self, dist: np.ndarray, allowed: np.ndarray | None) -> Matches:
        """Match every query row of `dist` (n_query, n_ref, neither 0, no NaN), lower = more similar."""

    def match(
        self, dist: np.ndarray, allowed: np.ndarray | None = None, geometry: MatchGeometry | None = None
    ) -> Matches:
        """Validated matches. `allowed` (n_query, n_ref) bool marks the candidate references
        of each query (None: all); queries with no candidate get pred_ref -1 and score -inf.
        `geometry` tells matchers with windows in metres where the frames are."""
        dist = np.asarray(dist)
        if dist.ndim != 2:
            raise LcdError(f"distance matrix must be 2-D, got shape {dist.shape}")
        if allowed is not None and allowed.shape != dist.shape:
            raise LcdError(f"candidate mask shape {allowed.shape} != distance shape {dist.shape}")
        nq = dist.shape[0]
        check_geometry(geometry, nq, dist.shape[1])
        if dist.size == 0:
            return unmatched(nq, dist.shape[1])
        if np.isnan(dist).any():
            raise LcdError(f"{self.name}: the distance matrix contains NaN")
        self.masked = allowed is not None
        self._prepare(geometry)
        return self._checked(self._match(dist, allowed), nq, dist.shape[1])

    def _checked(self, m: Matches, n_query: int, n_ref: int) -> Matches:
        if m.pred_ref.shape != (n_query,) or m.score.shape != (n_query,):
            raise LcdError(f"matcher {self.name!r} returned wrong shapes")
        pred = m.pred_ref.astype(np.int64)
        top = m.top_refs
        if top is not None:
            top = np.asarray(top)
            k = top_k(n_ref)
            if top.shape != (n_query, k) or not np.issubdtype(top.dtype, np.integer):
                raise LcdError(f"matcher {self.name!r} returned top_refs of shape {top.shape} and dtype "
                               f"{top.dtype}; expected ({n_query}, {k}) integers")
            top = top.astype(np.int64)
            if ((top < -1) | (top >= n_ref)).any():
                raise LcdError(f"matcher {self.name!r} returned top_refs outside -1 .. {n_ref - 1}")
            if k and not np.array_equal(top[:, 0], pred):
                bad = int(np.flatnonzero(top[:, 0] != pred)[0])
                raise LcdError(f"matcher {self.name!r}: top_refs[{bad}, 0] = {top[bad, 0]} is not its "
                               f"pred_ref {pred[bad]}")
        return Matches(pred, m.score.astype(np.float64), top)

    # -- streaming -------------------------------------------------------------------------------
    def can_stream(self) -> bool:
        """Whether this matcher has a streaming path (its class implements `_stream_plan`)."""
        return type(self)._stream_plan is not Matcher._stream_plan

    def stream_plan(self, geometry: MatchGeometry | None, n_query: int, n_ref: int,
                    masked: bool = False) -> StreamPlan | None:
        """Prepare a streamed match of an (n_query, n_ref) problem (as `match` does with the
        geometry; `masked`: some references are not candidates of some queries) and return what
        each block of queries needs; None: no streaming path."""
        check_geometry(geometry, n_query, n_ref)
        if not self.can_stream():
            return None
        self.masked = bool(masked)
        self._prepare(geometry)
        plan = self._stream_plan(n_query, n_ref)
        if plan is not None and min(plan.rows_before, plan.rows_after, plan.cols_after, plan.min_cols) < 0:
            raise LcdError(f"matcher {self.name!r}: stream plan with a negative extent: {plan}")
        return plan

    def match_block(self, block: RowBlock) -> Any:
        """The part of the matches of queries block.q0 .. block.q1 - 1, after `stream_plan`;
        called for many blocks at once from several threads (or processes)."""
        return self._match_block(block)

    def finish_stream(self, parts: list[Any], n_query: int, n_ref: int) -> Matches:
        """The validated matches of all queries of an (n_query, n_ref) problem from the
        `match_block` parts of consecutive blocks that cover them, in query order."""
        return self._checked(self._finish(parts), n_query, n_ref)

    def _stream_plan(self, n_query: int, n_ref: int) -> StreamPlan | None:
        """Override to stream: what the match of one query reads (after `_prepare`). With the
        default `_match_block` the plan must be truthful (a query's match depends on nothing
        outside it) and the matcher must have no quantity taken over all rows."""
        return None

    def _match_block(self, block: RowBlock) -> Any:
        """Default: `_match` on the block's rows, its context included, kept for the block's
        own queries."""
        m = self._match(block.dist, block.allowed)
        own = slice(block.q0 - block.r0, block.q1 - block.r0)
        top = None if m.top_refs is None else pad_top(np.asarray(m.top_refs)[own], top_k(block.n_ref))
        return Matches(np.asarray(m.pred_ref)[own], np.asarray(m.score)[own], top)

    def _finish(self, parts: list[Any]) -> Matches:
        """Default: the blocks' `Matches` one after the other (top_refs when every block has them)."""
        tops = [p.top_refs for p in parts]
        top = None if any(t is None for t in tops) else np.concatenate(tops)
        return Matches(np.concatenate([p.pred_ref for p in parts]), np.concatenate([p.score for p in parts]), top)
