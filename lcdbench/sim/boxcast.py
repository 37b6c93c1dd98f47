"""Analytic ray casting of the few boxes that move (dynamics.py), per frame, without a scene.

Each box only meets the rays of a small window of the beam pattern: the azimuth columns between
its corners and the beams between its lowest and highest elevation as seen from the sensor (with
a margin for tilt and beam jitter). The slab test runs on the rays of those windows only (a
compiled loop, kernels.box_hits), and every ray keeps its nearest hit.
"""

from __future__ import annotations

import numpy as np

from .world import box_corners

#: Margin of the ray window around a box (radians): the window is computed in the tilted sensor
#: frame with the jittered beams, so this only covers rounding and the tilt across a box face.
WINDOW_MARGIN_RAD = np.radians(0.15)


def _rotate_into(v: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """v @ rot without BLAS (a BLAS call leaves worker threads spinning that starve Embree's)."""
    return np.stack([sum(v[..., i] * rot[i, j] for i in range(v.shape[-1])) for j in range(v.shape[-1])], axis=-1)


def window_bounds(boxes: np.ndarray, pose: np.ndarray, elevations: np.ndarray, n_azimuth: int
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each box's window of rays that may meet it: first beam b0, beam count, first column a0
    (rays wrap around the columns), column count; and each box's horizontal distance from the
    sensor (0 inside its footprint). Rays are beam-major (beam * n_azimuth + column); column a
    looks at azimuth pi - 2 pi (a + 0.5) / n_azimuth; the elevations are monotonic (top to
    bottom)."""
    rot, o = pose[:3, :3], pose[:3, 3]
    corners = _rotate_into(box_corners(boxes) - o, rot)  # sensor frame, (k, 8, 3)
    az = np.arctan2(corners[..., 1], corners[..., 0])
    centre = _rotate_into(boxes[:, :2] - o[:2], rot[:2, :2])
    az_c = np.arctan2(centre[:, 1], centre[:, 0])
    rel = np.angle(np.exp(1j * (az - az_c[:, None])))
    lo, hi = rel.min(axis=1) - WINDOW_MARGIN_RAD, rel.max(axis=1) + WINDOW_MARGIN_RAD
    c, s = np.cos(boxes[:, 2]), np.sin(boxes[:, 2])
    dx, dy = o[0] - boxes[:, 0], o[1] - boxes[:, 1]
    u, v = np.abs(c * dx + s * dy) - boxes[:, 3], np.abs(-s * dx + c * dy) - boxes[:, 4]
    dmin = np.hypot(np.maximum(u, 0.0), np.maximum(v, 0.0))
    dmax = np.hypot(corners[..., 0], corners[..., 1]).max(axis=1)
    ztop, zbot = corners[..., 2].max(axis=1), corners[..., 2].min(axis=1)
    near = np.maximum(dmin, 1e-3)
    el_hi = np.arctan2(ztop, np.where(ztop > 0, near, dmax)) + WINDOW_MARGIN_RAD
    el_lo = np.arctan2(zbot, np.where(zbot < 0, near, dmax)) - WINDOW_MARGIN_RAD
    # Beams run from the top (index 0) down.
    neg = -np.asarray(elevations, np.float64)
    b0 = np.searchsorted(neg, -el_hi, side="left")
    b1 = np.searchsorted(neg, -el_lo, side="right")
    full = (dmin < 0.5) | (hi - lo > np.pi)
    scale = n_azimuth / (2 * np.pi)
    a0 = np.floor((np.pi - (az_c + hi)) * scale - 0.5).astype(np.int64)
    a1 = np.ceil((np.pi - (az_c + lo)) * scale - 0.5).astype(np.int64)
    a0 = np.where(full, 0, a0)
    ncol = np.where(full, n_azimuth, np.minimum(a1 - a0 + 1, n_azimuth))
    nbeam = np.maximum(b1 - b0, 0)
    return b0.astype(np.int64), nbeam.astype(np.int64), a0, np.maximum(ncol, 0).astype(np.int64), dmin


def cast_boxes(boxes: np.ndarray, pose: np.ndarray, dirs_world: np.ndarray, elevations: np.ndarray,
               n_azimuth: int, t_limit: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest hit of every ray on the boxes: distance (n,) (inf: none), |cos| of the incidence
    (n,) and the box's reflectance (n,), float32. dirs_world: unit ray directions (n, 3) in the
    world frame, from the pose's origin; t_limit (n,): rays are only tested against boxes that
    can be nearer than this (the static world's hit)."""
    f32 = np.float32
    n = len(dirs_world)
    t_best = np.full(n, np.inf, f32)
    cos_best = np.zeros(n, f32)
    refl_best = np.zeros(n, f32)
    if not len(boxes):
        return t_best, cos_best, refl_best
    from .kernels import box_hits

    b0, nbeam, a0, ncol, dmin = window_bounds(boxes, pose, elevations, n_azimuth)
    o = pose[:3, 3]
    c, s = np.cos(boxes[:, 2]), np.sin(boxes[:, 2])
    ox, oy = o[0] - boxes[:, 0], o[1] - boxes[:, 1]
    lox, loy = c * ox + s * oy, -s * ox + c * oy
    # Per box, in its own frame: the slabs' bounds relative to the origin and the turn.
    par = np.stack([-boxes[:, 3] - lox, boxes[:, 3] - lox, -boxes[:, 4] - loy, boxes[:, 4] - loy,
                    boxes[:, 5] - o[2], boxes[:, 6] - o[2], c, s], axis=1).astype(f32)
    limit = t_limit if t_limit is not None else t_best
    box_hits(b0, nbeam, a0, ncol, n_azimuth, dmin, par, boxes[:, 7].astype(f32), dirs_world, limit,
             t_limit is not None, t_best, cos_best, refl_best)
    return t_best, cos_best, refl_best
