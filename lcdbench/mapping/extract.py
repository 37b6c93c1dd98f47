"""Viewpoint extraction: robot-centric, heading-aligned maps cut from the local map.

A viewpoint is (x, y, heading) in the world; z is the sensor height of the frame's true pose.
The viewpoint frame has x forward, y left, z up, origin at the sensor. From the occupied cells of
the local map (their centres) this module makes, per viewpoint:

- voxels (X, Y, Z) bool, MapSpec.voxel_shape over [-E, E) x [-E, E) x [z_lo, z_hi) with
  E = extent_xy_m: voxels[i, j, k] covers x in [-E + i dx, -E + (i + 1) dx) (i = 0 behind the
  robot), y likewise (j = 0 on its right), z from z_lo up. An output voxel is occupied when any
  occupied map cell's centre falls in it: the grid is max-pooled, as OctoMap's inner nodes
  hold the maximum occupancy of their children.
- top_view (H, W) uint8, an image with forward up: row 0 is x = +E (ahead), column 0 is
  y = +E (left). Projection: the fraction of the column's height levels that are occupied,
  scaled to 0..255 (255 = the whole z range filled). The levels are [z_lo, z_hi) cut at the map
  resolution (16 levels for -3..5 m at 0.5 m); a level counts when any occupied cell in the
  pixel's footprint lies in it. Why: unlike a binary or max-height image it keeps the vertical
  structure (walls, poles and trunks bright, cars mid-grey, bare ground faint) while a pixel
  larger than a map cell (0.94 m against 0.5 m) is not diluted by the empty cells beside a thin
  wall, and it does not depend on where the ground lies within the z range the way a height
  image would.
- points: the occupied cells' centres within the mapper radius of the viewpoint, in the
  viewpoint frame, float32 (m, 3), all heights of the map's vertical window.
"""

from __future__ import annotations

import math

import numpy as np

from ..maps import MapSpec


def to_view_frame(rel: np.ndarray, res: float, base: np.ndarray, cos: np.ndarray | float,
                  sin: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres of cells in a viewpoint frame, as x, y, z float32 arrays.

    rel (m, 3): integer cell keys relative to an anchor cell; base: anchor * res - (x0, y0,
    sensor_z), (3,) or per cell (m, 3); cos, sin: of the heading, scalars or per cell (m,).
    Small relative keys keep every step exact or float32-rounded the same way each time.
    """
    base = np.asarray(base, np.float32)
    half, r = np.float32(0.5), np.float32(res)
    f = rel.astype(np.float32)
    dx = (f[:, 0] + half) * r + base[..., 0]
    dy = (f[:, 1] + half) * r + base[..., 1]
    z = (f[:, 2] + half) * r + base[..., 2]
    c, s = np.float32(cos) if np.ndim(cos) == 0 else cos, np.float32(sin) if np.ndim(sin) == 0 else sin
    return c * dx + s * dy, c * dy - s * dx, z


def view_base(anchor: np.ndarray, res: float, viewpoint: np.ndarray, sensor_z: np.ndarray | float) -> np.ndarray:
    """anchor * res - (x0, y0, sensor_z), per frame: anchors (..., 3), viewpoints (..., 3)."""
    vp = np.asarray(viewpoint, np.float64)
    sz = np.broadcast_to(np.asarray(sensor_z, np.float64), vp.shape[:-1])
    target = np.stack([vp[..., 0], vp[..., 1], sz], axis=-1)
    return (np.asarray(anchor, np.float64) * res - target).astype(np.float32)


def cut_view(keys: np.ndarray, anchor: np.ndarray, res: float, radius: float, viewpoint: np.ndarray,
             sensor_z: float, spec: MapSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Top view (H, W) uint8, voxels (X, Y, Z) bool and the keys (k, 3) relative to `anchor`
    of the occupied cells within `radius` of the viewpoint, from the occupied cell keys (m, 3)
    of the local map; `anchor` is a cell key near the robot (its sensor cell)."""
    rel = keys - np.asarray(anchor, np.int64)
    th = float(viewpoint[2])
    x, y, z = to_view_frame(rel, res, view_base(anchor, res, viewpoint, sensor_z), math.cos(th), math.sin(th))
    e = np.float32(spec.extent_xy_m)
    z0, z1 = (np.float32(v) for v in spec.z_range_m)
    near = x * x + y * y <= np.float32(radius * radius)

    X, Y, Z = spec.voxel_shape
    fx = (x + e) * np.float32(X / (2 * e))
    fy = (y + e) * np.float32(Y / (2 * e))
    fz = (z - z0) * np.float32(Z / (z1 - z0))
    ok = (fx >= 0) & (fx < X) & (fy >= 0) & (fy < Y) & (fz >= 0) & (fz < Z)
    vox = np.zeros(X * Y * Z, bool)
    vox[(fx[ok].astype(np.int64) * Y + fy[ok].astype(np.int64)) * Z + fz[ok].astype(np.int64)] = True

    H, W = spec.top_view_shape
    levels = max(1, int(round(float(z1 - z0) / res)))
    fr = (e - x) * np.float32(H / (2 * e))
    fc = (e - y) * np.float32(W / (2 * e))
    fl = (z - z0) * np.float32(levels / (z1 - z0))
    ok = (fr >= 0) & (fr < H) & (fc >= 0) & (fc < W) & (fl >= 0) & (fl < levels)
    col = np.zeros(H * W * levels, bool)
    col[(fr[ok].astype(np.int64) * W + fc[ok].astype(np.int64)) * levels + fl[ok].astype(np.int64)] = True
    counts = col.reshape(H, W, levels).sum(axis=2, dtype=np.int32)
    top = ((counts * 255 + levels // 2) // levels).astype(np.uint8)
    return top, vox.reshape(X, Y, Z), rel[near]
