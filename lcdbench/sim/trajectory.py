"""Vehicle trajectories: rounded, lane-offset paths through the road network driven at 3-12.5 m/s.

Every function here is cheap (no scan is simulated), so a simulated sequence knows all its poses
at once.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

from .config import RATE_HZ, CityConfig

PATH_STEP_M = 0.5


def densify(points: np.ndarray, step: float = PATH_STEP_M) -> np.ndarray:
    """Resample a polyline (m, 2) at about `step` metres, keeping its vertices."""
    points = np.asarray(points, dtype=np.float64)
    out = [points[:1]]
    for a, b in zip(points[:-1], points[1:]):
        k = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        out.append(a + (b - a) * (np.arange(1, k + 1)[:, None] / k))
    return np.concatenate(out)


def arclength(path: np.ndarray) -> np.ndarray:
    """Cumulative distance along a polyline (m,)."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])


def resample(path: np.ndarray, step: float = PATH_STEP_M) -> np.ndarray:
    """The polyline resampled at exactly `step` metres of arc length."""
    s = arclength(path)
    q = np.arange(0.0, s[-1], step)
    return np.stack([np.interp(q, s, path[:, 0]), np.interp(q, s, path[:, 1])], axis=1)


def headings(path: np.ndarray) -> np.ndarray:
    """Unwrapped tangent heading at each vertex of a polyline."""
    d = np.gradient(path, axis=0)
    return np.unwrap(np.arctan2(d[:, 1], d[:, 0]))


def ego_path(corners: np.ndarray, conf: CityConfig, rng: np.random.Generator) -> np.ndarray:
    """The path the car drives: street centre lines through `corners`, every corner rounded
    with its own radius in conf.turn_radius_m, kept `lane_offset_m` to the right with a slow
    lateral wander and occasional swerves (see lateral_offset). Every pass over a street draws
    its own, so revisits differ in lateral position and heading as real ones do."""
    path = resample(densify(corners))
    s = arclength(path)
    s_corner = arclength(np.asarray(corners, dtype=np.float64))
    r0, r1 = conf.turn_radius_m
    tight, wide = (np.stack([gaussian_filter1d(path[:, k], r / PATH_STEP_M * 0.8, mode="nearest") for k in (0, 1)], axis=1)
                   for r in (r0, r1))
    w = np.interp(s, s_corner, rng.uniform(0.0, 1.0, len(s_corner)))
    path = resample(tight * (1.0 - w)[:, None] + wide * w[:, None])
    h = headings(path)
    right = np.stack([np.sin(h), -np.cos(h)], axis=1)
    return path + right * lateral_offset(arclength(path), conf, rng)[:, None]


def lateral_offset(s: np.ndarray, conf: CityConfig, rng: np.random.Generator) -> np.ndarray:
    """Offset right of the centre line (m) along arc length s: lane_offset_m, a slow wander of
    about lane_wander_m, and swerves (about swerve_per_km a kilometre, swerve_m to either side,
    ramping over 8-15 m, held 15-60 m), as when passing a parked car or changing lanes."""
    out = conf.lane_offset_m + _smooth_noise(rng, s, (80.0, 300.0)) * conf.lane_wander_m
    n = int(rng.poisson(conf.swerve_per_km * s[-1] / 1000.0)) if len(s) else 0
    for a, amp, side, ramp, hold in zip(rng.uniform(0, s[-1], n), rng.uniform(*conf.swerve_m, n),
                                        rng.choice([-1.0, 1.0], n), rng.uniform(8.0, 15.0, n), rng.uniform(15.0, 60.0, n)):
        out += side * amp * 0.5 * (np.tanh((s - a) / ramp) - np.tanh((s - a - hold) / ramp))
    return out


def _smooth_noise(rng: np.random.Generator, s: np.ndarray, wavelengths: tuple[float, float], k: int = 3) -> np.ndarray:
    """A smooth random function of s in about [-1, 1] (sum of k sinusoids)."""
    out = np.zeros_like(s)
    for _ in range(k):
        lam = rng.uniform(*wavelengths)
        out += np.sin(2 * np.pi * s / lam + rng.uniform(0, 2 * np.pi))
    return out / k


def drive(path: np.ndarray, n_frames: int, conf: CityConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Positions (n, 2) and headings (n,) at RATE_HZ along `path` with a speed profile in
    conf.speed_mps: a smooth random cruise speed, slower in turns, bounded acceleration."""
    vmin, vmax = conf.speed_mps
    s = arclength(path)
    h = headings(path)
    kappa = np.abs(gaussian_filter1d(np.gradient(h, s), 2.0))
    cruise = vmin + 3.0 + (vmax - vmin - 3.5) * (0.5 + 0.5 * _smooth_noise(rng, s, (150.0, 500.0)))
    # Slow-downs (yielding, traffic ahead): about two a kilometre, to 3-5 m/s for 10-40 m.
    n = int(rng.poisson(2.0 * s[-1] / 1000.0))
    for a, ln, slow in zip(rng.uniform(0.0, s[-1], n), rng.uniform(10.0, 40.0, n), rng.uniform(vmin, vmin + 2.0, n)):
        sel = (s >= a) & (s <= a + ln)
        cruise[sel] = np.minimum(cruise[sel], slow)
    v = np.minimum(cruise, np.sqrt(3.0 / np.maximum(kappa, 1e-6)))
    v = np.clip(v, vmin, vmax)
    ds = np.diff(s)
    for i in range(1, len(v)):  # acceleration limit
        v[i] = min(v[i], np.sqrt(v[i - 1] ** 2 + 2 * 1.5 * ds[i - 1]))
    for i in range(len(v) - 2, -1, -1):  # braking limit
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * 2.0 * ds[i]))
    v = np.clip(v, vmin, vmax)
    t = np.concatenate([[0.0], np.cumsum(ds / (0.5 * (v[1:] + v[:-1])))])
    tk = np.arange(n_frames) / RATE_HZ
    if tk[-1] > t[-1]:
        raise ValueError(f"path of {s[-1]:.0f} m too short for {n_frames} frames")
    sk = np.interp(tk, t, s)
    xy = np.stack([np.interp(sk, s, path[:, 0]), np.interp(sk, s, path[:, 1])], axis=1)
    return xy, np.interp(sk, s, h)


def poses_on_plane(xy: np.ndarray, yaw: np.ndarray, plane: np.ndarray, height_m: float) -> np.ndarray:
    """Sensor-to-world poses (n, 4, 4) of a sensor `height_m` above the ground plane
    z = gx x + gy y + c (plane = (gx, gy, c)), level with the ground, at xy with heading yaw."""
    gx, gy, c = (float(v) for v in plane)
    nrm = np.array([-gx, -gy, 1.0])
    nrm /= np.linalg.norm(nrm)
    f = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=1)
    f = f - (f @ nrm)[:, None] * nrm
    f /= np.linalg.norm(f, axis=1, keepdims=True)
    left = np.cross(np.broadcast_to(nrm, f.shape), f)
    poses = np.zeros((len(xy), 4, 4))
    poses[:, :3, 0], poses[:, :3, 1], poses[:, :3, 2] = f, left, nrm
    poses[:, 0, 3], poses[:, 1, 3] = xy[:, 0], xy[:, 1]
    poses[:, 2, 3] = gx * xy[:, 0] + gy * xy[:, 1] + c + height_m / nrm[2]
    poses[:, 3, 3] = 1.0
    return poses


def fit_ground(poses: np.ndarray, height_m: float, max_slope: float) -> np.ndarray:
    """The plane (gx, gy, c) under a given trajectory: least squares through the points
    `height_m` below the sensor, its gradient clipped to `max_slope`."""
    p = poses[:, :3, 3]
    a = np.column_stack([p[:, 0], p[:, 1], np.ones(len(p))])
    z = p[:, 2] - height_m
    if len(p) >= 3 and np.ptp(p[:, 0]) + np.ptp(p[:, 1]) > 1.0:
        g = np.linalg.lstsq(a, z, rcond=None)[0]
    else:
        g = np.array([0.0, 0.0, float(np.mean(z))])
    slope = float(np.hypot(g[0], g[1]))
    if slope > max_slope:
        g[:2] *= max_slope / slope
        g[2] = float(np.mean(z - a[:, :2] @ g[:2]))
    return g


def body_motion(poses: np.ndarray, rng: np.random.Generator, amplitude_rad: float) -> np.ndarray:
    """The poses with a slow random roll and pitch of about `amplitude_rad` (suspension and
    road unevenness), positions unchanged."""
    t = np.arange(len(poses)) / RATE_HZ
    roll = _smooth_noise(rng, t, (1.0, 5.0)) * amplitude_rad
    pitch = _smooth_noise(rng, t, (1.0, 5.0)) * amplitude_rad
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    rx = np.zeros((len(t), 3, 3))
    rx[:, 0, 0], rx[:, 1, 1], rx[:, 1, 2], rx[:, 2, 1], rx[:, 2, 2] = 1, cr, -sr, sr, cr
    ry = np.zeros((len(t), 3, 3))
    ry[:, 1, 1], ry[:, 0, 0], ry[:, 0, 2], ry[:, 2, 0], ry[:, 2, 2] = 1, cp, sp, -sp, cp
    out = poses.copy()
    out[:, :3, :3] = poses[:, :3, :3] @ rx @ ry
    return out
