"""Algorithm 1's sample reweighting: unfamiliarity U = ((D3D + D2D) / 2)^-1, W = softmax(U).

As written, W is degenerate: U = 2 / (D3D + D2D) is unbounded as D -> 0, so one map with a
small D takes almost all of the softmax (the first bundled `mix` run had an effective sample
size of 1-4 of 10 200 maps for nine epochs). `guarded_weights` is the stated remedy used by
default:

1. D is clamped to a floor `d_floor` (default DEFAULT_D_FLOOR = 0.05, so U <= 1 / d_floor = 20);
2. U is divided by a temperature `temperature` (default 1) before the softmax;
3. if the effective sample size ESS = 1 / sum W^2 is still below `ess_min * N` (default 1/4),
   the temperature is raised (bisection on its logarithm; ESS grows monotonically with it) to
   the smallest value that gives ESS >= ess_min * N. The temperature used is returned and logged.

As loss weights (`loss_weights`), N * W is capped at `w_cap` (default DEFAULT_W_CAP = 5) and
renormalised to mean 1: with ESS = N/4 a few maps could still carry weights of 50 or more,
and the bundled 10-epoch `mix` run blew up in the epoch whose ESS first reached the guard.

`literal_weights` is Algorithm 1 exactly (floor 1e-12, temperature 1, no guard). numpy only.
"""

from __future__ import annotations

import numpy as np

#: Floor of the literal variant: only there to keep U finite when D reaches 0.
LITERAL_D_FLOOR = 1e-12
#: Defaults of the guarded variant (one place: TrainConfig reads them from here).
DEFAULT_D_FLOOR = 0.05
DEFAULT_TEMPERATURE = 1.0
DEFAULT_ESS_MIN = 0.25
DEFAULT_W_CAP = 5.0


def unfamiliarity(d3d: np.ndarray, d2d: np.ndarray, d_floor: float = LITERAL_D_FLOOR) -> np.ndarray:
    """U_i = 2 / (D3D_i + D2D_i), float64, with each D clamped to [d_floor, 1]."""
    d3 = np.clip(np.asarray(d3d, dtype=np.float64), d_floor, 1.0)
    d2 = np.clip(np.asarray(d2d, dtype=np.float64), d_floor, 1.0)
    return 2.0 / (d3 + d2)


def softmax_weights(u: np.ndarray, temperature: float = 1.0) -> np.ndarray:
    """W = exp(U / T) / sum exp(U / T), computed stably (the maximum is subtracted first)."""
    u = np.asarray(u, dtype=np.float64) / float(temperature)
    e = np.exp(u - u.max())
    return e / e.sum()


def effective_sample_size(w: np.ndarray) -> float:
    """1 / sum W^2 for weights summing to 1: N when uniform, 1 when one sample holds all."""
    w = np.asarray(w, dtype=np.float64)
    return float(1.0 / np.square(w).sum())


def literal_weights(d3d: np.ndarray, d2d: np.ndarray) -> np.ndarray:
    """Algorithm 1's end-of-epoch weights exactly as written (see the module docstring)."""
    return softmax_weights(unfamiliarity(d3d, d2d))


def guarded_weights(
    d3d: np.ndarray,
    d2d: np.ndarray,
    d_floor: float = DEFAULT_D_FLOOR,
    temperature: float = DEFAULT_TEMPERATURE,
    ess_min: float = DEFAULT_ESS_MIN,
) -> tuple[np.ndarray, float]:
    """Weights with the floor, temperature and ESS guard of the module docstring, and the
    temperature actually used."""
    u = unfamiliarity(d3d, d2d, d_floor)
    n = u.shape[0]
    w = softmax_weights(u, temperature)
    need = ess_min * n
    if ess_min <= 0 or effective_sample_size(w) >= need:
        return w, float(temperature)
    lo, hi = np.log(temperature), np.log(temperature) + 1.0
    while effective_sample_size(softmax_weights(u, np.exp(hi))) < need:
        lo, hi = hi, hi + 2.0 * (hi - lo)
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        if effective_sample_size(softmax_weights(u, np.exp(mid))) >= need:
            hi = mid
        else:
            lo = mid
    t = float(np.exp(hi))
    return softmax_weights(u, t), t


def loss_weights(w: np.ndarray, cap: float = DEFAULT_W_CAP) -> np.ndarray:
    """Per-sample loss weights N * W with mean 1, none above `cap` (clip and renormalise until
    both hold; the order of the weights is kept)."""
    w = np.asarray(w, dtype=np.float64)
    lw = w * (w.shape[0] / w.sum())
    for _ in range(100):
        if lw.max() <= cap * (1 + 1e-9):
            break
        lw = np.minimum(lw, cap)
        lw *= lw.shape[0] / lw.sum()
    return np.minimum(lw, cap)
