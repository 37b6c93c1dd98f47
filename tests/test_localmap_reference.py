"""The mapper's compiled loops (lcdbench/mapping/kernels.py) give bit for bit the maps of the
vectorised numpy version they replaced, kept here as the reference."""

from __future__ import annotations

import numpy as np
import pytest

from lcdbench.mapping import LocalMapper
from lcdbench.mapping.localmap import _GOLDEN, _GOLDEN2


class NumpyMapper(LocalMapper):
    """LocalMapper with the numpy insertion of lcdbench before the numba loops."""

    def _insert(self, points: np.ndarray, pose: np.ndarray) -> None:
        pose = np.asarray(pose, np.float64)
        points = np.asarray(points, np.float32)
        t = pose[:3, 3]
        self._recentre(t)
        self.sensor = t.copy()
        self.scans += 1
        self._occupied = None
        inv = np.float32(1.0 / self.res)
        oc = ((t - self.origin * self.res) / self.res).astype(np.float32)
        rot = (pose[:3, :3] * inv).astype(np.float32)
        px, py, pz = np.ascontiguousarray(points[:, :3].T)
        rx, ry, rz = (rot[k, 0] * px + rot[k, 1] * py + rot[k, 2] * pz for k in range(3))
        r_max = np.float32(self.radius * 0.999 / self.res)
        rr2 = rx * rx + ry * ry
        far = rr2 > r_max * r_max
        if far.any():
            s = r_max / np.sqrt(rr2[far])
            rx[far] *= s
            ry[far] *= s
            rz[far] *= s
        rx += oc[0]
        ry += oc[1]
        rz += oc[2]
        nxy, nz = self.nxy, self.nz
        ok = (rz >= 0) & (rz < nz) & np.isfinite(rr2)
        flat = (rx.astype(np.int32) * nxy + ry.astype(np.int32)) * nz + rz.astype(np.int32)
        hit, ray = self._hit, self._ray
        hit[flat[ok & ~far]] = True
        g = self.grid.reshape(-1)
        if self.conf["free_space"]:
            ray[flat[ok]] = True
            ray_cells = np.flatnonzero(ray)
            ray[ray_cells] = False
            hit_cells = ray_cells[hit[ray_cells]]
            free_cells = self._numpy_free_cells(ray_cells, oc)
            g[free_cells] = np.maximum(g[free_cells] + self.l_miss, self.l_min)
        else:
            hit_cells = np.flatnonzero(hit)
        hit[hit_cells] = False
        g[hit_cells] = np.minimum(g[hit_cells] + self.l_hit, self.l_max)
        self._clear_outside_radius(oc)

    def _numpy_free_cells(self, ray_cells: np.ndarray, oc: np.ndarray) -> np.ndarray:
        nxy, nz = self.nxy, self.nz
        if ray_cells.size == 0:
            return ray_cells
        ix, rem = np.divmod(ray_cells, nxy * nz)
        iy, iz = np.divmod(rem, nz)
        half = np.float32(0.5)
        vx = ix.astype(np.float32) + (half - oc[0])
        vy = iy.astype(np.float32) + (half - oc[1])
        vz = iz.astype(np.float32) + (half - oc[2])
        length = np.sqrt(vx * vx + vy * vy + vz * vz)
        step = np.float32(self.conf["free_step_cells"])
        shift = (self.scans * _GOLDEN2) % 1.0
        u = np.modf(np.arange(ray_cells.size, dtype=np.float64) * _GOLDEN + shift)[0].astype(np.float32)
        s0 = np.float32(self.conf["free_thinning"]) * length * np.sqrt(u)
        count = np.floor((length - 1.0 - s0) / step - half).astype(np.int64) + 1
        np.maximum(count, 0, out=count)
        total = int(count.sum())
        if total == 0:
            return np.zeros(0, np.int64)
        ray_id = np.repeat(np.arange(ray_cells.size, dtype=np.int32), count)
        start = np.cumsum(count) - count
        f = (np.arange(total) - np.repeat(start, count)).astype(np.float32)
        f += half
        f *= step
        f += s0[ray_id]
        f /= length[ray_id]
        sx = (vx[ray_id] * f + oc[0]).astype(np.int32)
        sy = (vy[ray_id] * f + oc[1]).astype(np.int32)
        sz = (vz[ray_id] * f + oc[2]).astype(np.int32)
        free = self._free
        free[(sx * nxy + sy) * nz + sz] = True
        cells = np.flatnonzero(free)
        free[cells] = False
        return cells[~self._hit[cells]]

    def occupied_keys(self) -> np.ndarray:
        flat = np.flatnonzero(self.occupied_mask())
        ix, rem = np.divmod(flat, self.nxy * self.nz)
        iy, iz = np.divmod(rem, self.nz)
        return np.stack([ix, iy, iz], 1) + self.origin


def _scan(rng: np.random.Generator, n: int = 30_000) -> np.ndarray:
    """A street-like scan: ground, walls at 5-45 m (some beyond the 30 m radius), stray values."""
    az = rng.uniform(-np.pi, np.pi, n)
    el = np.deg2rad(rng.uniform(-24.8, 2.0, n))
    r = np.minimum((5 + 40 * rng.random(n)) / np.cos(el), np.where(el < -0.02, 1.73 / np.tan(-np.minimum(el, -0.02)), np.inf))
    p = np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el), rng.random(n)], 1)
    p[::211, :3] = np.nan
    p[7::307, 0] = np.inf
    p[11::401, 2] = 30.0  # above the vertical window
    return p.astype(np.float32)


@pytest.mark.parametrize("conf", [{}, {"free_space": False}, {"free_thinning": 0.0}, {"free_step_cells": 0.7, "resolution_m": 0.4}])
def test_maps_equal_the_numpy_version_bit_for_bit(conf: dict) -> None:
    rng = np.random.default_rng(0)
    ours, ref = LocalMapper(conf), NumpyMapper(conf)
    for k in range(8):
        th = 0.3 * k
        T = np.eye(4)
        T[:2, :2] = [[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]
        T[:3, 3] = [1.3 * k, -0.4 * k, 0.05 * k]
        pts = _scan(rng)
        if k == 5:
            pts = pts[:, :3][::2]  # a non-contiguous, 3-column array
        ours.insert(pts, T)
        ref.insert(pts, T)
        assert ours.grid.tobytes() == ref.grid.tobytes()
        np.testing.assert_array_equal(ours.occupied_keys(), ref.occupied_keys())
    assert len(ours.occupied_keys()) > 100
