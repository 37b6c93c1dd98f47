"""GroundTruth: the loop pairs, candidates and correctness of one sequence under one rule.

A `TruthRule` is what a protocol's ground-truth options say (lcdbench.protocol builds it); this
module imports no protocol. Under the distance rule a loop pair is a candidate pair at most
`radius_m` apart (rules.py); under the overlap rule it is a candidate pair at most `radius_m`
apart whose scans overlap by at least `overlap_threshold` (overlap.py): pairs farther apart are
not computed and count as overlap 0, so `radius_m` must exceed the distance at which scans can
still overlap that much.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .rules import Exclusion, candidate_mask, outside_exclusion, pairs_within, positions, travelled

KINDS = ("distance", "overlap")


@dataclass(frozen=True)
class TruthRule:
    """Which pairs are loops: `kind` distance (within radius_m, in `dims`) or overlap (within
    radius_m and overlap >= overlap_threshold at range tolerance overlap_tolerance_m), among the
    candidates `exclusion` leaves."""

    kind: str = "distance"
    radius_m: float = 5.0
    dims: int = 2
    exclusion: Exclusion = field(default_factory=Exclusion)
    overlap_threshold: float = 0.3
    overlap_tolerance_m: float = 1.0

    def describe(self) -> str:
        """The rule in words, as tables print it."""
        plane = "ground plane" if self.dims == 2 else "3D"
        if self.kind == "overlap":
            return (f"overlap >= {self.overlap_threshold:g} (range tolerance {self.overlap_tolerance_m:g} m) among "
                    f"pairs within {self.radius_m:g} m ({plane}), outside {self.exclusion.describe()}")
        return f"within {self.radius_m:g} m ({plane}), outside {self.exclusion.describe()}"

    @property
    def needs_times(self) -> bool:
        """Whether the rule needs the frames' timestamps."""
        return bool(self.exclusion.seconds)

    @property
    def needs_scans(self) -> bool:
        """Whether the rule needs the scans (the overlap rule)."""
        return self.kind == "overlap"


@dataclass(frozen=True)
class GroundTruth:
    """Loop ground truth of one sequence: `pairs` (k, 2) int64 (query, reference) rows, query
    later, sorted; their `distance_m` (k,) in the rule's dims and `overlap` (k,) (NaN under the
    distance rule); `positions` (n, dims) for correctness under the distance rule."""

    n: int
    rule: TruthRule
    pairs: np.ndarray
    distance_m: np.ndarray
    overlap: np.ndarray
    positions: np.ndarray
    times: np.ndarray | None = None
    travel: np.ndarray | None = None

    @property
    def has_true_match(self) -> np.ndarray:
        """(n,) bool: whether each query has at least one loop pair."""
        out = np.zeros(self.n, dtype=bool)
        out[self.pairs[:, 0]] = True
        return out

    def candidates(self) -> np.ndarray:
        """Candidate mask (n, n) bool of references per query."""
        return candidate_mask(self.n, self.rule.exclusion, self.times, self.travel)

    def is_correct(self, pred_ref: np.ndarray) -> np.ndarray:
        """(n,) bool: whether each query's predicted reference (-1: none) is a true match: within
        radius_m under the distance rule (as for every protocol, whatever the exclusion), a loop
        pair under the overlap rule."""
        pred_ref = np.asarray(pred_ref, np.int64)
        out = np.zeros(len(pred_ref), dtype=bool)
        q = np.nonzero(pred_ref >= 0)[0]
        if self.rule.kind == "overlap":
            keys = self.pairs[:, 0] * self.n + self.pairs[:, 1]
            out[q] = np.isin(q * self.n + pred_ref[q], keys)
        else:
            d = np.linalg.norm(self.positions[q] - self.positions[pred_ref[q]], axis=1)
            out[q] = d <= self.rule.radius_m
        return out


def candidate_pairs(rule: TruthRule, poses: np.ndarray, times: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The candidate pairs (k, 2) within rule.radius_m and their distances (k,)."""
    pos = positions(poses, rule.dims)
    pairs = pairs_within(pos, rule.radius_m)
    travel = travelled(poses, rule.dims) if rule.exclusion.metres else None
    pairs = pairs[outside_exclusion(pairs[:, 0], pairs[:, 1], rule.exclusion, times, travel)]
    return pairs, np.linalg.norm(pos[pairs[:, 0]] - pos[pairs[:, 1]], axis=1)


def build(rule: TruthRule, poses: np.ndarray, times: np.ndarray | None = None,
          overlaps: Callable[[np.ndarray], np.ndarray] | None = None) -> GroundTruth:
    """The GroundTruth of a trajectory (poses (n, 4, 4) z-up sensor-to-world, times (n,)
    seconds); under the overlap rule `overlaps(pairs)` gives the overlap of candidate pairs."""
    poses = np.asarray(poses, np.float64)
    if rule.needs_times and times is None:
        raise ValueError("this rule's seconds exclusion needs the frame times")
    pairs, dist = candidate_pairs(rule, poses, times)
    ov = np.full(len(pairs), np.nan)
    if rule.kind == "overlap":
        if overlaps is None:
            raise ValueError("the overlap rule needs the scans' overlaps")
        ov = np.asarray(overlaps(pairs), np.float64) if len(pairs) else ov
        keep = ov >= rule.overlap_threshold
        pairs, dist, ov = pairs[keep], dist[keep], ov[keep]
    travel = travelled(poses, rule.dims) if rule.exclusion.metres else None
    return GroundTruth(len(poses), rule, pairs, dist, ov, positions(poses, rule.dims),
                       None if times is None else np.asarray(times, np.float64), travel)
