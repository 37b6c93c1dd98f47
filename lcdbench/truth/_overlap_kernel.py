"""Compiled range-image projection for the overlap rule (imported lazily: numba)."""

from __future__ import annotations

import math

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True)
def project(points: np.ndarray, R: np.ndarray, t: np.ndarray, fov_up: float, fov_down: float,
            max_range: float, img: np.ndarray, vert: np.ndarray) -> None:
    """Project points (m, >=3), moved by x' = R x + t, into the range image `img` (rows, cols;
    -1 where empty, filled in place): the nearest point of a pixel wins, and `vert` (rows, cols,
    3) keeps it. Points outside (0, max_range) are dropped; rows outside the field of view
    (radians, fov_up > fov_down) clamp to the edge rows, as OverlapNet's range_projection does."""
    rows, cols = img.shape
    fov = fov_up - fov_down
    for k in range(points.shape[0]):
        px, py, pz = points[k, 0], points[k, 1], points[k, 2]
        x = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0]
        y = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1]
        z = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2]
        d = math.sqrt(x * x + y * y + z * z)
        if not (d > 0.0 and d < max_range):
            continue
        u = int(math.floor(0.5 * (-math.atan2(y, x) / math.pi + 1.0) * cols))
        u = min(max(u, 0), cols - 1)
        v = int(math.floor((1.0 - (math.asin(z / d) - fov_down) / fov) * rows))
        v = min(max(v, 0), rows - 1)
        if img[v, u] < 0.0 or d < img[v, u]:
            img[v, u] = d
            vert[v, u, 0] = x
            vert[v, u, 1] = y
            vert[v, u, 2] = z
