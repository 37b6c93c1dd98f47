"""The mapper's per-point and per-sample loops, compiled with numba (imported lazily by the mapper).

Each loop does numpy's float32 operations of the vectorised version in the same order (no fused
multiply-add, no reassociation), so the cells, and the maps, are bit for bit the same; without
the arrays of one entry per point or per sample, and in one pass.

- `mark_points`: a scan's points in window cells (rotation, clipping to the radius, sensor
  offset), their end cells flagged (hits only within the radius);
- `mark_samples`: the free-space samples along the rays, sample j of ray r at
  (j + 1/2) * step + s0[r] along it, as a fraction f of its length, cell = trunc(sensor + v[r] f);
- `occupied_cells`: flat indices of the observed cells with log-odds >= the threshold.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _mark_points(pts, rot, oc, r_max, nxy, nz, hit, ray, free_space):  # pragma: no cover - compiled
    r2max = r_max * r_max
    ox, oy, oz = oc[0], oc[1], oc[2]
    for i in range(pts.shape[0]):
        px, py, pz = pts[i, 0], pts[i, 1], pts[i, 2]
        rx = rot[0, 0] * px + rot[0, 1] * py + rot[0, 2] * pz
        ry = rot[1, 0] * px + rot[1, 1] * py + rot[1, 2] * pz
        rz = rot[2, 0] * px + rot[2, 1] * py + rot[2, 2] * pz
        rr2 = rx * rx + ry * ry
        far = rr2 > r2max
        if far:
            s = r_max / np.sqrt(rr2)
            rx *= s
            ry *= s
            rz *= s
        rx += ox
        ry += oy
        rz += oz
        if not (rz >= 0 and rz < nz and np.isfinite(rr2)):  # a stray NaN must not become a cell
            continue
        # x and y lie inside the window (within the radius), all >= 0: truncation is floor
        flat = (np.int32(rx) * nxy + np.int32(ry)) * nz + np.int32(rz)
        if not far:
            hit[flat] = True
        if free_space:
            ray[flat] = True


def mark_points(points: np.ndarray, rot: np.ndarray, oc: np.ndarray, r_max: np.float32, nxy: int, nz: int,
                hit: np.ndarray, ray: np.ndarray, free_space: bool) -> None:
    """Flag the end cells of points (N, >=3) float32, sensor frame: `rot` (3, 3) float32 turns
    them into window cells around the sensor `oc` (window cells); points farther than r_max
    cells on the ground plane are pulled back onto that circle (rays only, no hit)."""
    _mark_points(points, rot, oc, np.float32(r_max), np.int32(nxy), np.int32(nz), hit, ray, bool(free_space))


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _mark_samples(vx, vy, vz, s0, length, count, oc, step, nxy, nz, free):  # pragma: no cover - compiled
    half = np.float32(0.5)
    ox, oy, oz = oc[0], oc[1], oc[2]
    for r in range(len(count)):
        sr, lr = s0[r], length[r]
        ax, ay, az = vx[r], vy[r], vz[r]
        for j in range(count[r]):
            f = np.float32(j)
            f += half
            f *= step
            f += sr
            f /= lr
            sx = np.int32(ax * f + ox)
            sy = np.int32(ay * f + oy)
            sz = np.int32(az * f + oz)
            free[(sx * nxy + sy) * nz + sz] = True


def mark_samples(vx: np.ndarray, vy: np.ndarray, vz: np.ndarray, s0: np.ndarray, length: np.ndarray,
                 count: np.ndarray, oc: np.ndarray, step: np.float32, nxy: int, nz: int, free: np.ndarray) -> None:
    """Set free[cell] for the first count[r] samples of every ray r (float32 ray vectors v, start
    offsets s0 and lengths in cells, sensor oc in window cells; free: the flat window flags)."""
    _mark_samples(vx, vy, vz, s0, length, count, oc, np.float32(step), np.int32(nxy), np.int32(nz), free)


@nb.njit(cache=True, nogil=True)
def _occupied(g, l_occ, out):  # pragma: no cover - compiled
    n = 0
    for i in range(g.shape[0]):
        v = g[i]
        if v >= l_occ and v != 0:
            out[n] = i
            n += 1
    return n


def occupied_cells(grid_flat: np.ndarray, l_occ: np.float32) -> np.ndarray:
    """Flat indices (ascending, int64) of the cells with log-odds >= l_occ that were observed (!= 0)."""
    out = np.empty(grid_flat.shape[0], np.int64)
    return out[: _occupied(grid_flat, np.float32(l_occ), out)].copy()
