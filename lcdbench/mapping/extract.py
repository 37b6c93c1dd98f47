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


def to_view_frame(keys: np.ndarray, res: float, x0, y0, heading, sensor_z) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres of integer cell keys (m, 3) in the viewpoint frame, as x, y, z float32 arrays;
    the viewpoint (x0, y0, heading) and sensor_z are scalars or per-key arrays (m,)."""
    k = np.asarray(keys)
    c = np.cos(heading).astype(np.float32) if np.ndim(heading) else np.float32(math.cos(heading))
    s = np.sin(heading).astype(np.float32) if np.ndim(heading) else np.float32(math.sin(heading))
    dx = ((k[:, 0] + 0.5) * res - x0).astype(np.float32)
    dy = ((k[:, 1] + 0.5) * res - y0).astype(np.float32)
    z = ((k[:, 2] + 0.5) * res - sensor_z).astype(np.float32)
    return c * dx + s * dy, c * dy - s * dx, z


def cut_view(keys: np.ndarray, res: float, radius: float, viewpoint: np.ndarray, sensor_z: float,
             spec: MapSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Top view (H, W) uint8, voxels (X, Y, Z) bool and the keys (k, 3) of the occupied cells
    within `radius` of the viewpoint, from the occupied cell keys (m, 3) of the local map."""
    x, y, z = to_view_frame(keys, res, float(viewpoint[0]), float(viewpoint[1]), float(viewpoint[2]), float(sensor_z))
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
    return top, vox.reshape(X, Y, Z), keys[near]
