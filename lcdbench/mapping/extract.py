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
- scan (scan_to_view): the frame's own raw scan, every return with its intensity, in the
  viewpoint frame; not cut from the local map and not cached.

Frames: with the map frame `heading` (default) the viewpoint's heading turns the axes; with
`world` the axes stay the world's (heading 0), still centred on the viewpoint (lcdbench.mapping.build).
Rotation search cuts K headings of one viewpoint from one local map in one pass (cut_views).
"""

from __future__ import annotations

import math

import numpy as np

from ..maps import MapSpec


def cell_offsets(rel: np.ndarray, res: float, base: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres of cells relative to the viewpoint before the heading turn, as dx, dy, z float32.

    rel (m, 3): integer cell keys relative to an anchor cell; base: anchor * res - (x0, y0,
    sensor_z), (3,) or per cell (m, 3). Small relative keys keep every step exact or
    float32-rounded the same way each time.
    """
    base = np.asarray(base, np.float32)
    half, r = np.float32(0.5), np.float32(res)
    f = rel.astype(np.float32)
    dx = (f[:, 0] + half) * r + base[..., 0]
    dy = (f[:, 1] + half) * r + base[..., 1]
    z = (f[:, 2] + half) * r + base[..., 2]
    return dx, dy, z


def to_view_frame(rel: np.ndarray, res: float, base: np.ndarray, cos: np.ndarray | float,
                  sin: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres of cells in a viewpoint frame, as x, y, z float32 arrays (see cell_offsets);
    cos, sin: of the heading, scalars or per cell (m,)."""
    dx, dy, z = cell_offsets(rel, res, base)
    c, s = np.float32(cos) if np.ndim(cos) == 0 else cos, np.float32(sin) if np.ndim(sin) == 0 else sin
    return c * dx + s * dy, c * dy - s * dx, z


def view_base(anchor: np.ndarray, res: float, viewpoint: np.ndarray, sensor_z: np.ndarray | float) -> np.ndarray:
    """anchor * res - (x0, y0, sensor_z), per frame: anchors (..., 3), viewpoints (..., 3)."""
    vp = np.asarray(viewpoint, np.float64)
    sz = np.broadcast_to(np.asarray(sensor_z, np.float64), vp.shape[:-1])
    target = np.stack([vp[..., 0], vp[..., 1], sz], axis=-1)
    return (np.asarray(anchor, np.float64) * res - target).astype(np.float32)


#: Headings cut per vectorised step (bounds the (headings, cells) temporaries).
HEADING_CHUNK = 4


def cut_view(keys: np.ndarray, anchor: np.ndarray, res: float, radius: float, viewpoint: np.ndarray,
             sensor_z: float, spec: MapSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Top view (H, W) uint8, voxels (X, Y, Z) bool and the keys (k, 3) relative to `anchor`
    of the occupied cells within `radius` of the viewpoint, from the occupied cell keys (m, 3)
    of the local map; `anchor` is a cell key near the robot (its sensor cell)."""
    vp = np.asarray(viewpoint, np.float64)
    tops, voxs, near = cut_views(keys, anchor, res, radius, vp[:2], vp[2:3], sensor_z, spec, near_of=(0,))
    return tops[0], voxs[0], near[0]


def cut_views(keys: np.ndarray, anchor: np.ndarray, res: float, radius: float, xy: np.ndarray,
              headings: np.ndarray, sensor_z: float, spec: MapSpec,
              near_of: tuple[int, ...] = ()) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """cut_view at one position `xy` and K headings in one vectorised pass: top views (K, H, W),
    voxels (K, X, Y, Z) and, for each heading index in `near_of`, the relative keys of the cells
    within `radius` (each computed exactly as cut_view computes it for that heading alone)."""
    headings = np.asarray(headings, np.float64).reshape(-1)
    n_h = len(headings)
    rel = keys - np.asarray(anchor, np.int64)
    base = view_base(anchor, res, np.array([xy[0], xy[1], 0.0]), sensor_z)
    dx, dy, z = cell_offsets(rel, res, base)
    e = np.float32(spec.extent_xy_m)
    z0, z1 = (np.float32(v) for v in spec.z_range_m)
    X, Y, Z = spec.voxel_shape
    H, W = spec.top_view_shape
    levels = max(1, int(round(float(z1 - z0) / res)))
    # height indices do not depend on the heading
    fz = (z - z0) * np.float32(Z / (z1 - z0))
    okz = (fz >= 0) & (fz < Z)
    iz = fz.astype(np.int64)
    fl = (z - z0) * np.float32(levels / (z1 - z0))
    okl = (fl >= 0) & (fl < levels)
    il = fl.astype(np.int64)
    vox = np.zeros(n_h * X * Y * Z, bool)
    col = np.zeros(n_h * H * W * levels, bool)
    near: dict[int, np.ndarray] = {}
    r2 = np.float32(radius * radius)
    for h0 in range(0, n_h, HEADING_CHUNK):
        hs = range(h0, min(n_h, h0 + HEADING_CHUNK))
        c = np.array([math.cos(float(headings[h])) for h in hs], np.float32)[:, None]
        s = np.array([math.sin(float(headings[h])) for h in hs], np.float32)[:, None]
        x = c * dx + s * dy
        y = c * dy - s * dx
        for j, h in enumerate(hs):
            if h in near_of:
                near[h] = rel[x[j] * x[j] + y[j] * y[j] <= r2]
        row = np.arange(h0, h0 + len(hs), dtype=np.int64)[:, None]
        fx = (x + e) * np.float32(X / (2 * e))
        fy = (y + e) * np.float32(Y / (2 * e))
        ok = (fx >= 0) & (fx < X) & (fy >= 0) & (fy < Y) & okz
        flat = (fx.astype(np.int64) * Y + fy.astype(np.int64)) * Z + (iz + row * (X * Y * Z))
        vox[flat[ok]] = True
        fr = (e - x) * np.float32(H / (2 * e))
        fc = (e - y) * np.float32(W / (2 * e))
        ok = (fr >= 0) & (fr < H) & (fc >= 0) & (fc < W) & okl
        flat = (fr.astype(np.int64) * W + fc.astype(np.int64)) * levels + (il + row * (H * W * levels))
        col[flat[ok]] = True
    counts = col.reshape(n_h, H, W, levels).sum(axis=3, dtype=np.int32)
    tops = ((counts * 255 + levels // 2) // levels).astype(np.uint8)
    return tops, vox.reshape(n_h, X, Y, Z), [near[h] for h in near_of]


def scan_to_view(points: np.ndarray, pose: np.ndarray, viewpoint: np.ndarray, sensor_z: float) -> np.ndarray:
    """A raw scan (N, >=3) in the sensor frame of `pose` (4x4 sensor-to-world), expressed in the
    viewpoint frame of `viewpoint` (world x, y, heading) at height `sensor_z`: (N, 4) float32,
    x forward, y left, z up; column 3 keeps the intensity (0 when the scan has none)."""
    th = float(viewpoint[2])
    c, s = math.cos(th), math.sin(th)
    turn = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    pose = np.asarray(pose, np.float64)
    rot = turn @ pose[:3, :3]
    shift = turn @ (pose[:3, 3] - np.array([float(viewpoint[0]), float(viewpoint[1]), float(sensor_z)]))
    p = np.asarray(points)
    out = np.zeros((len(p), 4), np.float32)
    out[:, :3] = p[:, :3].astype(np.float64) @ rot.T + shift
    if p.shape[1] > 3:
        out[:, 3] = p[:, 3]
    return out
