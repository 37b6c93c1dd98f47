"""Ranked references (`Matches.top_refs`): the ranking helper against a brute-force sort, every
built-in matcher's ranking against a direct one (nearest by distance, oracle by its own
distance, SeqSLAM by the naive reference's trajectory costs), and what `Matcher.match` checks."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_seqslam import naive_seqslam

from lcdbench.errors import LcdError
from lcdbench.matcher import TOP_K, MatchGeometry, Matcher, Matches, ranked_refs, top_k
from lcdbench.matchers.nearest import Nearest
from lcdbench.matchers.oracle import Oracle, oracle_matches
from lcdbench.matchers.seqslam import OpenSeqSLAM, SeqSLAM


def brute_ranking(cost: np.ndarray, k: int) -> np.ndarray:
    """Per row: the finite entries sorted by (value, column), the first k, -1 padded."""
    out = np.full((len(cost), k), -1, np.int64)
    for i, row in enumerate(cost):
        order = sorted((float(v), j) for j, v in enumerate(row) if np.isfinite(v))
        for rank, (_, j) in enumerate(order[:k]):
            out[i, rank] = j
    return out


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 6), st.integers(0, 40), st.integers(0, 30), st.integers(0, 2**31 - 1))
def test_ranked_refs_is_a_stable_sort_of_the_finite_entries(n: int, m: int, k: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    cost = rng.integers(0, 4, (n, m)).astype(np.float32)  # many ties
    cost[rng.random((n, m)) < 0.3] = np.inf
    if n:
        cost[0, :] = np.inf  # a row without candidates
    np.testing.assert_array_equal(ranked_refs(cost, k), brute_ranking(cost, k))


def test_top_k_width() -> None:
    assert TOP_K == 25
    assert [top_k(n) for n in (0, 1, 24, 25, 26, 1000)] == [0, 1, 24, 25, 25, 25]


def _revisit(n: int, exclusion: int) -> np.ndarray:
    return np.arange(n)[None, :] < np.arange(n)[:, None] - exclusion


@pytest.mark.parametrize("score", ["distance", "ratio"])
@pytest.mark.parametrize("shape", [(30, 40), (12, 7)])
def test_nearest_ranks_the_allowed_references_by_distance(score: str, shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(shape[1])
    D = rng.integers(0, 6, shape).astype(np.float32)  # ties go to the lowest index
    allowed = np.arange(shape[1])[None, :] < np.arange(shape[0])[:, None] - 3
    for allowed in (None, allowed):
        m = Nearest({"score": score}).match(D, allowed)
        masked = D.astype(np.float64) if allowed is None else np.where(allowed, D, np.inf)
        want = brute_ranking(masked, min(TOP_K, shape[1]))
        np.testing.assert_array_equal(m.top_refs, want)
        np.testing.assert_array_equal(m.top_refs[:, 0], m.pred_ref)


def test_oracle_ranks_by_distance_from_the_viewpoint() -> None:
    rng = np.random.default_rng(2)
    ref = np.cumsum(rng.uniform(0.5, 1.5, (60, 2)), axis=0)
    view = ref + rng.normal(0, 3.0, ref.shape)
    allowed = _revisit(60, 5)
    m = Oracle().match(np.zeros((60, 60)), allowed, MatchGeometry(ref, view, 3.0))
    d = np.sqrt(((view[:, None, :] - ref[None, :, :]) ** 2).sum(-1))
    np.testing.assert_array_equal(m.top_refs, brute_ranking(np.where(allowed, d, np.inf), TOP_K))
    np.testing.assert_array_equal(oracle_matches(view, ref).top_refs, brute_ranking(d, TOP_K))


@pytest.mark.parametrize("conf", [{}, {"causal": True}, {"reverse": True}, {"contrast_window": 0, "ds": 4}])
def test_seqslam_ranks_anchors_by_the_naive_trajectory_costs(conf: dict[str, Any]) -> None:
    """The naive reference's cost of every anchor (the costs the ratio score compares), sorted;
    queries matched on their own row (a mask cutting every trajectory) ranked by that row."""
    rng = np.random.default_rng(4)
    n = 50
    D = rng.random((n, n)).astype(np.float32)
    allowed = _revisit(n, 6)
    allowed[30, 2:] = False  # a single candidate
    allowed[33] = False  # no candidate: dropped from the windows around it
    allowed[40, ::2] = False  # holes
    sparse = rng.random((n, n)) < 0.3  # cuts most trajectories: queries matched on their own row
    for mask in (None, allowed, sparse):
        costs: dict[int, np.ndarray] = {}
        keys = {"contrast_window": "R"}
        pred, _ = naive_seqslam(D, mask, **{keys.get(k, k): v for k, v in conf.items()}, costs=costs)
        got = OpenSeqSLAM(conf).match(D, mask)
        np.testing.assert_array_equal(got.pred_ref, pred)
        for q in range(n):
            if q not in costs:
                assert (got.top_refs[q] == -1).all(), q
                continue
            _assert_ranked_by(got.top_refs[q], costs[q], q)


def _assert_ranked_by(row: np.ndarray, cost: np.ndarray, q: int, atol: float = 2e-5) -> None:
    """`row` ranks the finite entries of `cost` (float64, naive) best first: the matcher's float32
    costs may order values equal in exact arithmetic (contrast windows of two values) either way."""
    finite = np.flatnonzero(np.isfinite(cost))
    k = min(TOP_K, len(finite))
    ranked = row[:k]
    assert (ranked >= 0).all() and (row[k:] == -1).all() and len(set(ranked.tolist())) == k, q
    assert np.isfinite(cost[ranked]).all(), q
    assert (np.diff(cost[ranked]) >= -atol).all(), (q, cost[ranked])
    rest = np.setdiff1d(finite, ranked)
    if len(rest):
        assert cost[rest].min() >= cost[ranked[-1]] - atol, q


def test_seqslam_first_column_is_the_match_with_metres_windows() -> None:
    rng = np.random.default_rng(5)
    xy = np.stack([np.arange(90) * 1.3, np.zeros(90)], axis=1)
    D = rng.gamma(2.0, 1.0, (90, 90)).astype(np.float32)
    m = SeqSLAM().match(D, _revisit(90, 10), MatchGeometry(xy, xy, 3.0))
    assert m.top_refs.shape == (90, TOP_K) and m.top_refs.dtype == np.int64
    np.testing.assert_array_equal(m.top_refs[:, 0], m.pred_ref)
    assert ((m.top_refs == -1) | _revisit(90, 10)[np.arange(90)[:, None], np.maximum(m.top_refs, 0)]).all()


def test_no_references_and_no_candidates() -> None:
    for m in (Nearest(), OpenSeqSLAM()):
        assert m.match(np.zeros((4, 0))).top_refs.shape == (4, 0)
        got = m.match(np.ones((4, 6)), np.zeros((4, 6), bool))
        assert got.top_refs.shape == (4, 6) and (got.top_refs == -1).all()


class Ranked(Matcher):
    """Nearest neighbour whose ranking is whatever the test sets."""

    name = "ranked"
    top: Any = None

    def _match(self, dist: np.ndarray, allowed: np.ndarray | None) -> Matches:
        pred = np.argmin(dist, axis=1)
        return Matches(pred, -dist.min(axis=1), self.top(dist, pred) if self.top else None)


@pytest.mark.parametrize("top, why", [
    (lambda d, p: np.stack([p] * 3, axis=1), "shape"),
    (lambda d, p: np.argsort(d, axis=1).astype(np.float64), "dtype"),
    (lambda d, p: np.argsort(d, axis=1)[:, ::-1].copy(), r"top_refs\[0, 0\]"),
    (lambda d, p: np.where(np.arange(d.shape[1]) == 2, d.shape[1], np.argsort(d, axis=1)), "outside"),
])
def test_match_checks_the_ranking(top, why: str) -> None:
    d = np.random.default_rng(0).random((5, 6))
    m = Ranked()
    m.top = top
    with pytest.raises(LcdError, match=why):
        m.match(d)
    m.top = None  # a matcher that does not rank
    assert m.match(d).top_refs is None
    m.top = lambda d, p: np.argsort(d, axis=1, kind="stable")
    np.testing.assert_array_equal(m.match(d).top_refs, np.argsort(d, axis=1, kind="stable"))
