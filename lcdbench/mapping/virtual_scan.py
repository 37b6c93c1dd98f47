"""The virtual scan: what a sensor at another pose would have seen of a recorded local map.

On recorded data no scan exists at a perturbed viewpoint, so the query's `scan` input is made
from the raw points of the last `window` scans (the accumulated local map, in the world frame):
each point is projected into the range image of the sensor's beam geometry at the new pose
(its rows: equal-count elevation bins of the frame's own scan, one per beam; its columns: the
azimuth steps of one revolution) and only the nearest point of each pixel is kept, unless a
nearer point splatted over neighbouring columns hides it (a z-buffer).

It is an approximation, documented as such wherever a run records it: a point stands for a
patch of `point_size_m` across, spread over the azimuth columns that patch covers (not over
rows, so that the ground seen at a grazing angle does not hide itself); where the map is sparser
than one point per pixel on a near surface, a farther point can show through the gap; surfaces
no earlier scan saw are missing, and what moved is where it was when it was scanned.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Scans accumulated into the local map a virtual scan is taken in (the frame's and earlier ones).
WINDOW_FRAMES = 10
#: The patch one map point stands for, across (m): its splat over azimuth columns.
POINT_SIZE_M = 0.1
#: At most this many columns either side of a point's own.
MAX_SPLAT_COLUMNS = 4
#: A point is hidden when a splat is nearer than its range by more than this fraction ...
RANGE_TOLERANCE = 0.02
#: ... plus this many metres (the spread of one surface within a pixel).
RANGE_TOLERANCE_M = 0.1
#: The virtual scan's method version (part of the feature cache key of the sets that use it).
VERSION = 1


@dataclass(frozen=True)
class BeamGeometry:
    """A spinning sensor's range image: `edges` (rows + 1,) increasing elevation bin edges
    (radians), `cols` azimuth steps per revolution, and its range limits (m)."""

    edges: np.ndarray
    cols: int
    min_range_m: float
    max_range_m: float

    @classmethod
    def of_scan(cls, points: np.ndarray, rows: int = 64) -> "BeamGeometry":
        """The geometry of the sensor that took `points` (N, >=3, its own frame): `rows`
        equal-count elevation bins (a beam each, for a sensor of `rows` beams), as many columns
        as it has returns per row, its nearest and farthest returns as the range limits."""
        p = np.asarray(points, np.float64)[:, :3]
        r = np.linalg.norm(p, axis=1)
        p, r = p[r > 0], r[r > 0]
        if len(r) < rows:
            return cls(np.array([-np.pi / 2, np.pi / 2]), 1, 0.0, 0.0)
        el = np.arcsin(np.clip(p[:, 2] / r, -1.0, 1.0))
        edges = np.unique(np.quantile(el, np.linspace(0.0, 1.0, rows + 1)))
        pad = 0.5 * (edges[-1] - edges[0]) / max(1, len(edges) - 1)
        edges[0] -= pad
        edges[-1] += pad
        cols = max(360, int(round(len(r) / max(1, len(edges) - 1))))
        return cls(edges, cols, float(r.min()), float(r.max()))


def virtual_scan(world_points: np.ndarray, pose: np.ndarray, beams: BeamGeometry,
                 point_size_m: float = POINT_SIZE_M) -> np.ndarray:
    """The points of `world_points` (M, >=3 world x, y, z[, intensity]) visible from the sensor
    at `pose` (4x4 sensor-to-world) through `beams`: at most one per pixel of its range image,
    the nearest, dropped when a nearer splat hides it; (N, 4) float32 in the sensor frame of
    `pose`, intensity kept (0 where the points have none)."""
    wp = np.asarray(world_points)
    pose = np.asarray(pose, np.float64)
    d = [wp[:, k].astype(np.float64) - pose[k, 3] for k in range(3)]
    # column by column, not a BLAS product: ~30x faster on a busy machine for (M, 3) @ (3, 3)
    local = np.stack([d[0] * pose[0, j] + d[1] * pose[1, j] + d[2] * pose[2, j] for j in range(3)], axis=1)
    r = np.sqrt(local[:, 0] ** 2 + local[:, 1] ** 2 + local[:, 2] ** 2)
    el = np.arcsin(np.clip(local[:, 2] / np.maximum(r, 1e-12), -1.0, 1.0))
    keep = (r >= beams.min_range_m) & (r <= beams.max_range_m) & (el >= beams.edges[0]) & (el < beams.edges[-1])
    idx = np.flatnonzero(keep)
    local, r, el = local[idx], r[idx], el[idx]
    n_rows, cols = len(beams.edges) - 1, int(beams.cols)
    row = np.clip(np.searchsorted(beams.edges, el, side="right") - 1, 0, n_rows - 1)
    az = np.arctan2(local[:, 1], local[:, 0])
    col = np.floor((az + np.pi) / (2.0 * np.pi) * cols).astype(np.int64) % cols
    pixel = row * cols + col
    nearest = np.full(n_rows * cols, np.inf)
    np.minimum.at(nearest, pixel, r)
    depth = nearest.copy()
    step = 2.0 * np.pi / cols
    half = np.minimum(MAX_SPLAT_COLUMNS, np.floor(0.5 * point_size_m / np.maximum(r, 1e-6) / step)).astype(np.int64)
    wide = np.flatnonzero(half >= 1)
    for o in range(1, MAX_SPLAT_COLUMNS + 1):
        sel = wide[half[wide] >= o]
        for side in (-o, o):
            np.minimum.at(depth, row[sel] * cols + (col[sel] + side) % cols, r[sel])
    first = np.flatnonzero(r == nearest[pixel])
    first = first[np.unique(pixel[first], return_index=True)[1]]  # one point a pixel (ties: the first)
    visible = first[r[first] <= depth[pixel[first]] * (1.0 + RANGE_TOLERANCE) + RANGE_TOLERANCE_M]
    visible.sort()
    out = np.zeros((len(visible), 4), np.float32)
    out[:, :3] = local[visible]
    if wp.shape[1] > 3:
        out[:, 3] = wp[idx[visible], 3]
    return out
