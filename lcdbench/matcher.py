"""Matcher plugins: a distance matrix in, one reference and a confidence score per query out."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .errors import ConfigError, LcdError
from .hashing import digest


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


@dataclass
class Matches:
    """Per query: the predicted reference index (-1 when no candidate) and a score
    (higher = more confident)."""

    pred_ref: np.ndarray
    score: np.ndarray


class Matcher(ABC):
    """Base class of matchers (`_init` / `_match` behind a validating `match`)."""

    name: ClassVar[str] = ""
    default_conf: ClassVar[dict[str, Any]] = {}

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

    def _prepare(self, geometry: MatchGeometry | None) -> None:
        """Resolve anything that depends on where the frames are (called before each `_match`)."""

    def resolved(self) -> dict[str, Any]:
        """The parameters the last `match` actually used (e.g. windows converted to frames)."""
        return {}

    def param_hash(self) -> str:
        """Digest of name and conf."""
        return digest({"name": self.name, "conf": self.conf})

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
        if geometry is not None and (len(geometry.ref_xy) != dist.shape[1] or len(geometry.query_xy) != nq):
            raise LcdError(f"match geometry has {len(geometry.query_xy)} x {len(geometry.ref_xy)} frames, distances {dist.shape}")
        if dist.size == 0:
            return Matches(np.full(nq, -1, dtype=np.int64), np.full(nq, -np.inf))
        if np.isnan(dist).any():
            raise LcdError(f"{self.name}: the distance matrix contains NaN")
        self._prepare(geometry)
        m = self._match(dist, allowed)
        if m.pred_ref.shape != (nq,) or m.score.shape != (nq,):
            raise LcdError(f"matcher {self.name!r} returned wrong shapes")
        return Matches(m.pred_ref.astype(np.int64), m.score.astype(np.float64))
