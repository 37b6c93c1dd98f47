"""Loop-closure metrics written from their definitions with plain loops, independent of
lcdbench.metrics and scikit-learn, for tests that check saved numbers."""

from __future__ import annotations

import numpy as np


def recall_at_full_precision(score: np.ndarray, correct: np.ndarray) -> float:
    """Paper convention: accept queries in decreasing score (ties together) while every
    accepted one is correct; the recall reached, as a fraction of the correct matches."""
    order = np.argsort(-np.asarray(score), kind="stable")
    tp = i = 0
    while i < len(order):
        j = i
        while j + 1 < len(order) and score[order[j + 1]] == score[order[i]]:
            j += 1
        group = order[i : j + 1]
        if not np.asarray(correct)[group].all():
            break
        tp += len(group)
        i = j + 1
    return tp / int(np.sum(correct))


def roc_auc(score: np.ndarray, correct: np.ndarray) -> float:
    """The Mann-Whitney statistic: P(score of a correct match > score of a wrong one), ties 1/2."""
    pos, neg = np.asarray(score)[np.asarray(correct)], np.asarray(score)[~np.asarray(correct)]
    u = sum((p > n) + 0.5 * (p == n) for p in pos for n in neg)
    return float(u / (len(pos) * len(neg)))


def mean_std_text(values: list[float], scale: float, digits: int) -> str:
    """'mean ± std' (sample std) as the report prints a cell."""
    v = np.asarray(values, dtype=np.float64) * scale
    text = f"{v.mean():.{digits}f}"
    if len(v) > 1:
        text += f" ± {v.std(ddof=1):.{digits}f}"
    return text
