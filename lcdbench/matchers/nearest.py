"""Single-frame nearest-neighbour matching: each query takes its closest allowed reference.

Scores (higher = more confident), chosen by `score`:

- `"distance"` (default): score = -distance to the matched reference, the usual threshold on
  descriptor distance (Scan Context, LCDNet PR curves).
- `"ratio"`: score = 1 - best / second in [0, 1], second = the least distance among allowed
  references more than `rwindow / 2` frames from the match (a ratio test like SeqSLAM's
  score, without the sequence); 0 when there is no such reference or second is 0. Needs
  non-negative distances.

Ties go to the lowest reference index. `top_refs` ranks a query's allowed references by
distance (the same ties). A query with no allowed reference gets pred_ref -1, score -inf.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ConfigError, LcdError
from ..matcher import Matcher, Matches, StreamPlan, ranked_refs, top_k

_SCORES = ("distance", "ratio")


class Nearest(Matcher):
    """Nearest neighbour per query row; score -distance (default) or a ratio test (module
    docstring)."""

    name = "nearest"
    default_conf: dict[str, Any] = {"score": "distance", "rwindow": 10}
    param_docs: dict[str, str] = {
        "score": "confidence: 'distance' (-distance to the match) or 'ratio' (1 - best / second, second the "
                 "least distance more than rwindow / 2 frames from the match; needs distances >= 0)",
        "rwindow": "score 'ratio': references within rwindow / 2 frames of the match are no second best "
                   "(frames, integer >= 0)",
    }

    def _init(self, conf: dict[str, Any]) -> None:
        if conf["score"] not in _SCORES:
            raise ConfigError(f"matcher 'nearest': score must be one of {_SCORES}, got {conf['score']!r}")
        rw = conf["rwindow"]
        if not isinstance(rw, int) or isinstance(rw, bool) or rw < 0:
            raise ConfigError(f"matcher 'nearest': rwindow must be an integer >= 0, got {rw!r}")

    def _stream_plan(self, n_query: int, n_ref: int) -> StreamPlan:
        """A query's match reads its own row, up to its last candidate."""
        return StreamPlan()

    def _match(self, dist: np.ndarray, allowed: np.ndarray | None) -> Matches:
        dist = np.asarray(dist)
        nq, nr = dist.shape
        pred = np.full(nq, -1, dtype=np.int64)
        score = np.full(nq, -np.inf)
        d = dist.astype(np.float64)  # a copy: masked entries are overwritten below
        if allowed is not None:
            allowed = np.asarray(allowed, dtype=bool)
            d[~allowed] = np.inf
            present = allowed.any(axis=1)
        else:
            present = np.ones(nq, dtype=bool)
        rows = np.arange(nq)
        best = np.argmin(d, axis=1)
        best_val = d[rows, best]
        ok = present & np.isfinite(best_val)
        pred[ok] = best[ok]
        top = ranked_refs(d, top_k(nr))
        if self.conf["score"] == "distance":
            score[ok] = -best_val[ok]
            return Matches(pred, score, top)
        if (dist < 0).any():
            raise LcdError("nearest: score 'ratio' needs non-negative distances")
        half = self.conf["rwindow"] // 2
        cols = np.clip(best[:, None] + np.arange(-half, half + 1)[None, :], 0, nr - 1)
        d[rows[:, None], cols] = np.inf
        second = d.min(axis=1)
        good = ok & np.isfinite(second) & (second > 0)
        ratio = np.zeros(nq)
        ratio[good] = 1.0 - best_val[good] / second[good]
        score[ok] = np.clip(ratio[ok], 0.0, 1.0)
        return Matches(pred, score, top)
