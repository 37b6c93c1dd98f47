"""Per-sequence counts of a GroundTruth and the geometry of its loops (what `lcdbench truth`
prints): frames with a true loop, loop pairs, the share of reverse-direction loops and the
offsets, as `lcdbench simulate --revisit-stats` computes them (lcdbench.simcheck.revisit_stats).

Each loop frame i is described by its nearest loop partner j on the ground plane: planar offset,
lateral offset (from the earlier trajectory's segments j-1..j+1), heading difference folded to
[0, 90] degrees, and reverse when the headings differ by more than 90 degrees.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..simcheck.revisit_stats import RevisitStats, point_to_polyline, summarize
from .ground_truth import GroundTruth


@dataclass(frozen=True)
class TruthCounts:
    """Counts of one sequence under one rule, with the loops' geometry."""

    sequence: str
    frames: int
    loop_frames: int
    loop_pairs: int
    reverse_pair_share: float
    geometry: RevisitStats

    def as_dict(self) -> dict:
        """Plain-data form (JSON-able)."""
        d = {k: getattr(self, k) for k in ("sequence", "frames", "loop_frames", "loop_pairs", "reverse_pair_share")}
        d["geometry"] = self.geometry.as_dict()
        return d


def heading_difference(yaw: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """|yaw_i - yaw_j| wrapped to [0, pi]."""
    return np.abs(np.angle(np.exp(1j * (yaw[i] - yaw[j]))))


def nearest_partners(gt: GroundTruth, xy: np.ndarray, yaw: np.ndarray) -> dict[str, np.ndarray]:
    """Per loop frame its nearest loop partner and the geometry of the pair (module doc), in the
    form lcdbench.simcheck.revisit_stats.summarize takes."""
    p = gt.pairs
    d = np.linalg.norm(xy[p[:, 0]] - xy[p[:, 1]], axis=1)
    order = np.lexsort((d, p[:, 0]))
    first = np.ones(len(order), bool)
    first[1:] = p[order[1:], 0] != p[order[:-1], 0]
    sel = order[first]
    i, j, planar = p[sel, 0], p[sel, 1], d[sel]
    lateral = np.array([min([point_to_polyline(xy[a], xy[k], xy[k + 1]) for k in (b - 1, b) if 0 <= k < a - 1],
                            default=pl) for a, b, pl in zip(i, j, planar)])
    h = heading_difference(yaw, i, j)
    return {"i": i, "j": j, "planar": planar, "lateral": lateral.reshape(-1), "heading": np.minimum(h, np.pi - h),
            "opposite": h > np.pi / 2}


def truth_counts(sequence: str, gt: GroundTruth, poses: np.ndarray) -> TruthCounts:
    """The TruthCounts of one sequence's GroundTruth (poses z-up, as given to it)."""
    poses = np.asarray(poses, np.float64)
    xy = poses[:, :2, 3]
    yaw = np.arctan2(poses[:, 1, 0], poses[:, 0, 0])
    partners = nearest_partners(gt, xy, yaw)
    rev = heading_difference(yaw, gt.pairs[:, 0], gt.pairs[:, 1]) > np.pi / 2
    return TruthCounts(sequence, gt.n, int(gt.has_true_match.sum()), len(gt.pairs),
                       float(rev.mean()) if len(rev) else float("nan"), summarize(partners, gt.n))
