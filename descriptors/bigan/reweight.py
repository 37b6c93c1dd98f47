"""Algorithm 1's sample reweighting: unfamiliarity U = ((D3D + D2D) / 2)^-1, W = softmax(U).

numpy only (no torch), so it is cheap to test and to reason about.
"""

from __future__ import annotations

import numpy as np

#: D is clamped to at least this before inverting, so U stays finite when D reaches 0.
D_FLOOR = 1e-12


def unfamiliarity(d3d: np.ndarray, d2d: np.ndarray) -> np.ndarray:
    """U_i = 2 / (D3D_i + D2D_i), float64, finite for D in [0, 1] (D clamped to D_FLOOR)."""
    d3 = np.clip(np.asarray(d3d, dtype=np.float64), D_FLOOR, 1.0)
    d2 = np.clip(np.asarray(d2d, dtype=np.float64), D_FLOOR, 1.0)
    return 2.0 / (d3 + d2)


def softmax_weights(u: np.ndarray) -> np.ndarray:
    """W = exp(U) / sum exp(U), computed stably (the maximum is subtracted first)."""
    u = np.asarray(u, dtype=np.float64)
    e = np.exp(u - u.max())
    return e / e.sum()


def sample_weights(d3d: np.ndarray, d2d: np.ndarray) -> np.ndarray:
    """Algorithm 1's end-of-epoch weights from per-sample discriminator outputs."""
    return softmax_weights(unfamiliarity(d3d, d2d))


def effective_sample_size(w: np.ndarray) -> float:
    """1 / sum W^2: N for uniform weights, 1 when one sample holds all the weight."""
    w = np.asarray(w, dtype=np.float64)
    return float(1.0 / np.square(w).sum())
