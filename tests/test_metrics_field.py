"""The field's metrics (Recall@N, max F1, AP and EP in both conventions) against an independent
brute force, on hand-built cases, and recomputed from a saved run's arrays."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lcdbench.errors import LcdError
from lcdbench.metrics import RECALL_AT_N, NoRankingWarning, from_arrays, lcd_metrics, metric_value

K = 25


def brute_force(score: np.ndarray, correct: np.ndarray, has_true: np.ndarray,
                top: np.ndarray) -> dict[str, dict[str, float]]:
    """Each metric counted query by query at every distinct score (accept score >= t)."""
    n_true = int(has_true.sum())
    thresholds = sorted(set(score.tolist()), reverse=True)
    points = []  # (precision, paper recall, strict recall), high threshold first
    for t in thresholds:
        tp = fp = fn_paper = fn_strict = 0
        for s, c, h in zip(score, correct, has_true):
            accepted = s >= t
            tp += accepted and c
            fp += accepted and not c
            fn_paper += (not accepted) and c
            fn_strict += h and not (accepted and c)
        points.append((tp / (tp + fp), tp / (tp + fn_paper) if tp + fn_paper else math.nan,
                       tp / (tp + fn_strict) if tp + fn_strict else math.nan))
    out: dict[str, dict[str, float]] = {"max_f1": {}, "ap": {}, "r100": {}, "ep": {}}
    p_r0 = points[0][0]
    for i, conv in ((1, "paper"), (2, "strict")):
        f1s = [2 * p[0] * p[i] / (p[0] + p[i]) if p[0] + p[i] > 0 else 0.0 for p in points]
        out["max_f1"][conv] = max(f1s)
        ap, prev = 0.0, 0.0
        for p in points:
            ap += (p[i] - prev) * p[0]
            prev = p[i]
        out["ap"][conv] = ap
        out["r100"][conv] = max([p[i] for p in points if p[0] == 1.0], default=0.0)
        out["ep"][conv] = (p_r0 + out["r100"][conv]) / 2
    out["recall_at_n"] = {}
    for n in RECALL_AT_N:
        hits = sum(1 for q in range(len(score)) if has_true[q] and any(top[q, :n]))
        out["recall_at_n"][str(n)] = hits / n_true if n_true else math.nan
    return out


@st.composite
def ranked_queries(draw):
    """Queries with tied scores, has_true a superset of correct, a ranking whose first column is
    `correct` and, for some queries, no candidate at all."""
    n = draw(st.integers(min_value=1, max_value=30))
    score = np.array(draw(st.lists(st.sampled_from([-np.inf, 0.0, 0.2, 0.5, 0.5001, 1.0, np.inf]),
                                   min_size=n, max_size=n)), float)
    correct = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    rest = np.random.default_rng(draw(st.integers(0, 2**32 - 1))).random((n, K - 1)) < draw(st.sampled_from([0.0, 0.05, 0.3]))
    top = np.concatenate([correct[:, None], rest], axis=1)
    has_true = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n))) | top.any(axis=1)
    cand = np.array(draw(st.lists(st.sampled_from([True, True, True, False]), min_size=n, max_size=n)))
    return score, correct, has_true, top, cand


def _quiet(*args, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return lcd_metrics(*args, **kw)


@settings(max_examples=100, deadline=None)
@given(ranked_queries())
def test_every_metric_agrees_with_a_brute_force(q) -> None:
    score, correct, has_true, top, cand = q
    m = _quiet(score, correct, has_true, cand, top)
    s, c, h, t = score[cand], correct[cand], has_true[cand], top[cand]
    assert (m["n_queries"], m["n_correct"], m["n_true"], m["n_no_candidate"]) == (
        len(s), c.sum(), h.sum(), (~cand).sum())
    if not len(s):
        assert all(math.isnan(v) for v in m["recall_at_n"].values())
        return
    bf = brute_force(s, c, h, t)
    assert m["recall_at_n"] == pytest.approx(bf["recall_at_n"], nan_ok=True)
    if not c.any():  # the paper's positives are the correct matches: none, so undefined
        for key in ("max_f1", "average_precision", "extended_precision", "recall_at_100p"):
            assert math.isnan(m[key]["paper"])
            assert m[key]["strict"] == (0.0 if h.any() else pytest.approx(math.nan, nan_ok=True))
        return
    for key, bkey in (("max_f1", "max_f1"), ("average_precision", "ap"), ("extended_precision", "ep"),
                      ("recall_at_100p", "r100")):
        assert m[key] == pytest.approx(bf[bkey]), key


@settings(max_examples=60, deadline=None)
@given(ranked_queries())
def test_recall_at_n_grows_with_n_and_starts_at_the_strict_top1(q) -> None:
    score, correct, has_true, top, _ = q
    m = _quiet(score, correct, has_true, top_correct=top)
    r = [m["recall_at_n"][str(n)] for n in RECALL_AT_N]
    if not has_true.any():
        assert all(math.isnan(v) for v in r)
        return
    assert r == sorted(r)
    assert r[0] == pytest.approx(correct.sum() / has_true.sum())


# -- hand-built cases -------------------------------------------------------------------------
def _ranking(n: int, hit_rank: list[int | None], k: int = K) -> np.ndarray:
    top = np.zeros((n, k), bool)
    for q, rank in enumerate(hit_rank):
        if rank is not None:
            top[q, rank] = True
    return top


def test_recall_at_n_at_the_rank_edges() -> None:
    # first correct reference at rank 1, 5, 6, 10, 25; none in the 25; no true match at all
    ranks = [0, 4, 5, 9, 24, None, None]
    top = _ranking(7, ranks)
    has_true = np.array([True] * 6 + [False])
    m = _quiet(np.linspace(1, 0, 7), top[:, 0], has_true, top_correct=top)
    assert m["recall_at_n"] == {"1": pytest.approx(1 / 6), "5": pytest.approx(2 / 6), "10": pytest.approx(4 / 6),
                                "25": pytest.approx(5 / 6)}


def test_recall_at_n_with_fewer_ranked_references_than_n() -> None:
    # three references in all: Recall@5 and beyond see the whole ranking
    top = np.array([[False, False, True], [True, False, False], [False, False, False]])
    m = _quiet([0.3, 0.2, 0.1], top[:, 0], [True, True, True], top_correct=top)
    assert m["recall_at_n"] == {"1": pytest.approx(1 / 3), "5": pytest.approx(2 / 3), "10": pytest.approx(2 / 3),
                                "25": pytest.approx(2 / 3)}


def test_recall_at_n_leaves_out_queries_without_candidates() -> None:
    top = _ranking(4, [None, 0, 2, None])
    m = _quiet([0.1, 0.9, 0.8, 0.7], top[:, 0], [True, True, True, True], [False, True, True, True], top)
    assert m["recall_at_n"]["1"] == pytest.approx(1 / 3) and m["recall_at_n"]["5"] == pytest.approx(2 / 3)


@pytest.mark.parametrize("score, correct, has_true, paper, strict", [
    # top correct: P_R0 = 1; R_P100 = 2/3 of the correct, 2/4 of the loops
    ([0.9, 0.8, 0.7, 0.6], [1, 1, 0, 1], [1, 1, 1, 1], (1 + 2 / 3) / 2, (1 + 2 / 4) / 2),
    # top wrong: P_R0 = 0 and no threshold reaches precision 1
    ([0.9, 0.8, 0.7], [0, 1, 1], [1, 1, 1], 0.0, 0.0),
    # top score shared by a correct and a wrong match: P_R0 = 1/2, R_P100 = 0
    ([0.9, 0.9, 0.5], [1, 0, 1], [1, 1, 1], 0.25, 0.25),
    # a perfect ranking with one loop missed by the matcher: paper 1, strict (1 + 2/3) / 2
    ([0.9, 0.8, 0.1], [1, 1, 0], [1, 1, 1], 1.0, (1 + 2 / 3) / 2),
    # top two correct, tied; the rest wrong
    ([0.9, 0.9, 0.5, 0.4], [1, 1, 0, 0], [1, 1, 1, 0], 1.0, (1 + 2 / 3) / 2),
])
def test_extended_precision_by_hand(score, correct, has_true, paper, strict) -> None:
    m = _quiet(score, correct, has_true)
    assert m["extended_precision"] == {"paper": pytest.approx(paper), "strict": pytest.approx(strict)}


def test_strict_max_f1_and_ap_by_hand() -> None:
    # 4 loops; matches: correct 0.9, correct 0.8, wrong 0.7, correct 0.6; one loop query (0.5) wrong
    score = [0.9, 0.8, 0.7, 0.6, 0.5]
    correct = [True, True, False, True, False]
    m = _quiet(score, correct, [True, True, True, True, True])
    # strict: TP 3 at threshold 0.6, P = 3/4, R = 3/5: F1 = 2 * 0.45 / 1.35
    assert m["max_f1"]["strict"] == pytest.approx(2 * (3 / 4) * (3 / 5) / (3 / 4 + 3 / 5))
    assert m["max_f1"]["paper"] == pytest.approx(2 * (3 / 4) * 1 / (3 / 4 + 1))
    assert m["average_precision"]["paper"] == pytest.approx((1 + 1 + 3 / 4) / 3)
    assert m["average_precision"]["strict"] == pytest.approx((1 + 1 + 3 / 4) / 5)


def test_edge_cases() -> None:
    with pytest.warns(NoRankingWarning, match="Recall@N is NaN"):
        m = lcd_metrics([0.5, 0.2], [True, False], [True, True])
    assert all(math.isnan(v) for v in m["recall_at_n"].values())
    with pytest.warns(UserWarning, match="no correct match"):
        m = lcd_metrics([0.5, 0.2], [False, False], [True, True], top_correct=[[False, True], [False, False]])
    assert m["max_f1"]["strict"] == 0.0 and math.isnan(m["max_f1"]["paper"])
    assert m["extended_precision"]["strict"] == 0.0 and m["recall_at_n"]["5"] == 0.5
    with pytest.warns(UserWarning, match="no queries"):
        m = lcd_metrics([], [], [], top_correct=np.zeros((0, K), bool))
    assert math.isnan(m["extended_precision"]["strict"]) and math.isnan(m["recall_at_n"]["1"])
    with pytest.raises(LcdError, match=r"top_correct\[:, 0\] differs from correct in 1"):
        lcd_metrics([0.5, 0.2], [True, False], [True, True], top_correct=[[False], [False]])
    with pytest.raises(LcdError, match="shape"):
        lcd_metrics([0.5, 0.2], [True, False], [True, True], top_correct=[True, False])


def test_metric_value_reads_both_schemas() -> None:
    new = {"max_f1": {"paper": 0.8, "strict": 0.6}, "roc_auc": 0.9, "average_precision": {"paper": None, "strict": 1}}
    old = {"max_f1": 0.8, "roc_auc": 0.9}
    assert metric_value(new, "max_f1", "strict") == 0.6 and metric_value(new, "max_f1") == 0.8
    assert metric_value(old, "max_f1") == 0.8 and math.isnan(metric_value(old, "max_f1", "strict"))
    assert math.isnan(metric_value(new, "average_precision")) and metric_value(new, "roc_auc") == 0.9
    assert math.isnan(metric_value(old, "extended_precision"))
    with pytest.raises(LcdError, match="convention"):
        metric_value(new, "max_f1", "lenient")


# -- a saved run --------------------------------------------------------------------------------
def _loop(tmp: Path) -> tuple[Path, Path]:
    """A 120-frame route around a 40 m square driven twice, features a noisy function of place
    (some places confusable, so the metrics are not all 1)."""
    from lcdbench.datasets.poses import write_tum

    rng = np.random.default_rng(1)
    s = np.linspace(0, 2, 120, endpoint=False) % 1.0 * 160.0
    side, along = (s // 40).astype(int), s % 40
    x = np.select([side == 0, side == 1, side == 2, side == 3], [along, 40 + 0 * along, 40 - along, 0 * along])
    y = np.select([side == 0, side == 1, side == 2, side == 3], [0 * along, along, 40 + 0 * along, 40 - along])
    poses = np.tile(np.eye(4), (120, 1, 1))
    poses[:, 0, 3], poses[:, 1, 3] = x, y
    places = rng.normal(size=(60, 16))
    feats = (places[np.arange(120) % 60] + 0.9 * rng.normal(size=(120, 16))).astype(np.float32)
    np.save(tmp / "loop.npy", feats)
    write_tum(tmp / "loop.txt", np.arange(120) * 0.1, poses)
    return tmp / "loop.npy", tmp / "loop.txt"


@pytest.mark.parametrize("matcher, streaming", [("nearest", "off"), ("nearest", "on"), ("oracle", "off")])
def test_metrics_recomputed_from_a_saved_run_equal_the_stored_ones(tmp_path: Path, matcher: str,
                                                                   streaming: str) -> None:
    from lcdbench.protocol import load_protocol
    from lcdbench.result import RESULT_FILE, Result
    from lcdbench.score import score

    f, p = _loop(tmp_path)
    res = score(f, p, load_protocol("revisit"), matcher=matcher, out_dir=tmp_path / "run", streaming=streaming)
    back = Result.load(tmp_path / "run")
    a = back.arrays
    if "top_refs" not in a:
        pytest.skip(f"matcher {matcher} ranks no references yet (Matches.top_refs)")
    assert a["top_refs"].shape == a["top_correct"].shape == (120, K) and a["top_refs"].dtype == np.int64
    np.testing.assert_array_equal(a["top_refs"][:, 0], a["pred_ref"])
    np.testing.assert_array_equal(a["top_correct"][:, 0], a["correct"])
    assert (a["top_correct"] <= (a["top_refs"] >= 0)).all()  # padding is never correct
    np.testing.assert_array_equal(a["has_candidate"], np.arange(120) > 50)
    stored = json.loads((tmp_path / "run" / RESULT_FILE).read_text())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        again = from_arrays(a)
        per_seq = {s: from_arrays(a, s) for s in stored["per_sequence"]}
    as_json = json.loads(json.dumps(again, allow_nan=True).replace("NaN", "null"))
    assert as_json == stored["metrics"]
    assert str(again) == str(res.metrics)
    assert {s: str(m) for s, m in per_seq.items()} == {s: str(m) for s, m in res.per_sequence.items()}
    if matcher == "nearest":
        m = res.metrics
        assert 0 < m["recall_at_n"]["1"] < m["recall_at_n"]["25"] <= 1
        assert m["max_f1"]["strict"] <= m["max_f1"]["paper"]


def test_a_correct_ranked_reference_implies_a_true_match() -> None:
    # query 1's inputs say no true match, yet its third-ranked reference lies within d_thresh
    top = _ranking(3, [0, 2, None])
    m = _quiet([0.9, 0.5, 0.1], top[:, 0], [True, False, True], top_correct=top)
    assert m["n_true"] == 3 and m["recall_at_100p"]["strict"] == pytest.approx(1 / 3)
    assert m["recall_at_n"]["5"] == pytest.approx(2 / 3)


def test_query_arrays_widen_and_check_the_ranking() -> None:
    from types import SimpleNamespace

    from lcdbench.errors import PluginError
    from lcdbench.matcher import Matches
    from lcdbench.pipeline import query_arrays
    from lcdbench.protocol import load_protocol

    xy_yaw = np.array([[0.0, 0, 0], [100, 0, 0], [3, 0, 0], [200, 0, 0]])
    sd = SimpleNamespace(n_frames=4, seq_id="s", xy_yaw=xy_yaw, query_viewpoint=xy_yaw, allowed=None,
                         rotation_argmin=None)
    protocol = load_protocol("T1_R1")
    pred = np.array([2, 0, 1, -1])
    top = np.array([[2, 0, 1], [0, 2, 1], [1, 0, -1], [-1, -1, -1]])
    a = query_arrays(sd, protocol, Matches(pred, np.zeros(4), top))
    assert a["top_refs"].shape == (4, K) and (a["top_refs"][:, 3:] == -1).all()
    np.testing.assert_array_equal(a["top_refs"][:, :3], top)
    np.testing.assert_array_equal(a["top_correct"][:, :3], [[True, True, False], [False, False, True],
                                                            [False, True, False], [False, False, False]])
    assert not a["top_correct"][:, 3:].any() and a["has_candidate"].all()
    np.testing.assert_array_equal(a["top_correct"][:, 0], a["correct"])
    assert "top_refs" not in query_arrays(sd, protocol, Matches(pred, np.zeros(4)))
    with pytest.raises(PluginError, match=r"top_refs\[:, 0\] differs from pred_ref in 1 queries"):
        query_arrays(sd, protocol, Matches(pred, np.zeros(4), np.array([[2], [0], [0], [-1]])))
    with pytest.raises(PluginError, match="shape"):
        query_arrays(sd, protocol, Matches(pred, np.zeros(4), np.zeros((4, K + 1), np.int64)))


def test_a_matcher_that_ranks_nothing_is_said_once(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                   caplog: pytest.LogCaptureFixture) -> None:
    import dataclasses
    import logging

    from lcdbench.matchers.nearest import Nearest
    from lcdbench.protocol import load_protocol
    from lcdbench.score import score

    plain = Nearest._match
    monkeypatch.setattr(Nearest, "_match", lambda self, d, a: dataclasses.replace(plain(self, d, a), top_refs=None))
    f, p = _loop(tmp_path)
    with caplog.at_level(logging.WARNING):
        res = score(f, p, load_protocol("revisit"), matcher="nearest", out_dir=tmp_path / "run", streaming="off")
    said = [r.getMessage() for r in caplog.records if "Recall@N" in r.getMessage()]
    assert said == ["matcher 'nearest' ranks no references (Matches.top_refs): Recall@N is NaN"]
    assert "top_refs" not in res.arrays and "top_correct" not in res.arrays
    assert all(math.isnan(v) for v in res.metrics["recall_at_n"].values())
    assert not math.isnan(res.metrics["extended_precision"]["strict"])


def test_a_declined_query_with_candidates_is_a_rejection(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """has_candidate comes from the candidates, not from the matcher's answer: a query the
    matcher declines (-1) although it had candidates is scored as rejected, not left out."""
    import dataclasses

    from lcdbench.matchers.nearest import Nearest
    from lcdbench.protocol import load_protocol
    from lcdbench.score import score

    plain = Nearest._match

    def declines_100(self, d, a):
        m = plain(self, d, a)
        pred, s, top = m.pred_ref.copy(), m.score.copy(), m.top_refs.copy()
        pred[100], s[100], top[100] = -1, -np.inf, -1
        return dataclasses.replace(m, pred_ref=pred, score=s, top_refs=top)

    monkeypatch.setattr(Nearest, "_match", declines_100)
    f, p = _loop(tmp_path)
    res = score(f, p, load_protocol("revisit"), matcher="nearest", out_dir=tmp_path / "run", streaming="off")
    m = res.metrics
    assert res.arrays["has_candidate"][100] and res.arrays["has_true_match"][100]
    assert (m["n_queries"], m["n_no_candidate"], m["n_true"]) == (69, 51, 61)
