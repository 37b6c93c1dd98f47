"""Synthetic features of a long route for the streaming tests and benchmarks (not a simulation
of any sensor): a random walk on the ground plane at about 1 m a frame, in segments, some of
which revisit an earlier segment (positions within ~0.5 m, features = the earlier frames'
features plus noise); features of new places drift along the route (an AR(1) walk)."""

from __future__ import annotations

import numpy as np


def route(n: int, dim: int = 256, seed: int = 0, segment: int = 200, revisit_fraction: float = 0.3,
          feature_noise: float = 0.5, integer: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(features (n, dim) float32, poses (n, 4, 4)) of the route; `integer` rounds features to
    small integers (every squared distance then exact in float64, whatever the summation order)."""
    rng = np.random.default_rng(seed)
    xy, yaw = np.zeros((n, 2)), np.zeros(n)
    feats = np.zeros((n, dim))
    f = rng.standard_normal(dim)
    pos, heading = np.zeros(2), 0.0
    i = 0
    while i < n:
        L = min(segment, n - i)
        if i >= 3 * segment and rng.random() < revisit_fraction:
            j = int(rng.integers(0, i - 2 * segment))
            L = min(L, i - j)
            xy[i : i + L] = xy[j : j + L] + rng.normal(0, 0.5, (L, 2))
            yaw[i : i + L] = yaw[j : j + L]
            feats[i : i + L] = feats[j : j + L] + feature_noise * rng.standard_normal((L, dim))
            pos, heading = xy[i + L - 1].copy(), float(yaw[i + L - 1])
        else:
            turns = np.cumsum(rng.normal(0, 0.05, L)) + heading
            steps = rng.uniform(0.8, 1.2, L)[:, None] * np.stack([np.cos(turns), np.sin(turns)], axis=1)
            xy[i : i + L] = pos + np.cumsum(steps, axis=0)
            yaw[i : i + L] = turns
            eps = rng.standard_normal((L, dim))
            for k in range(L):
                f = 0.95 * f + 0.31 * eps[k]
                feats[i + k] = f
            pos, heading = xy[i + L - 1].copy(), float(turns[-1])
        i += L
    if integer:
        feats = np.round(4 * feats)
    poses = np.tile(np.eye(4), (n, 1, 1))
    c, s = np.cos(yaw), np.sin(yaw)
    poses[:, 0, 0], poses[:, 0, 1], poses[:, 1, 0], poses[:, 1, 1] = c, -s, s, c
    poses[:, :2, 3] = xy
    return feats.astype(np.float32), poses
