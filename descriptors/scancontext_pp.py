"""Scan Context++ (Kim, Choi and Kim, T-RO 2021): polar and Cartesian contexts of the raw scan,
ring and sector keys, and the lateral augmentation of the reference contexts.

Written from the paper and the authors' MATLAB code (gisbi-kim/scancontext_tro, `tro2022/`):

- preprocessing: the scan with the LiDAR height (`lidar_height`, 1.9 m in that code) added to z,
  downsampled on a 0.5 m grid by averaging (MATLAB's `pcdownsample gridAverage`, its grid
  anchored at the cloud's minimum corner).
- polar context (`scancontext-pp`, PC): ring = floor(r / (max_range / rings)), points beyond
  `max_range` in the last ring (the code clamps them there); sector = ceil(azimuth / sector
  width) - 1 (azimuth in [0, 360) degrees, 0 in the first sector); a bin is the highest z of its
  points when it holds at least `min_points` (5) of them, else 0.
- Cartesian context (`scancontext-pp-cc`, CC): rows along x (driving direction), columns along
  y (lateral); bin index sign(v) * floor(|v| / unit) + floor(bins / 2), as the code does (so the
  central bin spans (-unit, unit)); points with x or y exactly 0 or outside the open range
  (-range, range) dropped; a bin is max(0, highest z). Defaults are the code's note: 5 m x 2 m
  bins over x in (-100, 100) m and y in (-40, 40) m, 40 x 40.
- distance: the code's `sc_dist`, one minus the mean cosine of the columns non-empty in both,
  minimised over every circular column shift (a turn for PC, a lateral move for CC), through
  ScanContext's kernels. The sector key (`sector_keys`, column means) gives the code's initial
  alignment (`alignUsingSectorKey`) for its faster restricted search (`sc_dist_fast`); every
  shift is searched here, so the sector key only reports the alignment, it never restricts it.
- ring key (`ring_keys`, row means, the code's `sc2invkey`): `ring_key_candidates` = k > 0
  keeps the full distance for the k ring-key nearest references only, as in `scancontext`.
- lateral augmentation (PC, `lateral_augment` metres, 2.0 in the code, 0 = off): each frame also
  carries the polar contexts of its cloud seen from sensors moved by -a and +a along y (the
  code's root-shifted copies, "east" and "west", in that order); a query's own context is
  compared with every copy of a reference and the least distance counts, so a query driven in
  another lane still meets its place. Features: [context, copy -a, copy +a], each row-major.

PC is invariant to turns about z by construction (`rotation_invariant`); CC is not.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from lcdbench.errors import LcdError
from lcdbench.maps import MapBatch

from .scancontext import ScanContext

#: MATLAB pcdownsample gridAverage step of the authors' code, metres.
GRID_STEP_M = 0.5


def grid_average(points: np.ndarray, step: float = GRID_STEP_M) -> np.ndarray:
    """Mean of the points of each `step` voxel, the grid anchored at the cloud's minimum corner
    (voxels in lexicographic order of their indices)."""
    p = np.asarray(points, np.float64)[:, :3]
    p = p[np.isfinite(p).all(1)]
    if len(p) == 0:
        return p
    key = np.floor((p - p.min(axis=0)) / step).astype(np.int64)
    span = key.max(axis=0) + 1
    flat = (key[:, 0] * span[1] + key[:, 1]) * span[2] + key[:, 2]  # lexicographic order of the indices
    _, inv, counts = np.unique(flat, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    out = np.zeros((len(counts), 3))
    for k in range(3):
        out[:, k] = np.bincount(inv, weights=p[:, k], minlength=len(counts))
    return out / counts[:, None]


class ScanContextPP(ScanContext):
    """Scan Context++, polar context (PC) with lateral augmentation of the references."""

    name: ClassVar[str] = "scancontext-pp"
    inputs: ClassVar[tuple[str, ...]] = ("scan",)
    rotation_invariant: ClassVar[bool] = True
    default_conf: ClassVar[dict[str, Any]] = {
        "num_rings": 20,
        "num_sectors": 60,
        "max_range": 80.0,
        "lidar_height": 1.9,
        "min_points": 5,
        "lateral_augment": 2.0,
        "ring_key_candidates": 0,
    }
    param_docs: ClassVar[dict[str, str]] = {
        "num_rings": "radial bins of max_range / num_rings metres; points beyond max_range fall in the last",
        "num_sectors": "azimuth bins over 360 degrees (the shift search steps by one)",
        "max_range": "radius of the rings (metres, horizontal)",
        "lidar_height": "added to z before binning (metres; the authors' code: 1.9)",
        "min_points": "a bin with fewer points (after the 0.5 m grid average) is empty (0)",
        "lateral_augment": "references also described from sensors moved by -a and +a metres along y (0 = off)",
        "ring_key_candidates": "0 = off; k > 0: only the k ring-key nearest references get the full distance",
    }

    @classmethod
    def inputs_for(cls, conf: dict[str, Any]) -> tuple[str, ...]:
        """The raw scan, always."""
        return ("scan",)

    def _init(self, conf: dict[str, Any]) -> None:
        for key in ("num_rings", "num_sectors", "min_points"):
            self._int_param(key)
        self._int_param("ring_key_candidates", 0)
        self._number_param("max_range", lambda v: v > 0)
        self._number_param("lidar_height")
        self._number_param("lateral_augment", lambda v: v >= 0)
        self.max_range = float(conf["max_range"])
        self.shape = (int(conf["num_rings"]), int(conf["num_sectors"]))
        a = float(conf["lateral_augment"])
        self.offsets = [(0.0, 0.0)] + ([(0.0, -a), (0.0, a)] if a > 0 else [])

    # ---- features -------------------------------------------------------------------------

    def polar_context(self, cloud: np.ndarray) -> np.ndarray:
        """The (rings, sectors) polar context of an already grid-averaged cloud with the height
        added (sensor frame)."""
        nr, ns = self.shape
        x, y, z = cloud[:, 0], cloud[:, 1], cloud[:, 2]
        ring = np.minimum(np.floor(np.hypot(x, y) / (self.max_range / nr)).astype(np.int64), nr - 1)
        theta = np.mod(np.degrees(np.arctan2(y, x)), 360.0)
        sector = np.clip(np.ceil(theta / (360.0 / ns)).astype(np.int64) - 1, 0, ns - 1)
        flat = ring * ns + sector
        count = np.bincount(flat, minlength=nr * ns)
        top = np.full(nr * ns, -np.inf)
        np.maximum.at(top, flat, z)
        return np.where(count >= int(self.conf["min_points"]), top, 0.0).reshape(nr, ns).astype(np.float32)

    def _frame(self, scan: np.ndarray) -> np.ndarray:
        cloud = grid_average(scan)
        cloud[:, 2] += float(self.conf["lidar_height"])
        parts = []
        for dx, dy in self.offsets:
            parts.append(self.polar_context(cloud - np.array([dx, dy, 0.0])).reshape(-1))
        return np.concatenate(parts)

    def _describe(self, maps: MapBatch) -> np.ndarray:
        off = np.asarray(maps.scan_offsets, np.int64)
        scan = np.asarray(maps.scan)
        return np.stack([self._frame(scan[off[i]:off[i + 1], :3]) for i in range(len(off) - 1)]).astype(np.float32)

    # ---- distance -------------------------------------------------------------------------

    def _copies(self, feats: np.ndarray) -> list[np.ndarray]:
        size = self.shape[0] * self.shape[1]
        if feats.shape[1] != size * len(self.offsets):
            raise LcdError(f"descriptor {self.name!r}: features have {feats.shape[1]} values, expected "
                           f"{len(self.offsets)} contexts of {self.shape[0]}x{self.shape[1]}")
        return [feats[:, k * size:(k + 1) * size] for k in range(len(self.offsets))]

    def sector_keys(self, feats: np.ndarray) -> np.ndarray:
        """Sector key (n, num_sectors) of each frame's own context: its column means."""
        return self._copies(np.asarray(feats))[0].reshape(len(feats), *self.shape).mean(axis=1)

    def ring_keys(self, feats: np.ndarray) -> np.ndarray:
        """Ring key (n, num_rings) of each frame's own context: its row means."""
        feats = np.asarray(feats)
        if feats.shape[1] == self.shape[0] * self.shape[1]:
            return super().ring_keys(feats)
        return super().ring_keys(self._copies(feats)[0])

    def align(self, query: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance and best column shift (see ScanContext.align) of each query's own context
        against each reference's own context (no augmentation)."""
        return super().align(self._copies(np.asarray(query))[0], self._copies(np.asarray(ref))[0])

    def _distance(self, query: np.ndarray, ref: np.ndarray) -> np.ndarray:
        q = self._copies(query)[0]
        best = None
        for r in self._copies(ref):
            d = super()._distance(q, r)
            best = d if best is None else np.minimum(best, d)
        return best


class ScanContextPPCart(ScanContextPP):
    """Scan Context++, Cartesian context (CC): lateral moves are column shifts."""

    name: ClassVar[str] = "scancontext-pp-cc"
    rotation_invariant: ClassVar[bool] = False
    default_conf: ClassVar[dict[str, Any]] = {
        "num_x": 40,
        "num_y": 40,
        "x_range": 100.0,
        "y_range": 40.0,
        "lidar_height": 1.9,
        "ring_key_candidates": 0,
    }
    param_docs: ClassVar[dict[str, str]] = {
        "num_x": "bins along x (driving direction), rows, over (-x_range, x_range)",
        "num_y": "bins along y (lateral), columns, over (-y_range, y_range); the shift search steps by one",
        "x_range": "half extent along x (metres)",
        "y_range": "half extent along y (metres)",
        "lidar_height": "added to z before binning (metres; the authors' code: 1.9)",
        "ring_key_candidates": "0 = off; k > 0: only the k row-key nearest references get the full distance",
    }

    def _init(self, conf: dict[str, Any]) -> None:
        for key in ("num_x", "num_y"):
            self._int_param(key)
        self._int_param("ring_key_candidates", 0)
        for key in ("x_range", "y_range"):
            self._number_param(key, lambda v: v > 0)
        self._number_param("lidar_height")
        self.shape = (int(conf["num_x"]), int(conf["num_y"]))
        self.max_range = float(conf["x_range"])
        self.offsets = [(0.0, 0.0)]

    def cart_context(self, cloud: np.ndarray) -> np.ndarray:
        """The (num_x, num_y) Cartesian context of an already grid-averaged cloud with the
        height added (sensor frame)."""
        nx, ny = self.shape
        xr, yr = float(self.conf["x_range"]), float(self.conf["y_range"])
        x, y, z = cloud[:, 0], cloud[:, 1], cloud[:, 2]
        keep = (x != 0) & (y != 0) & (-xr < x) & (x < xr) & (-yr < y) & (y < yr)
        x, y, z = x[keep], y[keep], z[keep]
        xi = (np.sign(x) * np.floor(np.abs(x) / (2 * xr / nx))).astype(np.int64) + nx // 2
        yi = (np.sign(y) * np.floor(np.abs(y) / (2 * yr / ny))).astype(np.int64) + ny // 2
        ok = (xi >= 0) & (xi < nx) & (yi >= 0) & (yi < ny)
        img = np.zeros(nx * ny)
        np.maximum.at(img, xi[ok] * ny + yi[ok], z[ok])
        return img.reshape(nx, ny).astype(np.float32)

    def _frame(self, scan: np.ndarray) -> np.ndarray:
        cloud = grid_average(scan)
        cloud[:, 2] += float(self.conf["lidar_height"])
        return self.cart_context(cloud).reshape(-1)
