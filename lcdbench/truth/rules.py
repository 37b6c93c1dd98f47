"""The distance rule and the exclusion, on arrays (no I/O).

Conventions, one place: a reference r is a *candidate* for query q when it lies strictly more than
`frames` frames before it (r < q - frames), and, when set (> 0), strictly more than `seconds`
before it in time and strictly more than `metres` of travel before it along the trajectory. A
candidate is a *loop* under the distance rule when it lies at most `radius_m` from the query
(distance <= radius), measured on the ground plane (x, y of z-up poses: dims 2) or in 3D (dims 3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Exclusion:
    """How far before a query its candidates must lie: frames, and optionally seconds and
    metres travelled (0: not used); all three must hold."""

    frames: int = 50
    seconds: float = 0.0
    metres: float = 0.0

    def describe(self) -> str:
        """The exclusion in words ("50 frames", "50 frames and 30 s", ...)."""
        parts = [f"{self.frames} frames"] if self.frames or not (self.seconds or self.metres) else []
        if self.seconds:
            parts.append(f"{self.seconds:g} s")
        if self.metres:
            parts.append(f"{self.metres:g} m travelled")
        return " and ".join(parts)


def positions(poses: np.ndarray, dims: int) -> np.ndarray:
    """Positions (n, dims) of z-up sensor-to-world poses (n, 4, 4): x, y (dims 2) or x, y, z."""
    return np.asarray(poses, dtype=np.float64)[:, :dims, 3].copy()


def travelled(poses: np.ndarray, dims: int) -> np.ndarray:
    """Cumulative distance travelled (n,) metres at each frame, in the same dims as positions."""
    p = positions(poses, dims)
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1) if len(p) > 1 else np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(steps)])


def outside_exclusion(q: np.ndarray, r: np.ndarray, exclusion: Exclusion, times: np.ndarray | None = None,
                      travel: np.ndarray | None = None) -> np.ndarray:
    """Whether each reference r[k] is a candidate for query q[k] (see the module doc). `times`
    (n,) is needed for a seconds exclusion, `travel` (n,) (from travelled()) for metres."""
    q, r = np.asarray(q, np.int64), np.asarray(r, np.int64)
    ok = r < q - exclusion.frames
    if exclusion.seconds:
        if times is None:
            raise ValueError("a seconds exclusion needs the frame times")
        times = np.asarray(times, np.float64)
        ok &= times[q] - times[r] > exclusion.seconds
    if exclusion.metres:
        if travel is None:
            raise ValueError("a metres-travelled exclusion needs the distance travelled")
        ok &= travel[q] - travel[r] > exclusion.metres
    return ok


def candidate_mask(n: int, exclusion: Exclusion, times: np.ndarray | None = None,
                   travel: np.ndarray | None = None) -> np.ndarray:
    """Candidate mask (n, n) bool: [q, r] true when reference r is a candidate for query q."""
    q = np.arange(n)[:, None]
    r = np.arange(n)[None, :]
    mask = r < q - exclusion.frames
    if exclusion.seconds:
        t = np.asarray(times, np.float64)
        mask &= (t[:, None] - t[None, :]) > exclusion.seconds
    if exclusion.metres:
        s = np.asarray(travel, np.float64)
        mask &= (s[:, None] - s[None, :]) > exclusion.metres
    return mask


def pairs_within(pos: np.ndarray, radius_m: float) -> np.ndarray:
    """Every pair (k, 2) int64 of frames at most radius_m apart, as (later, earlier) rows sorted by
    query then reference."""
    from scipy.spatial import cKDTree

    pos = np.asarray(pos, dtype=np.float64)
    if len(pos) < 2:
        return np.zeros((0, 2), np.int64)
    # a hair wider, then exactly d <= radius: the tree's own test may round the other way
    pairs = cKDTree(pos).query_pairs(radius_m * (1 + 1e-9) + 1e-12, output_type="ndarray")
    if not len(pairs):
        return np.zeros((0, 2), np.int64)
    out = np.stack([pairs.max(1), pairs.min(1)], axis=1).astype(np.int64)
    d = np.linalg.norm(pos[out[:, 0]] - pos[out[:, 1]], axis=1)
    out = out[d <= radius_m]
    return out[np.lexsort((out[:, 1], out[:, 0]))]
