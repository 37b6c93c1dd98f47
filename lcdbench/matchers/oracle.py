"""The protocol's ceiling: an oracle that matches by the true poses, not by descriptors.

UPPER BOUND, NOT A METHOD. For each query the oracle picks the allowed reference whose true
ground-plane position is nearest the viewpoint the query map was cut at (the perturbed one):
what a descriptor that recognised the place of the view perfectly would pick, frame by frame.
Under translation noise of amplitude t that reference is often more than `d_thresh_m` from the
query's true position, so even this pick is counted wrong (at `T10_*` with 5 m about half the
time). Its score is chosen by `score`:

- `"error"` (default): minus the distance between the picked reference and the query's true
  position, a perfect confidence: every correct pick outranks every wrong one, so the oracle's
  strict recall at 100% precision equals its fraction of correct picks, the cap the protocol
  puts on the strict recall of any single-frame matcher (its AP and ROC AUC are 1).
- `"distance"`: minus the distance between the viewpoint and the picked reference, what the
  geometry of the view alone says.

A sequence matcher can exceed the cap, because the noise is drawn independently per frame.

The distance matrix is ignored; the positions come from the `MatchGeometry` the harness passes
(reference = the sequence at its true poses, query = the query viewpoints; query i is frame i of
the reference sequence, in both viewpoint and revisit mode, so its true position is reference
i). `lcdbench report` recomputes the same rows from the viewpoints saved in every run's arrays
(`oracle_matches`), so oracle runs are not needed for the report.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ConfigError, LcdError
from ..matcher import MatchGeometry, Matcher, Matches, ranked_refs, top_k

#: Queries per block of the query x reference distance computation.
_BLOCK = 256


def oracle_matches(query_xy: np.ndarray, ref_xy: np.ndarray, allowed: np.ndarray | None = None,
                   true_xy: np.ndarray | None = None) -> Matches:
    """Per query the allowed reference nearest its viewpoint `query_xy` (n_query, 2) among the
    reference positions `ref_xy` (n_ref, 2); ties go to the lowest index. Score: minus the
    distance from the pick to the query's true position `true_xy` (n_query, 2) when given (a
    perfect confidence), else minus the distance from the viewpoint (m). A query with no allowed
    reference gets pred_ref -1 and score -inf. `top_refs`: the allowed references by distance
    from the viewpoint, nearest first (the same ties)."""
    q = np.asarray(query_xy, dtype=np.float64)[:, :2]
    r = np.asarray(ref_xy, dtype=np.float64)[:, :2]
    nq = len(q)
    pred = np.full(nq, -1, dtype=np.int64)
    score = np.full(nq, -np.inf)
    top = np.full((nq, top_k(len(r))), -1, np.int64)
    if allowed is not None and np.shape(allowed) != (nq, len(r)):
        raise LcdError(f"oracle: candidate mask shape {np.shape(allowed)} != ({nq}, {len(r)})")
    if true_xy is not None and np.shape(true_xy)[0] != nq:
        raise LcdError(f"oracle: {np.shape(true_xy)[0]} true positions for {nq} queries")
    if len(r) == 0:
        return Matches(pred, score, top)
    for lo in range(0, nq, _BLOCK):
        hi = min(nq, lo + _BLOCK)
        d = np.sqrt(((q[lo:hi, None, :] - r[None, :, :]) ** 2).sum(-1))
        if allowed is not None:
            d[~np.asarray(allowed[lo:hi], dtype=bool)] = np.inf
        best = np.argmin(d, axis=1)
        val = d[np.arange(hi - lo), best]
        ok = np.isfinite(val)
        pred[lo:hi][ok] = best[ok]
        score[lo:hi][ok] = -val[ok]
        top[lo:hi] = ranked_refs(d, top.shape[1])
    if true_xy is not None:
        t = np.asarray(true_xy, dtype=np.float64)[:, :2]
        ok = pred >= 0
        score[ok] = -np.linalg.norm(r[pred[ok]] - t[ok], axis=1)
    return Matches(pred, score, top)


_SCORES = ("error", "distance")


class Oracle(Matcher):
    """UPPER BOUND from the true poses (module docstring): the allowed reference nearest each
    query's viewpoint, scored by minus its error (default) or minus its distance from the
    viewpoint; the descriptor distances are ignored."""

    name = "oracle"
    default_conf: dict[str, Any] = {"score": "error"}
    param_docs: dict[str, str] = {
        "score": "confidence: 'error' (-distance of the pick from the query's true position, m: a perfect "
                 "confidence) or 'distance' (-distance of the pick from the query's viewpoint, m)",
    }

    def _init(self, conf: dict[str, Any]) -> None:
        if conf["score"] not in _SCORES:
            raise ConfigError(f"matcher 'oracle': score must be one of {_SCORES}, got {conf['score']!r}")

    def _prepare(self, geometry: MatchGeometry | None) -> None:
        if geometry is None:
            raise LcdError("matcher 'oracle' needs the frames' positions (a MatchGeometry); it matches by poses")
        self._geometry = geometry

    def _match(self, dist: np.ndarray, allowed: np.ndarray | None) -> Matches:
        g = self._geometry
        true = None
        if self.conf["score"] == "error":
            if len(g.query_xy) != len(g.ref_xy):
                raise LcdError("matcher 'oracle': score 'error' needs query i to be reference frame i "
                               f"(got {len(g.query_xy)} queries, {len(g.ref_xy)} references)")
            true = g.ref_xy
        return oracle_matches(g.query_xy, g.ref_xy, allowed, true)

    def resolved(self) -> dict[str, Any]:
        """Marks the run as an upper bound in result.json."""
        return {"upper_bound": True}
