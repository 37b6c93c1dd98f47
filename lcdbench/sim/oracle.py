"""An independent analytic ray caster (numpy only) for the simulator's tests.

It intersects rays with the world's exact primitives (oriented boxes by the slab method,
vertical cylinders by the quadratic and their caps, the ground plane) and shares no code with
the triangle-mesh caster in sensor.py, so agreement between the two checks both.
"""

from __future__ import annotations

import numpy as np

from .world import World


def _boxes(o: np.ndarray, d: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Nearest positive hit distance of each ray (m,) over boxes (k, 8); inf if none."""
    cx, cy, yaw, hx, hy, z0, z1 = (boxes[None, :, k] for k in range(7))
    c, s = np.cos(yaw), np.sin(yaw)
    ox, oy = o[0] - cx, o[1] - cy
    # Ray in each box's frame (rotated by -yaw about z).
    lox, loy = c * ox + s * oy, -s * ox + c * oy
    ldx = c * d[:, 0:1] + s * d[:, 1:2]
    ldy = -s * d[:, 0:1] + c * d[:, 1:2]
    ldz = np.broadcast_to(d[:, 2:3], ldx.shape)
    lo_ = [(-hx - lox, hx - lox, ldx), (-hy - loy, hy - loy, ldy), (z0 - o[2], z1 - o[2], ldz)]
    tmin = np.full(ldx.shape, -np.inf)
    tmax = np.full(ldx.shape, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for a, b, dd in lo_:
            ta, tb = a / dd, b / dd
            t1, t2 = np.minimum(ta, tb), np.maximum(ta, tb)
            par = dd == 0  # parallel to this slab: inside it or never
            inside = (a <= 0) & (b >= 0)
            t1 = np.where(par, np.where(inside, -np.inf, np.inf), t1)
            t2 = np.where(par, np.where(inside, np.inf, -np.inf), t2)
            tmin, tmax = np.maximum(tmin, t1), np.minimum(tmax, t2)
    hit = (tmax >= tmin) & (tmin > 0)
    return np.where(hit, tmin, np.inf).min(axis=1, initial=np.inf)


def _cylinders(o: np.ndarray, d: np.ndarray, cyl: np.ndarray) -> np.ndarray:
    """Nearest positive hit distance of each ray (m,) over vertical cylinders (k, 6); inf if none."""
    cx, cy, r, z0, z1 = (cyl[None, :, k] for k in range(5))
    dx, dy, dz = d[:, 0:1], d[:, 1:2], d[:, 2:3]
    ox, oy = o[0] - cx, o[1] - cy
    a = dx * dx + dy * dy
    b = 2 * (ox * dx + oy * dy)
    c = ox * ox + oy * oy - r * r
    disc = b * b - 4 * a * c
    best = np.full(a.shape, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
        z = o[2] + t * dz
        side = (disc >= 0) & (a > 0) & (t > 0) & (z >= z0) & (z <= z1)
        best = np.where(side, t, best)
        for zc in (z0, z1):
            tc = (zc - o[2]) / dz
            px, py = ox + tc * dx, oy + tc * dy
            cap = (tc > 0) & (px * px + py * py <= r * r)
            best = np.where(cap & (tc < best), tc, best)
    return best.min(axis=1, initial=np.inf)


def _ground(o: np.ndarray, d: np.ndarray, plane: np.ndarray) -> np.ndarray:
    gx, gy, c = plane
    den = d[:, 2] - gx * d[:, 0] - gy * d[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (gx * o[0] + gy * o[1] + c - o[2]) / den
    return np.where(t > 0, t, np.inf)


def cast(world: World, origin: np.ndarray, dirs: np.ndarray, max_range: float, min_range: float = 0.0,
         chunk: int = 1024) -> np.ndarray:
    """Exact hit distance of unit rays from one origin (m,); inf beyond [min_range, max_range]."""
    o = np.asarray(origin, dtype=np.float64)
    d = np.asarray(dirs, dtype=np.float64)
    boxes, cyl = world.boxes, world.cylinders
    # Only primitives that a ray of max_range can reach.
    if len(boxes):
        reach = np.hypot(boxes[:, 0] - o[0], boxes[:, 1] - o[1]) - np.hypot(boxes[:, 3], boxes[:, 4])
        boxes = boxes[reach <= max_range]
    if len(cyl):
        cyl = cyl[np.hypot(cyl[:, 0] - o[0], cyl[:, 1] - o[1]) - cyl[:, 2] <= max_range]
    out = np.empty(len(d))
    for k in range(0, len(d), chunk):
        dd = d[k:k + chunk]
        t = _ground(o, dd, world.plane)
        if len(boxes):
            t = np.minimum(t, _boxes(o, dd, boxes))
        if len(cyl):
            t = np.minimum(t, _cylinders(o, dd, cyl))
        out[k:k + chunk] = t
    out[(out > max_range) | (out < min_range)] = np.inf
    return out
