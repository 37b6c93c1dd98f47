"""SeqSLAM's trajectory sums compiled with numba (imported lazily by the matcher).

The same float32 additions in the same order as the matcher's numpy version (each chain summed
outward from the anchor, the two chains added, the minimum over velocities), so the costs are
bit for bit those of numpy; without the numpy version's temporaries and call overhead, and
without the GIL (`nogil`), so the matcher's threads run in parallel.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True)
def _row(padded, i, nr, pad_left, term_k, term_rel, d):  # pragma: no cover - compiled
    col = pad_left + term_rel[d]
    return padded[term_k[d] + i, col : col + nr]


@nb.njit(cache=True, nogil=True)
def _chain(padded, i, nr, pad_left, term_k, term_rel, d0, d1, acc):  # pragma: no cover - compiled
    """acc = the sum of terms d0 .. d1 - 1, added one after the other (up to four per pass)."""
    r0 = _row(padded, i, nr, pad_left, term_k, term_rel, d0)
    for j in range(nr):
        acc[j] = r0[j]
    d = d0 + 1
    while d + 3 < d1:
        ra = _row(padded, i, nr, pad_left, term_k, term_rel, d)
        rb = _row(padded, i, nr, pad_left, term_k, term_rel, d + 1)
        rc = _row(padded, i, nr, pad_left, term_k, term_rel, d + 2)
        rd = _row(padded, i, nr, pad_left, term_k, term_rel, d + 3)
        for j in range(nr):
            acc[j] = (((acc[j] + ra[j]) + rb[j]) + rc[j]) + rd[j]
        d += 4
    while d < d1:
        ra = _row(padded, i, nr, pad_left, term_k, term_rel, d)
        for j in range(nr):
            acc[j] += ra[j]
        d += 1


@nb.njit(cache=True, nogil=True)
def _costs(padded, b, nr, pad_left, term_k, term_rel, n_left, n_terms, out, left, right):  # pragma: no cover - compiled
    for i in range(b):
        res = out[i]
        for v in range(term_k.shape[0]):
            _chain(padded, i, nr, pad_left, term_k[v], term_rel[v], 0, n_left[v], left)
            if n_terms[v] > n_left[v]:
                _chain(padded, i, nr, pad_left, term_k[v], term_rel[v], n_left[v], n_terms[v], right)
                for j in range(nr):
                    left[j] += right[j]
            if v == 0:
                for j in range(nr):
                    res[j] = left[j]
            else:
                for j in range(nr):
                    res[j] = min(res[j], left[j])


def trajectory_costs(padded: np.ndarray, b: int, nr: int, pad_left: int,
                     terms: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], out: np.ndarray,
                     scratch: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Cost (b, nr) of every anchor, the minimum over velocities, into out[:b]. `terms` holds
    per velocity the window row k and reference offset of each term of its left chain, then
    its right chain, and the two chains' lengths (SeqSLAM._setup); `padded` is the rolling
    window of padded rows; `scratch` two float32 arrays of nr values."""
    term_k, term_rel, n_left, n_terms = terms
    _costs(padded, b, nr, pad_left, term_k, term_rel, n_left, n_terms, out, scratch[0], scratch[1])
    return out[:b]
