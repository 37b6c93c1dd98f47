"""Loop-closure metrics from per-query arrays, on scikit-learn's curves.

Inputs, one entry per query: `score` (higher = more confident; the query's match is accepted
when score >= threshold), `correct` (the predicted reference lies within d_thresh of the
query's true position), `has_true_match` (some candidate reference does), optionally
`has_candidate` (the query had any candidate at all) and `top_correct` ((n, K) bool: whether
each of the query's K best-ranked references lies within d_thresh, best first; column 0 is
`correct`). `from_arrays` reads all of them from a run's arrays.npz.

Counting
--------
At a threshold t the accepted queries are those with score >= t; TP(t) = accepted correct
matches, FP(t) = accepted wrong ones, precision P(t) = TP / (TP + FP), the same in both
recall conventions (docs/design.md):

- `paper` (Yin et al. 2018): the positives are the correct matches; a false negative is a
  correct match rejected by the threshold. R_paper(t) = TP / n_correct.
- `strict`: the positives are the queries with a true match (n_true; a query whose match is
  correct counts as having one, should the inputs say otherwise); a false negative is any of
  them not accepted correctly, whether the threshold rejected it or the matcher picked the
  wrong place. R_strict(t) = TP / n_true = R_paper(t) * n_correct / n_true.

Thresholds are the distinct scores: one threshold accepts every query of a score together
(ties), as scikit-learn's curves do. Each metric below is reported in both conventions as
`{"paper": .., "strict": ..}`, except ROC AUC (paper only) and Recall@N (strict only).

Definitions
-----------
- **Recall at 100% precision**, `recall_at_100p`: max R(t) over the thresholds with P(t) = 1;
  0 when the top-scored query is wrong (no threshold reaches precision 1). Yin et al.'s
  Table I reports it in the paper convention.
- **Maximum F1**, `max_f1`: max over t of F1(t) = 2 P(t) R(t) / (P(t) + R(t)) (0 where both
  are 0). The strict one takes the positives of the KITTI loop-closure evaluations of
  OverlapNet (Chen et al., RSS 2020) and LoGG3D-Net (Vidanapathirana et al., ICRA 2022):
  every query with a true loop is a positive, so a loop that is not closed costs recall
  however the matcher missed it. One detail differs from LoGG3D-Net's evaluation script,
  which counts an accepted wrong match on a query with a loop as a false positive only;
  here it is also a missed loop (the loop was not closed), so strict recall and F1 are at most
  that script's.
- **Average precision**, `average_precision`: the step-wise area under the PR curve,
  AP = sum over thresholds, high to low, of (R_n - R_(n-1)) P_n (scikit-learn's
  average_precision_score for the paper convention). With R_strict = R_paper * n_correct /
  n_true every recall step scales alike, so AP_strict = AP_paper * n_correct / n_true: the area
  under the strict curve, whose recall stops at n_correct / n_true.
- **Extended precision**, `extended_precision` (Ferrarini et al., "Exploring Performance
  Bounds of Visual Place Recognition Using Extended Precision", RA-L 2020):
  EP = (P_R0 + R_P100) / 2, with P_R0 the precision at the curve's minimum recall (here the
  precision of the top-scored queries, accepted together at the highest threshold: 1 when
  the most confident match is correct, 0 when it is wrong) and R_P100 the recall at 100%
  precision above. EP is 0 when the top match is wrong, at least 0.5 when it is right, 1 for
  a perfect ranking; P_R0 is the same in both conventions, R_P100 is not.
- **Recall@N**, `recall_at_n` for N in RECALL_AT_N = (1, 5, 10, 25) (PointNetVLAD, Uy and
  Lee, CVPR 2018; OverlapTransformer, Ma et al., RA-L 2022): the share of the queries with a
  true match for which any of the N best-ranked references lies within d_thresh, with no
  threshold on the score (a retrieval metric). Strict denominator n_true. Recall@1 =
  n_correct / n_true, the strict recall when every match is accepted. Under SeqSLAM the
  ranking is by its sequence cost. Without `top_correct` (a matcher that ranks no
  references) Recall@N is NaN, with a `NoRankingWarning`.
- **ROC AUC**, `roc_auc`: the area under the ROC curve of `correct` against the score
  (paper convention only).

Edge cases (never an exception; a `warnings.warn` says what happened):

- empty input: every metric NaN, counts 0.
- no correct match (n_correct = 0): every paper metric and ROC AUC NaN (undefined); the strict
  recall at 100% precision, max F1, AP and EP are 0 (NaN if n_true = 0 too).
- every query correct: ROC AUC NaN (no negatives); the others are defined (recall 1, AP 1).
- n_true = 0 but some match correct: handled by the rule above (correct implies a true match;
  so does a correct reference among the ranked ones).
- score -inf ranks below every finite score, +inf above every finite score; NaN scores are
  treated as -inf. Returned thresholds keep -inf / +inf.
- queries with no candidate reference at all (`has_candidate` False, e.g. the first frames of
  a revisit sequence) are left out of every metric and counted as `n_no_candidate`: there was
  nothing to match, so they are neither a rejected match nor a correct rejection.

`n_true` is the number of queries with a true match among those scored: the denominator of
every strict metric.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np

from .errors import LcdError

CONVENTIONS = ("paper", "strict")
#: The N of Recall@N; the ranked references a run keeps per query (arrays.npz) are the largest.
RECALL_AT_N = (1, 5, 10, 25)
TOP_K = max(RECALL_AT_N)


class NoRankingWarning(UserWarning):
    """The matcher ranked no references (no `top_correct`): Recall@N is NaN."""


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


def _max_f1(precision: np.ndarray, recall: np.ndarray) -> float:
    denom = precision + recall
    f1 = np.divide(2 * precision * recall, denom, out=np.zeros_like(denom), where=denom > 0)
    return float(f1.max())


def _pair(paper: float = math.nan, strict: float = math.nan) -> dict[str, float]:
    return {"paper": float(paper), "strict": float(strict)}


def _nan_metrics(n: int, n_correct: int, n_true: int) -> dict[str, Any]:
    return {
        "recall_at_100p": _pair(),
        "roc_auc": math.nan,
        "max_f1": _pair(),
        "average_precision": _pair(),
        "extended_precision": _pair(),
        "recall_at_n": {str(k): math.nan for k in RECALL_AT_N},
        "n_queries": n,
        "n_correct": n_correct,
        "n_true": n_true,
    }


def _top_correct(top_correct: Any, correct: np.ndarray) -> np.ndarray | None:
    if top_correct is None:
        return None
    top = np.asarray(top_correct)
    if top.ndim != 2 or top.shape[0] != correct.size or top.shape[1] < 1:
        raise LcdError(f"metrics: top_correct has shape {top.shape}, expected ({correct.size}, K >= 1)")
    if top.dtype != bool and not (top.size == 0 or np.isin(top, (0, 1)).all()):
        raise LcdError("metrics: top_correct must be boolean")
    top = top.astype(bool)
    differ = int((top[:, 0] != correct).sum())
    if differ:
        raise LcdError(f"metrics: top_correct[:, 0] differs from correct in {differ} queries (the best-ranked "
                       "reference must be the matched one)")
    return top


def recall_at_n(top_correct: np.ndarray, has_true: np.ndarray) -> dict[str, float]:
    """Recall@N for N in RECALL_AT_N (module docstring): of the `has_true` queries, the share
    with a correct reference among their N best-ranked (`top_correct` (n, K), best first;
    columns beyond K count as not correct). NaN when no query has a true match."""
    top = np.asarray(top_correct, dtype=bool)
    has_true = np.asarray(has_true, dtype=bool) | top.any(axis=1)
    n_true = int(has_true.sum())
    if n_true == 0:
        return {str(k): math.nan for k in RECALL_AT_N}
    hit = np.logical_or.accumulate(top, axis=1) & has_true[:, None]
    return {str(k): float(hit[:, min(k, top.shape[1]) - 1].sum() / n_true) for k in RECALL_AT_N}


def lcd_metrics(score: Any, correct: Any, has_true_match: Any, has_candidate: Any = None,
                top_correct: Any = None) -> dict[str, Any]:
    """Every metric of the module docstring, in both conventions where it has two, and the
    counts n_queries, n_correct, n_true, n_no_candidate; edge cases in the module docstring
    (NaN with a warning, never an exception)."""
    from sklearn.metrics import average_precision_score, roc_auc_score

    score, correct, has_true = _inputs(score, correct, has_true_match)
    top = _top_correct(top_correct, correct)
    n_no_candidate = 0
    if has_candidate is not None:
        keep = np.asarray(has_candidate, dtype=bool).reshape(-1)
        if keep.shape != score.shape:
            raise LcdError(f"metrics: has_candidate has {keep.size} entries for {score.size} queries")
        n_no_candidate = int((~keep).sum())
        score, correct, has_true = score[keep], correct[keep], has_true[keep]
        top = None if top is None else top[keep]
    has_true = has_true | correct | (top.any(axis=1) if top is not None else False)
    n = int(score.size)
    n_correct = int(correct.sum())
    n_true = int(has_true.sum())
    out = _nan_metrics(n, n_correct, n_true)
    out["n_no_candidate"] = n_no_candidate
    if n == 0:
        warnings.warn("metrics: no queries; every metric is NaN", stacklevel=2)
        return out
    if top is None:
        warnings.warn("metrics: no ranked references (top_correct); Recall@N is NaN", NoRankingWarning, stacklevel=2)
    else:
        out["recall_at_n"] = recall_at_n(top, has_true)
    if n_correct == 0:
        warnings.warn("metrics: no correct match; the paper metrics and ROC AUC are NaN", stacklevel=2)
        if n_true:
            for key in ("recall_at_100p", "max_f1", "average_precision", "extended_precision"):
                out[key]["strict"] = 0.0
        return out

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        precision, recall, _ = _sklearn_pr(score, correct)
        s, _, _ = _finite_scores(score)
        ap = float(average_precision_score(correct, s))
        if n_correct < n:
            out["roc_auc"] = float(roc_auc_score(correct, s))
    if n_correct == n:
        warnings.warn("metrics: every match is correct; ROC AUC is NaN (no negatives)", stacklevel=2)
    share = n_correct / n_true
    r100 = _recall_at_full_precision(precision, recall)
    p_r0 = float(correct[s == s.max()].mean())
    out["recall_at_100p"] = _pair(r100, r100 * share)
    out["max_f1"] = _pair(_max_f1(precision, recall), _max_f1(precision, recall * share))
    out["average_precision"] = _pair(ap, ap * share)
    out["extended_precision"] = _pair((p_r0 + r100) / 2, (p_r0 + r100 * share) / 2)
    return out


def from_arrays(arrays: Mapping[str, np.ndarray], sequence: str | None = None) -> dict[str, Any]:
    """lcd_metrics of a run's per-query arrays (arrays.npz), pooled or of one `sequence`.
    Arrays of schema 1 carry no `has_candidate` (taken as pred_ref >= 0, as those runs
    counted it) and no `top_correct` (Recall@N NaN)."""
    keep = slice(None) if sequence is None else np.asarray(arrays["sequence"]) == sequence
    has_candidate = arrays["has_candidate"] if "has_candidate" in arrays else np.asarray(arrays["pred_ref"]) >= 0
    top = arrays.get("top_correct")
    return lcd_metrics(np.asarray(arrays["score"])[keep], np.asarray(arrays["correct"])[keep],
                       np.asarray(arrays["has_true_match"])[keep], np.asarray(has_candidate)[keep],
                       None if top is None else np.asarray(top)[keep])


def metric_value(metrics: Mapping[str, Any], key: str, convention: str = "paper") -> float:
    """One figure of a metrics block in either stored shape: a `{"paper", "strict"}` dict
    (schema 2) or a float (schema 1's max_f1 and average_precision, paper convention only:
    its strict value is NaN); a missing key or None (NaN in result.json) is NaN."""
    if convention not in CONVENTIONS:
        raise LcdError(f"metrics: unknown convention {convention!r}; known: {', '.join(CONVENTIONS)}")
    v = metrics.get(key)
    if isinstance(v, Mapping):
        v = v.get(convention)
    elif convention != "paper":
        v = None
    return math.nan if v is None else float(v)
