"""LiDAR-Iris's shift-aligned Hamming distance for all pairs, compiled with numba (imported
lazily by descriptors/lidar_iris.py).

Signatures are packed by column: (n, columns, words) uint64, the bits of one column in
`words` words, so a circular turn by s columns reads column (c - s) mod columns.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numba.core import types
from numba.extending import intrinsic

from lcdbench.threads import kernel_threads, prefer_openmp_layer

prefer_openmp_layer()


@intrinsic
def _popcount(typingctx, x):  # pragma: no cover - compiled
    """LLVM's ctpop of a uint64 (one popcnt instruction where the CPU has it)."""
    if x != types.uint64:
        return None

    def codegen(context, builder, signature, args):
        return builder.ctpop(args[0])

    return types.uint64(types.uint64), codegen


@nb.njit(parallel=True, cache=True, nogil=True)
def _search(tq, mq, tr, mr, s0, window, nbits, dist, shift):  # pragma: no cover - compiled
    nq, ncol, nw = tq.shape
    nr = tr.shape[0]
    for i in nb.prange(nq):
        for j in range(nr):
            best = 2.0
            best_s = -1
            for o in range(-window, window + 1):
                s = s0[i, j] + o
                diff = 0
                masked = 0
                cq = (-s) % ncol  # query column (c - s) mod columns, stepped with c
                for c in range(ncol):
                    for w in range(nw):
                        m = mq[i, cq, w] | mr[j, c, w]
                        masked += _popcount(m)
                        diff += _popcount((tq[i, cq, w] ^ tr[j, c, w]) & ~m)
                    cq += 1
                    if cq == ncol:
                        cq = 0
                total = nbits * ncol - masked
                if total > 0:
                    d = diff / total
                    if d < best:
                        best = d
                        best_s = s
            if best_s < 0:  # no common unmasked bit at any shift
                dist[i, j] = 1.0
                shift[i, j] = s0[i, j] % ncol
            else:
                dist[i, j] = best
                shift[i, j] = best_s % ncol


def pack_columns(bits: np.ndarray) -> np.ndarray:
    """(n, rows, columns) bool -> (n, columns, ceil(rows / 64)) uint64, padding bits 0."""
    n, rows, cols = bits.shape
    words = -(-rows // 64)
    padded = np.zeros((n, cols, words * 64), bool)
    padded[:, :, :rows] = np.transpose(bits, (0, 2, 1))
    packed = np.packbits(padded, axis=2, bitorder="little")  # (n, cols, words * 8) uint8
    return np.ascontiguousarray(packed).view(np.uint64).reshape(n, cols, words)


def hamming_search(tq: np.ndarray, mq: np.ndarray, tr: np.ndarray, mr: np.ndarray, s0: np.ndarray, window: int,
                   nbits: int) -> tuple[np.ndarray, np.ndarray]:
    """Per pair the least fraction of differing unmasked bits over query turns s0 - window ..
    s0 + window (padding bits are 0 in both, so never differ; `nbits` real bits a column), and
    the turn (mod columns) that gives it; 1.0 where no turn leaves a common unmasked bit."""
    nq, nr = len(tq), len(tr)
    dist = np.empty((nq, nr), np.float64)
    shift = np.empty((nq, nr), np.int64)
    nb.set_num_threads(kernel_threads(nb.config.NUMBA_NUM_THREADS))
    _search(tq, mq, tr, mr, np.ascontiguousarray(s0, np.int64), int(window), int(nbits), dist, shift)
    return dist, shift
