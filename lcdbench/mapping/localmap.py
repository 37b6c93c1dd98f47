"""LocalMapper: an OctoMap-like log-odds occupancy map of accumulated scans around the robot.

The map is a dense 3-D array of log-odds in the world frame (z up), kept in a window that moves
with the robot: (2R + 1)^2 columns of `resolution_m` cells horizontally, R = ceil(radius / res) + 1,
and `z_window_m` around the sensor vertically. When the robot crosses a cell boundary the window is
shifted (cells leaving it are dropped); after every scan, columns whose centre lies farther than
`radius_m` from the robot on the ground plane are cleared. Each scan is inserted once:

- hits: the scan is reduced to its unique cells (a scatter into a boolean array of the window),
  each hit cell gets +log(p_hit / (1 - p_hit)) once per scan, as in OctoMap's insertPointCloud;
- misses (coarse free space): rays from the sensor to the centre of each unique end cell are
  sampled every `free_step_cells` cells up to one cell before the end point; each sampled cell
  that is not hit in this scan gets log(p_miss / (1 - p_miss)) once. Near the sensor, where the
  rays crowd together, they are thinned: ray i starts at free_thinning * L_i * sqrt(u_i) (u_i
  a golden-ratio sequence shifted every scan), so at distance t about (t / (0.75 L))^2 of the
  rays are sampled, about as many as the cells they cross there; free_thinning = 0 samples every ray
  from the sensor. Points beyond the radius only clear space along their ray up to the radius;
  points outside the vertical window are ignored.

Log-odds are clamped to [logit(clamp_min), logit(clamp_max)]. A cell is occupied when it has
been observed (log-odds != 0; unobserved cells hold exactly 0) and its log-odds are >=
logit(occupancy_threshold), OctoMap's isNodeOccupied.

The loops over points, free-space samples and occupied cells are compiled (`kernels.py`, numba)
and compute numpy's float32 operations in numpy's order: the maps are those of the vectorised
version bit for bit (tests/test_localmap_reference.py keeps it).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..errors import ConfigError

#: Every mapper parameter and its one default (OctoMap's for the probabilities).
DEFAULT_CONF: dict[str, Any] = {
    "resolution_m": 0.5,
    "radius_m": 30.0,
    "z_window_m": (-8.0, 12.0),
    "prob_hit": 0.7,
    "prob_miss": 0.4,
    "clamp_min": 0.12,
    "clamp_max": 0.97,
    "occupancy_threshold": 0.5,
    "free_space": True,
    "free_step_cells": 1.0,
    "free_thinning": 0.75,
}

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
_GOLDEN2 = math.sqrt(2.0) - 1.0


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


def resolve_conf(conf: dict[str, Any] | None) -> dict[str, Any]:
    """The mapper conf with defaults filled in and values checked (ConfigError when bad)."""
    conf = dict(conf or {})
    unknown = set(conf) - set(DEFAULT_CONF)
    if unknown:
        raise ConfigError(f"mapper: unknown parameter(s) {sorted(unknown)}; known: {sorted(DEFAULT_CONF)}")
    out = {**DEFAULT_CONF, **conf}
    try:
        out["z_window_m"] = (float(out["z_window_m"][0]), float(out["z_window_m"][1]))
        for key in ("resolution_m", "radius_m", "prob_hit", "prob_miss", "clamp_min", "clamp_max",
                    "occupancy_threshold", "free_step_cells", "free_thinning"):
            out[key] = float(out[key])
    except (TypeError, ValueError, IndexError):
        raise ConfigError(f"mapper: bad parameter value in {conf}") from None
    out["free_space"] = bool(out["free_space"])
    if not (out["resolution_m"] > 0 and out["radius_m"] > out["resolution_m"] and out["free_step_cells"] > 0):
        raise ConfigError("mapper: need resolution_m > 0, radius_m > resolution_m and free_step_cells > 0")
    if not 0 <= out["free_thinning"] < 1:
        raise ConfigError("mapper: free_thinning must lie in [0, 1)")
    if not out["z_window_m"][0] < 0 < out["z_window_m"][1]:
        raise ConfigError(f"mapper: z_window_m must contain the sensor (lo < 0 < hi), got {out['z_window_m']}")
    if not 0 < out["clamp_min"] < out["prob_miss"] < 0.5 < out["prob_hit"] < out["clamp_max"] < 1:
        raise ConfigError("mapper: need 0 < clamp_min < prob_miss < 0.5 < prob_hit < clamp_max < 1")
    if not out["clamp_min"] < out["occupancy_threshold"] < out["clamp_max"]:
        raise ConfigError("mapper: occupancy_threshold must lie between clamp_min and clamp_max")
    return out


class LocalMapper:
    """Incremental log-odds occupancy map within `radius_m` of the robot (see the module doc)."""

    def __init__(self, conf: dict[str, Any] | None = None) -> None:
        self.conf = resolve_conf(conf)
        c = self.conf
        self.res = c["resolution_m"]
        self.radius = c["radius_m"]
        self.half = int(math.ceil(self.radius / self.res)) + 1
        self.nxy = 2 * self.half + 1
        z0, z1 = c["z_window_m"]
        self.nz_below = int(math.ceil(-z0 / self.res))
        self.nz = self.nz_below + int(math.ceil(z1 / self.res))
        self.l_hit = np.float32(_logit(c["prob_hit"]))
        self.l_miss = np.float32(_logit(c["prob_miss"]))
        self.l_min = np.float32(_logit(c["clamp_min"]))
        self.l_max = np.float32(_logit(c["clamp_max"]))
        self.l_occ = np.float32(_logit(c["occupancy_threshold"]))
        shape = (self.nxy, self.nxy, self.nz)
        self.grid = np.zeros(shape, np.float32)
        self._hit = np.zeros(self.grid.size, bool)
        self._ray = np.zeros(self.grid.size, bool)
        self._free = np.zeros(self.grid.size, bool)
        #: Global cell key of window cell [0, 0, 0]; None before the first scan.
        self.origin: np.ndarray | None = None
        self.sensor = np.zeros(3)
        #: Scans inserted so far.
        self.scans = 0
        self._occupied: np.ndarray | None = None
        self._col_centres = np.arange(self.nxy, dtype=np.float32) + np.float32(0.5)

    # -- window ---------------------------------------------------------------------------------
    def _window_origin(self, t: np.ndarray) -> np.ndarray:
        cell = np.floor(t / self.res).astype(np.int64)
        return np.array([cell[0] - self.half, cell[1] - self.half, cell[2] - self.nz_below], np.int64)

    def _recentre(self, t: np.ndarray) -> None:
        new = self._window_origin(t)
        if self.origin is None:
            self.origin = new
            return
        d = new - self.origin
        self.origin = new
        if not d.any():
            return
        shape = self.grid.shape
        if (np.abs(d) >= shape).any():
            self.grid[...] = 0
            return
        src, dst = [], []
        for di, n in zip(d.tolist(), shape):
            if di >= 0:
                src.append(slice(di, n))
                dst.append(slice(0, n - di))
            else:
                src.append(slice(0, n + di))
                dst.append(slice(-di, n))
        out = np.zeros_like(self.grid)
        out[tuple(dst)] = self.grid[tuple(src)]
        self.grid = out

    # -- insertion ------------------------------------------------------------------------------
    def insert(self, points: np.ndarray, pose: np.ndarray) -> None:
        """Insert one scan: points (N, >=3) in the sensor frame, pose 4x4 sensor-to-world
        (non-finite points are ignored)."""
        with np.errstate(invalid="ignore"):
            self._insert(points, pose)

    def _insert(self, points: np.ndarray, pose: np.ndarray) -> None:
        from .kernels import mark_points

        pose = np.asarray(pose, np.float64)
        points = np.asarray(points, np.float32)
        if points.ndim != 2 or points.shape[1] < 3:
            raise ConfigError(f"mapper: points must be (N, >=3), got {points.shape}")
        t = pose[:3, 3]
        self._recentre(t)
        self.sensor = t.copy()
        self.scans += 1
        self._occupied = None
        inv = np.float32(1.0 / self.res)
        oc = ((t - self.origin * self.res) / self.res).astype(np.float32)  # sensor, window cells
        rot = (pose[:3, :3] * inv).astype(np.float32)
        r_max = np.float32(self.radius * 0.999 / self.res)
        hit, ray = self._hit, self._ray
        mark_points(points, rot, oc, r_max, self.nxy, self.nz, hit, ray, self.conf["free_space"])
        g = self.grid.reshape(-1)
        if self.conf["free_space"]:
            ray_cells = np.flatnonzero(ray)  # the unique end cells, hits among them
            ray[ray_cells] = False
            hit_cells = ray_cells[hit[ray_cells]]
            free_cells = self._free_cells(ray_cells, oc)
            g[free_cells] = np.maximum(g[free_cells] + self.l_miss, self.l_min)
        else:
            hit_cells = np.flatnonzero(hit)
        hit[hit_cells] = False
        g[hit_cells] = np.minimum(g[hit_cells] + self.l_hit, self.l_max)
        self._clear_outside_radius(oc)

    def _free_cells(self, ray_cells: np.ndarray, oc: np.ndarray) -> np.ndarray:
        """Unique window cells sampled along the rays from the sensor `oc` (in cells) to the
        centres of `ray_cells`, less this scan's hits (self._hit must hold them)."""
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
        # Ray i is sampled at s_i + (j + 1/2) * step, j >= 0, up to one cell before its end.
        # Near the sensor the rays crowd together, so they start at s_i = thinning * L_i * sqrt(u_i)
        # (u_i a golden-ratio sequence in [0, 1)): at distance t a fraction (t / (thinning * L))^2
        # of the rays is sampled, about as many as the cells they cross there.
        # (shifted every scan so that a robot standing still samples other stretches each time)
        shift = (self.scans * _GOLDEN2) % 1.0
        u = np.modf(np.arange(ray_cells.size, dtype=np.float64) * _GOLDEN + shift)[0].astype(np.float32)
        s0 = np.float32(self.conf["free_thinning"]) * length * np.sqrt(u)
        count = np.floor((length - 1.0 - s0) / step - half).astype(np.int64) + 1
        np.maximum(count, 0, out=count)
        if not count.any():
            return np.zeros(0, np.int64)
        from .kernels import mark_samples

        # the segment from the sensor to a cell centre stays inside the window: no bounds check
        free = self._free
        mark_samples(vx, vy, vz, s0, length, count, oc, step, nxy, nz, free)
        cells = np.flatnonzero(free)
        free[cells] = False
        return cells[~self._hit[cells]]

    def _clear_outside_radius(self, oc: np.ndarray) -> None:
        cc = self._col_centres
        d2 = (cc - oc[0])[:, None] ** 2 + (cc - oc[1])[None, :] ** 2
        r = self.radius / self.res
        self.grid[d2 > r * r] = 0

    # -- queries --------------------------------------------------------------------------------
    def occupied_mask(self) -> np.ndarray:
        """Boolean window array (nxy, nxy, nz) of occupied cells."""
        g = self.grid
        return (g >= self.l_occ) & (g != 0)

    def occupied_keys(self) -> np.ndarray:
        """Global integer cell keys (m, 3) int64 of the occupied cells (cell centre = (key + 0.5) * res)."""
        if self._occupied is None:
            if self.origin is None:
                self._occupied = np.zeros((0, 3), np.int64)
            else:
                from .kernels import occupied_cells

                flat = occupied_cells(self.grid.reshape(-1), self.l_occ)
                ix, rem = np.divmod(flat, self.nxy * self.nz)
                iy, iz = np.divmod(rem, self.nz)
                self._occupied = np.stack([ix, iy, iz], 1) + self.origin
        return self._occupied

    def log_odds_at(self, xyz: np.ndarray) -> np.ndarray:
        """Log-odds at world points (k, 3); 0 (unknown) outside the window."""
        xyz = np.atleast_2d(np.asarray(xyz, np.float64))
        out = np.zeros(len(xyz), np.float32)
        if self.origin is None:
            return out
        c = np.floor(xyz / self.res).astype(np.int64) - self.origin
        ok = ((c >= 0) & (c < self.grid.shape)).all(1)
        out[ok] = self.grid[c[ok, 0], c[ok, 1], c[ok, 2]]
        return out
