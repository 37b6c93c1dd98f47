"""Candidate prefilter for very long sequences: SeqSLAM's trajectory search only in bands around
each query's top-k references by feature distance. Approximate, unlike the streaming path.

1. Top-k: for every query, the k references nearest in feature space (squared Euclidean, exact
   k-NN with a faiss flat index, `faiss-cpu`). In revisit mode only the query's candidates
   count (references before it, outside the exclusion window): queries are taken in blocks, the
   index grows with the references that became candidates of the whole block, and the few that
   are candidates of only part of it are compared directly, so the k are exact there too.
2. Anchors: the references within `band` frames of a top-k reference (candidates only).
3. For each anchor, the trajectory cost of SeqSLAM (`contrast_window` 0, the default: the
   costs are raw distances) over the same velocities and window as the full path; distances
   are computed for the columns the block's trajectories reach, nothing else, and the costs
   summed by a compiled kernel (`prefilter_kernel`). The best anchor,
   its cost and the second best (outside Rwindow) among the anchors evaluated give the score
   by the matcher's own step 3 (`Matcher.finish_stream` on `TrajectoryPart`s, SeqSLAM's
   `_scores`); `top_refs` ranks the anchors evaluated by their cost.

It works for any matcher whose stream plan is a `TrajectoryPlan` (`seqslam`, `openseqslam`):
the windows, trajectory offsets and exclusion come from the plan, nothing else of the matcher.

What differs from the exact path (`lcdbench.matchers.streaming`): a trajectory whose anchor is
no band's is never scored; the second best is the best of the evaluated anchors outside the
exclusion (a lower bound of the true second cost is not known, so ratios can be higher); the
value of references beyond the sequence ends (SeqSLAM pads with the row mean) is the mean of
the row's distances computed for the block; the distance of the prefilter is squared
Euclidean whatever the descriptor's (it only chooses candidates; costs use the descriptor's).
Its effect on accuracy is measured against the exact path (`test_prefilter_accuracy_vs_exact` in tests/benchmarks/test_bench_streaming.py,
README "Long sequences").

Memory: O(n k) for the candidates plus O(block x columns reached) per thread; time
O(n^2 d) for the flat k-NN (BLAS) plus O(n k band velocities ds) for the trajectories.
"""

from __future__ import annotations

import logging
import os
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from ..errors import ConfigError, LcdError
from ..matcher import MatchGeometry, Matcher, Matches, top_k, unmatched
from ..threads import kernel_threads, one_blas_thread
from .trajectory import TrajectoryPart, TrajectoryPlan

log = logging.getLogger(__name__)

#: Queries whose top-k are searched at once.
SEARCH_BLOCK = 1024
#: Queries whose trajectories are scored at once.
SCORE_BLOCK = 64


def _faiss() -> Any:
    try:
        import faiss
    except ImportError as e:  # pragma: no cover - the extra is installed in CI
        raise ConfigError("the candidate prefilter needs faiss: pip install 'lcdbench[faiss]' (faiss-cpu)") from e
    return faiss


def topk_references(query: np.ndarray, ref: np.ndarray, k: int, exclusion: int | None = None) -> np.ndarray:
    """Indices (n_query, k) of each query's k nearest references (squared Euclidean, nearest
    first, -1 where it has fewer than k candidates). `exclusion` set: revisit mode, reference r
    is a candidate of query q when r < q - exclusion."""
    if k < 1:
        raise ConfigError(f"prefilter k must be >= 1, got {k}")
    faiss = _faiss()
    q = np.ascontiguousarray(query, np.float32)
    r = np.ascontiguousarray(ref, np.float32)
    nq, nr = len(q), len(r)
    out = np.full((nq, k), -1, np.int64)
    index = faiss.IndexFlatL2(r.shape[1])
    if exclusion is None:
        index.add(r)
        for a in range(0, nq, SEARCH_BLOCK):
            _, idx = index.search(q[a : a + SEARCH_BLOCK], min(k, nr))
            out[a : a + SEARCH_BLOCK, : idx.shape[1]] = idx
        return out
    added = 0
    for a in range(0, nq, SEARCH_BLOCK):
        b = min(nq, a + SEARCH_BLOCK)
        common = int(np.clip(a - exclusion, 0, nr))  # candidates of every query of the block
        if common > added:
            index.add(r[added:common])
            added = common
        if added:
            dist, idx = index.search(q[a:b], min(k, added))
        else:
            dist, idx = np.zeros((b - a, 0), np.float32), np.zeros((b - a, 0), np.int64)
        top = int(np.clip(b - 1 - exclusion, 0, nr))  # candidates of some query of the block
        if top > added:
            extra = np.arange(added, top)
            d = _sq(q[a:b], r[extra])
            d[extra[None, :] >= (np.arange(a, b) - exclusion)[:, None]] = np.inf
            dist = np.concatenate([dist, d.astype(np.float32)], axis=1)
            idx = np.concatenate([idx, np.broadcast_to(extra, d.shape)], axis=1)
            order = np.argsort(dist, axis=1, kind="stable")[:, :k]
            dist = np.take_along_axis(dist, order, 1)
            idx = np.where(np.isfinite(dist), np.take_along_axis(idx, order, 1), -1)
        out[a:b, : idx.shape[1]] = idx[:, :k]
    return out


def _sq(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a64, b64 = a.astype(np.float64), b.astype(np.float64)
    return np.maximum((a64 * a64).sum(1)[:, None] + (b64 * b64).sum(1)[None, :] - 2.0 * a64 @ b64.T, 0.0)


class _Scorer:
    """SeqSLAM trajectory costs of anchors given by candidates, block by block of queries."""

    def __init__(self, plan: TrajectoryPlan, descriptor: Any, query: np.ndarray, ref: np.ndarray,
                 exclusion: int | None, cand: np.ndarray, band: int, present: np.ndarray) -> None:
        self.plan, self.descriptor, self.query, self.ref = plan, descriptor, query, ref
        self.exclusion, self.cand, self.band, self.present = exclusion, cand, band, present
        self.nq, self.nr = len(query), len(ref)
        self.lo_reach, self.hi_reach = int(plan.offsets.min()), int(plan.offsets.max())

    def anchors(self, q: int) -> np.ndarray:
        """The query's anchors: candidate references within `band` of one of its top-k."""
        c = self.cand[q]
        c = c[c >= 0]
        if not len(c):
            return np.zeros(0, np.int64)
        a = np.unique((c[:, None] + np.arange(-self.band, self.band + 1)[None, :]).ravel())
        a = a[(a >= 0) & (a < self.nr)]
        if self.exclusion is not None:
            a = a[a < q - self.exclusion]
        return a

    def block(self, q0: int, q1: int, half: int, spatial: dict[str, Any]) -> TrajectoryPart:
        """best, best_val, second of queries q0..q1 - 1 and the minimum candidate distance seen."""
        from .prefilter_kernel import anchor_costs

        c, ds = self.plan.centre, self.plan.ds
        n = q1 - q0
        best, best_val, second = np.zeros(n, np.int64), np.full(n, np.inf), np.full(n, np.inf)
        top = np.full((n, top_k(self.nr)), -1, np.int64)
        anchors = [self.anchors(q) for q in range(q0, q1)]
        if not any(len(a) for a in anchors):
            return TrajectoryPart(self.present[q0:q1], best, best_val, second, np.inf, top=top)
        cols = np.unique(np.concatenate([a for a in anchors if len(a)])[:, None]
                         + np.arange(self.lo_reach, self.hi_reach + 1)[None, :])
        cols = cols[(cols >= 0) & (cols < self.nr)]
        r_lo, r_hi = max(q0 - c, 0), min(q1 - c + ds, self.nq)  # window frames of the block
        d = self.descriptor.distance(self.query[r_lo:r_hi], self.ref[cols]).astype(np.float64)
        frames = np.arange(r_lo, r_hi)
        if self.exclusion is not None:
            ok = cols[None, :] < (frames - self.exclusion)[:, None]
        else:
            ok = np.ones(d.shape, bool)
        with np.errstate(invalid="ignore"):
            neutral = np.where(ok, d, 0.0).sum(1) / np.maximum(ok.sum(1), 1)
        live = ok & self.present[frames][:, None]
        gmin = float(d[live].min()) if live.any() else np.inf
        # one padded table: column 0 = the row's neutral value (references beyond the ends),
        # then the computed columns; masked entries +inf or the neutral value (plan.masked_cells); absent frames 0
        masked = neutral[:, None] if self.plan.masked_cells == "average" else np.inf
        table = np.concatenate([neutral[:, None], np.where(ok, d, masked)], axis=1)
        table[~self.present[frames]] = 0.0
        column = np.zeros(self.nr, np.int64)  # reference -> its column of the table
        column[cols] = np.arange(1, len(cols) + 1)
        rel = self.plan.offsets  # (trajectories, ds + 1)
        k = np.arange(ds + 1)
        for i, q in enumerate(range(q0, q1)):
            a = anchors[i]
            if not len(a) or not self.present[q]:
                continue
            wf = q - c + k  # window frames
            inside = (wf >= 0) & (wf < self.nq)
            rows = np.where(inside, wf - r_lo, 0)
            cost = anchor_costs(table, column, a, rel, rows, inside)
            j = int(np.argmin(cost))
            if not np.isfinite(cost[j]):
                continue
            best[i], best_val[i] = a[j], cost[j]
            order = np.argsort(cost, kind="stable")[: top.shape[1]]  # anchors ascend: ties to the lowest
            ranked = a[order][np.isfinite(cost[order])]
            top[i, : len(ranked)] = ranked
            if spatial:
                xy = spatial["ref_xy"]
                far = np.square(xy[a] - xy[a[j]]).sum(1) > spatial["radius_m"] ** 2
            else:
                far = np.abs(a - a[j]) > half
            if far.any():
                second[i] = cost[far].min()
        return TrajectoryPart(self.present[q0:q1], best, best_val, second, gmin, top=top)


def prefilter_match(matcher: Matcher, descriptor: Any, query: np.ndarray, ref: np.ndarray,
                    exclusion: int | None, geometry: MatchGeometry | None, k: int, band: int | None = None) -> Matches:
    """SeqSLAM matches with the trajectory search bounded to bands around each query's top-k
    references (module docstring). `band` defaults to the resolved sequence length ds."""
    if query.ndim != 2 or ref.ndim != 2 or query.shape[1] != ref.shape[1]:
        raise LcdError(f"feature shapes do not match: {query.shape} vs {ref.shape}")
    nq, nr = len(query), len(ref)

    def no_trajectories(why: str) -> ConfigError:
        return ConfigError(f"the candidate prefilter bounds SeqSLAM's trajectory search (a TrajectoryPlan); "
                           f"matcher {matcher.name!r} has none{why}")

    if not matcher.can_stream():
        raise no_trajectories("")
    if nq == 0 or nr == 0:
        return unmatched(nq, nr)
    plan = matcher.stream_plan(geometry, nq, nr, exclusion is not None)
    if not isinstance(plan, TrajectoryPlan):
        raise no_trajectories("" if plan is None else " (its streaming path is already linear in memory)")
    if plan.contrast_window > 0:
        raise ConfigError("the candidate prefilter needs seqslam's contrast_window 0 (the default): contrast "
                          "enhancement reads whole rows of the distance matrix")
    band = plan.ds if band is None else int(band)
    if band < 0:
        raise ConfigError(f"prefilter band must be >= 0 frames, got {band}")
    if exclusion is None:
        present = np.ones(nq, bool)
    else:
        present = np.arange(nq) > exclusion  # has a reference before it outside the window
    with one_blas_thread():
        cand = topk_references(query, ref, k, exclusion)
    spatial = {}
    if plan.exclusion_m is not None:
        spatial = {"ref_xy": np.asarray(geometry.ref_xy, np.float64), "radius_m": plan.exclusion_m}
    scorer = _Scorer(plan, descriptor, query, ref, exclusion, cand, band, present)
    blocks = [(a, min(nq, a + SCORE_BLOCK)) for a in range(0, nq, SCORE_BLOCK)]

    def run(b: tuple[int, int]) -> TrajectoryPart:
        with one_blas_thread():
            return scorer.block(b[0], b[1], plan.exclusion_frames, spatial)

    threads = kernel_threads(os.cpu_count() or 1)
    if threads > 1 and len(blocks) > 1:
        with ThreadPoolExecutor(threads) as pool:
            parts = list(pool.map(run, blocks))
    else:
        parts = [run(b) for b in blocks]
    if not np.isfinite(min(p.gmin for p in parts)):
        return unmatched(nq, nr)
    log.info("prefilter: k %d, band %d frames: %d of %d queries have a finite trajectory", k, band,
             int(sum(np.isfinite(p.best_val).sum() for p in parts)), int(present.sum()))
    return matcher.finish_stream(parts, nq, nr)
