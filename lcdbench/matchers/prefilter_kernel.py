"""The prefilter's trajectory costs at its anchors, compiled with numba (imported lazily by
lcdbench.matchers.prefilter): for one query, the cost of every anchor is the minimum over the
plan's velocities of the sum of the table values its trajectory visits. The numpy version this
replaces gathered an (anchors, velocities, ds + 1) array per query and looked every reference
up with `searchsorted`; here each term is read in place through a reference -> column table.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True)
def _anchor_costs(table, column, anchors, rel, rows, inside, out):  # pragma: no cover - compiled
    nr = column.shape[0]
    n_vel, n_terms = rel.shape
    for i in range(anchors.shape[0]):
        a = anchors[i]
        best = np.inf
        for v in range(n_vel):
            s = 0.0
            for k in range(n_terms):
                if not inside[k]:
                    continue
                r = a + rel[v, k]
                c = column[r] if 0 <= r < nr else 0
                s += table[rows[k], c]
            if v == 0 or s < best:
                best = s
        out[i] = best


def anchor_costs(table: np.ndarray, column: np.ndarray, anchors: np.ndarray, rel: np.ndarray,
                 rows: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """Cost of each anchor (float64): min over velocities v of the sum over the window's terms k
    (those with `inside[k]`) of table[rows[k], column[anchor + rel[v, k]]], column 0 for a
    reference beyond the sequence ends. `column` maps every reference an anchor's trajectories
    reach to its column of `table` (float64, column 0 the row's neutral value)."""
    out = np.full(len(anchors), np.inf)
    if len(anchors):
        _anchor_costs(np.ascontiguousarray(table, np.float64), np.ascontiguousarray(column, np.int64),
                      np.ascontiguousarray(anchors, np.int64), np.ascontiguousarray(rel, np.int64),
                      np.ascontiguousarray(rows, np.int64), np.ascontiguousarray(inside, np.bool_), out)
    return out


def warm_up() -> float:
    """Compile (or load from numba's disk cache) the kernel on tiny inputs, so that a timed
    prefilter match does not include it; returns the seconds spent."""
    import time

    t0 = time.perf_counter()
    anchor_costs(np.zeros((1, 2)), np.ones(1, np.int64), np.zeros(1, np.int64), np.zeros((1, 1), np.int64),
                 np.zeros(1, np.int64), np.ones(1, bool))
    return time.perf_counter() - t0
