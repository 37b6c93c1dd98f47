"""Loop-closure metrics from per-query arrays, on scikit-learn's curves.

Inputs, one entry per query: `score` (higher = more confident; the query's match is accepted
when score >= threshold), `correct` (the predicted reference lies within d_thresh of the
query's true position) and `has_true_match` (some candidate reference does).

Two recall conventions (docs/design.md), with the same precision TP / (TP + FP), TP = accepted
correct matches, FP = accepted wrong ones:

- `paper` (Yin et al.): the positives are the correct matches; a false negative is a correct
  match rejected by the threshold. recall = TP / n_correct.
- `strict`: a false negative is any query with a true match that is not accepted correctly.
  recall = TP / n_true (n_true = queries with a true match; a query whose match is correct
  counts as having one, should the inputs say otherwise).

Reported: recall at 100% precision in both conventions (the largest recall at a threshold
where precision is exactly 1; 0 when the top-scored query is wrong), and ROC AUC, max F1 and
average precision in the paper convention (y_true = correct). Thresholds come from the
distinct scores: a threshold accepts all queries with that score together (ties), as
scikit-learn's curves do.

Edge cases (never an exception; a `warnings.warn` says what happened):

- empty input: every metric NaN, counts 0.
- no correct match (n_correct = 0): paper recall at 100% precision, ROC AUC, max F1 and average
  precision NaN (undefined); strict recall at 100% precision 0 (NaN if n_true = 0 too).
- every query correct: ROC AUC NaN (no negatives); the others are defined (recall 1, AP 1).
- n_true = 0 but some match correct: handled by the rule above (correct implies a true match).
- score -inf ranks below every finite score, +inf above every finite score; NaN scores are
  treated as -inf. Returned thresholds keep -inf / +inf.
- queries with no candidate reference at all (`has_candidate` False, e.g. the first frames of
  a revisit sequence) are left out of every metric and counted as `n_no_candidate`: there was
  nothing to match, so they are neither a rejected match nor a correct rejection.

`n_true` is the number of queries with a true match among those scored: the denominator of
the strict recall.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from .errors import LcdError

CONVENTIONS = ("paper", "strict")


def _inputs(score: Any, correct: Any, has_true_match: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    score = np.asarray(score, dtype=np.float64).reshape(-1)
    correct = np.asarray(correct).reshape(-1)
    has_true = np.asarray(has_true_match).reshape(-1)
    if not (len(score) == len(correct) == len(has_true)):
        lengths = f"{len(score)}, {len(correct)}, {len(has_true)}"
        raise LcdError(f"metrics: score, correct and has_true_match differ in length ({lengths})")
    for name, a in (("correct", correct), ("has_true_match", has_true)):
        if a.dtype != bool and not (a.size == 0 or np.isin(a, (0, 1)).all()):
            raise LcdError(f"metrics: {name} must be boolean")
    correct = correct.astype(bool)
    has_true = has_true.astype(bool)
    if np.isnan(score).any():
        warnings.warn(f"metrics: {int(np.isnan(score).sum())} NaN scores treated as -inf", stacklevel=3)
        score = np.where(np.isnan(score), -np.inf, score)
    strays = int((correct & ~has_true).sum())
    if strays:
        warnings.warn(
            f"metrics: {strays} queries are correct without a true match; counted as having one", stacklevel=3
        )
    return score, correct, has_true


def _finite_scores(score: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Scores with -inf / +inf replaced by sentinels just outside the finite range (same order,
    same ties), and the two sentinels."""
    finite = score[np.isfinite(score)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 0.0)
    span = max(hi - lo, 1.0)
    low, high = lo - span, hi + span
    out = np.where(score == -np.inf, low, np.where(score == np.inf, high, score))
    return out, low, high


def _sklearn_pr(score: np.ndarray, correct: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from sklearn.metrics import precision_recall_curve

    s, low, high = _finite_scores(score)
    precision, recall, thresholds = precision_recall_curve(correct, s)
    thresholds = np.where(thresholds == low, -np.inf, np.where(thresholds == high, np.inf, thresholds))
    return precision, recall, thresholds


def pr_curve(
    score: Any, correct: Any, has_true_match: Any, convention: str = "paper"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Precision, recall and thresholds (scikit-learn's precision_recall_curve layout: by
    increasing threshold, with a final point precision 1, recall 0 and no threshold) in the
    `paper` or `strict` convention (module docstring). Recall is NaN where undefined (no
    correct match in the paper convention, no true match in the strict one); empty input
    gives precision [1], recall [NaN] and no threshold."""
    if convention not in CONVENTIONS:
        raise LcdError(f"metrics: unknown convention {convention!r}; known: {', '.join(CONVENTIONS)}")
    score, correct, has_true = _inputs(score, correct, has_true_match)
    if score.size == 0:
        warnings.warn("metrics: no queries; the PR curve is empty", stacklevel=2)
        return np.array([1.0]), np.array([np.nan]), np.array([])
    n_correct = int(correct.sum())
    n_true = int((has_true | correct).sum())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # sklearn's "no positive class"; we warn below
        precision, recall, thresholds = _sklearn_pr(score, correct)
    if n_correct == 0:
        recall = np.zeros_like(recall) if convention == "strict" and n_true else np.full_like(recall, np.nan)
        warnings.warn("metrics: no correct match; the paper recall is undefined", stacklevel=2)
    elif convention == "strict":
        recall = recall * (n_correct / n_true)
    return precision, recall, thresholds


def _recall_at_full_precision(precision: np.ndarray, recall: np.ndarray) -> float:
    full = precision == 1.0
    return float(recall[full].max()) if full.any() else 0.0


def _nan_metrics(n: int, n_correct: int, n_true: int) -> dict[str, Any]:
    return {
        "recall_at_100p": {"paper": float("nan"), "strict": float("nan")},
        "roc_auc": float("nan"),
        "max_f1": float("nan"),
        "average_precision": float("nan"),
        "n_queries": n,
        "n_correct": n_correct,
        "n_true": n_true,
    }


def lcd_metrics(score: Any, correct: Any, has_true_match: Any, has_candidate: Any = None) -> dict[str, Any]:
    """Recall at 100% precision (paper and strict), ROC AUC, max F1, average precision (paper
    convention) and the counts n_queries, n_correct, n_true, n_no_candidate; edge cases in the
    module docstring (NaN with a warning, never an exception)."""
    from sklearn.metrics import average_precision_score, roc_auc_score

    score, correct, has_true = _inputs(score, correct, has_true_match)
    n_no_candidate = 0
    if has_candidate is not None:
        keep = np.asarray(has_candidate, dtype=bool).reshape(-1)
        if keep.shape != score.shape:
            raise LcdError(f"metrics: has_candidate has {keep.size} entries for {score.size} queries")
        n_no_candidate = int((~keep).sum())
        score, correct, has_true = score[keep], correct[keep], has_true[keep]
    n = int(score.size)
    n_correct = int(correct.sum())
    n_true = int((has_true | correct).sum())
    out = _nan_metrics(n, n_correct, n_true)
    out["n_no_candidate"] = n_no_candidate
    if n == 0:
        warnings.warn("metrics: no queries; every metric is NaN", stacklevel=2)
        return out
    n_true_eff = int((has_true | correct).sum())
    if n_correct == 0:
        warnings.warn(
            "metrics: no correct match; paper recall, ROC AUC, max F1 and average precision are NaN", stacklevel=2
        )
        out["recall_at_100p"]["strict"] = 0.0 if n_true_eff else float("nan")
        return out

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        precision, recall, _ = _sklearn_pr(score, correct)
        s, _, _ = _finite_scores(score)
        out["average_precision"] = float(average_precision_score(correct, s))
        if n_correct < n:
            out["roc_auc"] = float(roc_auc_score(correct, s))
    if n_correct == n:
        warnings.warn("metrics: every match is correct; ROC AUC is NaN (no negatives)", stacklevel=2)
    r100 = _recall_at_full_precision(precision, recall)
    out["recall_at_100p"] = {"paper": r100, "strict": r100 * n_correct / n_true_eff}
    denom = precision + recall
    f1 = np.divide(2 * precision * recall, denom, out=np.zeros_like(denom), where=denom > 0)
    out["max_f1"] = float(f1.max())
    return out
