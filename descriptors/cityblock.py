"""Cityblock (L1) distance matrix on all cores, compiled with numba (imported lazily by SAD).

Sums are taken in float64 over float64 copies of the inputs, as scipy's cdist does, so the
float32 result is `cdist(q, r, "cityblock") / divisor` rounded to float32 (sums of the same
exact terms in another order differ by about 1e-16, far below float32 rounding). The matrix is
computed in tiles of 4 queries x 2 references (each loaded value is used up to 4 times) over
blocks of `_REF_BLOCK` references that stay in the L2 cache, one block per thread. Compiled code
is cached on disk by numba (`cache=True`), so only the first process compiles.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from lcdbench.errors import LcdError
from lcdbench.threads import kernel_threads, prefer_openmp_layer

prefer_openmp_layer()

#: References per block (64 x 1024 float64 = 512 KiB: a few blocks fit a core's L2 cache).
_REF_BLOCK = 64


@nb.njit(cache=True, nogil=True)
def _one(q: np.ndarray, r: np.ndarray, i: int, j: int) -> float:
    s = 0.0
    for k in range(q.shape[1]):
        s += abs(q[i, k] - r[j, k])
    return s


@nb.njit(parallel=True, fastmath={"reassoc"}, cache=True, nogil=True)
def _l1(q: np.ndarray, r: np.ndarray, out: np.ndarray, div: float) -> None:
    # reassoc only (no reciprocal or other rewrites): lets LLVM vectorise the sums over k
    nq, d = q.shape
    nr = r.shape[0]
    nq4 = nq - nq % 4
    for b in nb.prange((nr + _REF_BLOCK - 1) // _REF_BLOCK):
        j0 = b * _REF_BLOCK
        j1 = min(nr, j0 + _REF_BLOCK)
        for i0 in range(0, nq4, 4):
            j = j0
            while j + 1 < j1:
                s00 = 0.0
                s01 = 0.0
                s10 = 0.0
                s11 = 0.0
                s20 = 0.0
                s21 = 0.0
                s30 = 0.0
                s31 = 0.0
                for k in range(d):
                    a = r[j, k]
                    c = r[j + 1, k]
                    x0 = q[i0, k]
                    x1 = q[i0 + 1, k]
                    x2 = q[i0 + 2, k]
                    x3 = q[i0 + 3, k]
                    s00 += abs(x0 - a)
                    s01 += abs(x0 - c)
                    s10 += abs(x1 - a)
                    s11 += abs(x1 - c)
                    s20 += abs(x2 - a)
                    s21 += abs(x2 - c)
                    s30 += abs(x3 - a)
                    s31 += abs(x3 - c)
                out[i0, j] = np.float32(s00 / div)
                out[i0, j + 1] = np.float32(s01 / div)
                out[i0 + 1, j] = np.float32(s10 / div)
                out[i0 + 1, j + 1] = np.float32(s11 / div)
                out[i0 + 2, j] = np.float32(s20 / div)
                out[i0 + 2, j + 1] = np.float32(s21 / div)
                out[i0 + 3, j] = np.float32(s30 / div)
                out[i0 + 3, j + 1] = np.float32(s31 / div)
                j += 2
            if j < j1:
                for i in range(i0, i0 + 4):
                    out[i, j] = np.float32(_one(q, r, i, j) / div)
        for i in range(nq4, nq):
            for j in range(j0, j1):
                out[i, j] = np.float32(_one(q, r, i, j) / div)


def cityblock(query: np.ndarray, ref: np.ndarray, divisor: float = 1.0) -> np.ndarray:
    """The L1 distance of every query row to every reference row divided by `divisor`, (nq, nr)
    float32 (sums and division in float64). Uses as many threads as numba has, at most
    OMP_NUM_THREADS when that is set."""
    q = np.ascontiguousarray(query, dtype=np.float64)
    r = np.ascontiguousarray(ref, dtype=np.float64)
    if q.ndim != 2 or r.ndim != 2 or q.shape[1] != r.shape[1]:
        raise LcdError(f"cityblock: need (nq, d) and (nr, d) arrays, got {q.shape} and {r.shape}")
    out = np.empty((q.shape[0], r.shape[0]), dtype=np.float32)
    if out.size:
        nb.set_num_threads(kernel_threads(nb.config.NUMBA_NUM_THREADS))
        _l1(q, r, out, float(divisor))
    return out
