"""LCD metrics: fixed cases, edge cases, and hypothesis properties against a brute force."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lcdbench.errors import LcdError
from lcdbench.metrics import lcd_metrics, pr_curve


def brute_force(score: np.ndarray, correct: np.ndarray, has_true: np.ndarray) -> dict[str, float]:
    """Every distinct score as a threshold (accept score >= t), written out directly."""
    n_correct = int(correct.sum())
    n_true = int((has_true | correct).sum())
    best_paper = best_strict = 0.0
    best_f1 = 0.0
    for t in np.unique(score):
        acc = score >= t
        tp = int((acc & correct).sum())
        fp = int((acc & ~correct).sum())
        p = tp / (tp + fp)
        r = tp / n_correct
        if p == 1.0:
            best_paper = max(best_paper, r)
            best_strict = max(best_strict, tp / n_true)
        if p + r > 0:
            best_f1 = max(best_f1, 2 * p * r / (p + r))
    # AP: sum over thresholds, high to low, of (recall step) x precision.
    ap, prev_r = 0.0, 0.0
    for t in np.unique(score)[::-1]:
        acc = score >= t
        tp = int((acc & correct).sum())
        r = tp / n_correct
        ap += (r - prev_r) * tp / int(acc.sum())
        prev_r = r
    # ROC AUC: probability a correct query outranks a wrong one, ties count half.
    pos, neg = score[correct], score[~correct]
    wins = (pos[:, None] > neg[None, :]).sum() + 0.5 * (pos[:, None] == neg[None, :]).sum()
    auc = wins / (len(pos) * len(neg)) if len(neg) else math.nan
    return {"paper": best_paper, "strict": best_strict, "max_f1": best_f1, "ap": ap, "auc": auc}


queries = st.integers(min_value=1, max_value=40).flatmap(
    lambda n: st.tuples(
        st.lists(st.sampled_from([-np.inf, 0.0, 0.1, 0.25, 0.5, 0.75, 1.0, 3.0]), min_size=n, max_size=n),
        st.lists(st.booleans(), min_size=n, max_size=n),
        st.lists(st.booleans(), min_size=n, max_size=n),
    )
)


def _arrays(q):
    score, correct, has_true = (np.array(a) for a in q)
    correct = correct.astype(bool)
    has_true = has_true.astype(bool) | correct
    return score.astype(float), correct, has_true


@settings(max_examples=150, deadline=None)
@given(queries)
def test_agrees_with_brute_force(q) -> None:
    score, correct, has_true = _arrays(q)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = lcd_metrics(score, correct, has_true)
    assert m["n_queries"] == len(score) and m["n_correct"] == correct.sum() and m["n_true"] == has_true.sum()
    if not correct.any():
        assert math.isnan(m["recall_at_100p"]["paper"]) and math.isnan(m["roc_auc"])
        assert m["recall_at_100p"]["strict"] == (0.0 if has_true.any() else pytest.approx(math.nan, nan_ok=True))
        return
    bf = brute_force(score, correct, has_true)
    assert m["recall_at_100p"]["paper"] == pytest.approx(bf["paper"])
    assert m["recall_at_100p"]["strict"] == pytest.approx(bf["strict"])
    assert m["max_f1"]["paper"] == pytest.approx(bf["max_f1"])
    assert m["average_precision"]["paper"] == pytest.approx(bf["ap"])
    if correct.all():
        assert math.isnan(m["roc_auc"])
    else:
        assert m["roc_auc"] == pytest.approx(bf["auc"])


@settings(max_examples=100, deadline=None)
@given(queries, st.randoms(use_true_random=False))
def test_reordering_changes_nothing(q, rnd) -> None:
    score, correct, has_true = _arrays(q)
    perm = np.arange(len(score))
    rnd.shuffle(perm)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = lcd_metrics(score, correct, has_true)
        b = lcd_metrics(score[perm], correct[perm], has_true[perm])
    assert str(a) == str(b)  # equal, NaN included


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False), min_size=1, max_size=30),
    st.lists(st.booleans(), min_size=1, max_size=30),
)
def test_perfect_scores_give_paper_recall_one(raw, flags) -> None:
    n = min(len(raw), len(flags))
    correct = np.array(flags[:n])
    if not correct.any():
        correct[0] = True
    # Every correct query outranks every wrong one (ties among the correct ones allowed).
    score = np.array(raw[:n])
    s = np.where(correct, score + 3e6, score)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = lcd_metrics(s, correct, np.ones(n, bool))
    assert m["recall_at_100p"]["paper"] == 1.0
    assert m["recall_at_100p"]["strict"] == pytest.approx(correct.sum() / n)
    assert m["average_precision"]["paper"] == pytest.approx(1.0) and m["max_f1"]["paper"] == pytest.approx(1.0)
    if not correct.all():
        assert m["roc_auc"] == pytest.approx(1.0)  # sklearn's trapezoid sums to 1 - 1e-16 for some splits


# -- fixed cases ------------------------------------------------------------------------------
def test_worked_example() -> None:
    score = np.array([0.9, 0.8, 0.7, 0.6, 0.5, -np.inf])
    correct = np.array([True, True, False, True, False, False])
    has_true = np.array([True, True, True, True, True, True])
    m = lcd_metrics(score, correct, has_true)
    assert m["recall_at_100p"] == {"paper": pytest.approx(2 / 3), "strict": pytest.approx(2 / 6)}
    assert (m["n_queries"], m["n_correct"], m["n_true"]) == (6, 3, 6)
    # Max F1 at threshold 0.6: P = 3/4, R = 1.
    assert m["max_f1"]["paper"] == pytest.approx(2 * 0.75 / 1.75)
    assert m["average_precision"]["paper"] == pytest.approx((1 + 1 + 0.75) / 3)
    # AUC: correct scores 0.9, 0.8, 0.6 vs wrong 0.7, 0.5, -inf: 8 of 9 pairs ordered.
    assert m["roc_auc"] == pytest.approx(8 / 9)
    p, r, t = pr_curve(score, correct, has_true)
    assert t[0] == -np.inf and np.all(np.diff(t) > 0)
    assert (p[-1], r[-1]) == (1.0, 0.0) and len(p) == len(r) == len(t) + 1
    p2, r2, t2 = pr_curve(score, correct, has_true, convention="strict")
    np.testing.assert_array_equal(p2, p)
    np.testing.assert_allclose(r2, r * 3 / 6)
    np.testing.assert_array_equal(t2, t)


def test_top_scored_wrong_gives_zero() -> None:
    m = lcd_metrics([0.9, 0.5, 0.4], [False, True, True], [True, True, True])
    assert m["recall_at_100p"] == {"paper": 0.0, "strict": 0.0}


def test_ties_are_accepted_together() -> None:
    # The top score is shared by a correct and a wrong query: precision 1 is never reached.
    m = lcd_metrics([0.9, 0.9, 0.1], [True, False, True], [True, True, True])
    assert m["recall_at_100p"]["paper"] == 0.0
    assert m["roc_auc"] == pytest.approx(0.25)  # pairs: 0.9 vs 0.9 a tie (1/2), 0.1 vs 0.9 lost
    m = lcd_metrics([0.9, 0.9, 0.1], [True, True, False], [True, True, True])
    assert m["recall_at_100p"]["paper"] == 1.0


def test_edge_cases_warn_and_never_raise() -> None:
    with pytest.warns(UserWarning, match="no queries"):
        m = lcd_metrics([], [], [])
    assert m["n_queries"] == 0 and math.isnan(m["roc_auc"]) and math.isnan(m["recall_at_100p"]["paper"])
    with pytest.warns(UserWarning, match="no correct match"):
        m = lcd_metrics([0.5, 0.2], [False, False], [True, False])
    assert math.isnan(m["recall_at_100p"]["paper"]) and m["recall_at_100p"]["strict"] == 0.0
    assert math.isnan(m["average_precision"]["paper"]) and math.isnan(m["max_f1"]["paper"])
    with pytest.warns(UserWarning, match="no correct match"):
        m = lcd_metrics([0.5], [False], [False])
    assert math.isnan(m["recall_at_100p"]["strict"])
    with pytest.warns(UserWarning, match="every match is correct"):
        m = lcd_metrics([0.5, 0.2, 0.2], [True, True, True], [True, True, True])
    assert m["recall_at_100p"]["paper"] == 1.0 and math.isnan(m["roc_auc"]) and m["average_precision"]["paper"] == 1.0
    with pytest.warns(UserWarning, match="NaN scores"):
        m = lcd_metrics([np.nan, 0.3, 0.1], [False, True, False], [True, True, True])
    assert m["recall_at_100p"]["paper"] == 1.0 and m["roc_auc"] == 1.0
    with pytest.warns(UserWarning, match="without a true match"):
        m = lcd_metrics([0.3, 0.1], [True, False], [False, False])
    assert m["recall_at_100p"]["strict"] == 1.0
    # All scores -inf: one threshold accepting everyone.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m = lcd_metrics([-np.inf, -np.inf], [True, False], [True, True], top_correct=[[True], [False]])
    assert m["recall_at_100p"]["paper"] == 0.0 and m["roc_auc"] == 0.5
    # +inf outranks every finite score.
    m = lcd_metrics([np.inf, 5.0, 4.0], [True, False, True], [True, True, True])
    assert m["recall_at_100p"]["paper"] == 0.5
    p, r, t = pr_curve([np.inf, 5.0], [True, False], [True, True])
    assert t[-1] == np.inf


def test_pr_curve_edge_cases() -> None:
    with pytest.warns(UserWarning):
        p, r, t = pr_curve([], [], [])
    assert t.size == 0 and np.isnan(r).all()
    with pytest.warns(UserWarning, match="no correct match"):
        p, r, t = pr_curve([0.3, 0.2], [False, False], [True, True])
    assert np.isnan(r).all() and len(t) == 2
    with pytest.warns(UserWarning, match="no correct match"):
        p, r, t = pr_curve([0.3, 0.2], [False, False], [True, True], convention="strict")
    assert np.all(r == 0.0)


def test_bad_input() -> None:
    with pytest.raises(LcdError, match="length"):
        lcd_metrics([0.1, 0.2], [True], [True, True])
    with pytest.raises(LcdError, match="boolean"):
        lcd_metrics([0.1], [2], [True])
    with pytest.raises(LcdError, match="convention"):
        pr_curve([0.1], [True], [True], convention="lenient")


def test_result_is_plain_json_types() -> None:
    import json

    m = lcd_metrics(np.array([0.9, 0.1], np.float32), np.array([1, 0]), np.array([1, 1]))
    assert isinstance(m["n_queries"], int) and isinstance(m["roc_auc"], float)
    json.dumps(m)


def test_queries_without_candidates_are_left_out_and_counted() -> None:
    """Revisit mode: the first frames have no earlier candidate; they must not enter ROC/PR as
    negatives ranked below everything (that inflated AUC)."""
    score = np.array([0.9, 0.8, 0.7, 0.2, -np.inf, -np.inf])
    correct = np.array([True, False, True, False, False, False])
    has_true = np.array([True, True, True, False, False, False])
    cand = np.array([True, True, True, True, False, False])
    with_all = lcd_metrics(score, correct, has_true)
    m = lcd_metrics(score, correct, has_true, cand)
    ref = lcd_metrics(score[:4], correct[:4], has_true[:4])
    for key in ("roc_auc", "average_precision", "max_f1", "extended_precision", "recall_at_100p"):
        assert str(m[key]) == str(ref[key])
    assert m["n_queries"] == 4 and m["n_no_candidate"] == 2 and m["n_true"] == 3
    # the two candidate-less queries looked like two perfectly rejected negatives before
    from sklearn.metrics import roc_auc_score

    assert m["roc_auc"] == pytest.approx(roc_auc_score(correct[:4], score[:4]))
    assert with_all["roc_auc"] > m["roc_auc"]
