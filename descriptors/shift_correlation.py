"""Best circular cross-correlation of Scan Context matrices over every column shift, for all
pairs at once, compiled with numba (imported lazily by ScanContext).

For unit-column matrices q, r (rings, sectors S) the correlation at shift s is
total[s] = sum over rings and columns c of q[ring, c] * r[ring, (c - s) mod S], the sum of the
column cosines of q against r turned by s. With the real DFTs Q, R over sectors (F = S // 2 + 1
frequencies), P_f = sum over rings of Q_f * conj(R_f) and total[s] is the inverse real DFT of P:

    total[s] = E[s] + O[s],   total[S - s] = E[s] - O[s],
    E[s] = sum_f w_f Re(P_f) cos(2 pi f s / S) / S,   O[s] = -sum_f w_f Im(P_f) sin(2 pi f s / S) / S

(w_f = 1 for f = 0 and f = S / 2, else 2), so max over all S shifts = max over s <= S / 2 of
E[s] + |O[s]|. When S is a multiple of 4, once more: with the sums over even (e) and odd (o)
frequencies, E[s] = Ee + Eo, E[S/2 - s] = Ee - Eo, O[s] = Oe + Oo, O[S/2 - s] = Oo - Oe, so
s <= S / 4 suffice. Per pair that is 3 real products of length `rings` per frequency for P (Gauss's
trick: Re = t1 + t2, Im = t3 - t1 + t2 with t1 = A.C, t2 = B.D, t3 = (A + B).(C - D)) and two
(S/4 + 1) x F products for E and O: about 2 900 multiply-adds instead of the 72 000 of the
direct sum (20 x 60 matrices). Everything is float32, as the direct product was (differences
of a few 1e-7 from a float64 evaluation, like the direct product's).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from lcdbench.threads import kernel_threads, prefer_openmp_layer

prefer_openmp_layer()

#: References per block: the inner loops run over them (vectorised); a block's spectra stay in L2.
_REF_BLOCK = 64
#: Queries per parallel task (with the reference blocks, the unit of work of a thread).
_QUERY_CHUNK = 256


@nb.njit(parallel=True, fastmath=True, cache=True, nogil=True)
def _max_total(qa, qb, qs, rc, rd, rm, cosw, sinw, quarter, out):  # pragma: no cover - compiled
    nq, nf, nring = qa.shape
    nblk, nb_ = rc.shape[0], rc.shape[3]
    nh = cosw.shape[0]
    nr = out.shape[1]
    nchunk = (nq + _QUERY_CHUNK - 1) // _QUERY_CHUNK
    for task in nb.prange(nblk * nchunk):
        blk = task % nblk
        a0 = (task // nblk) * _QUERY_CHUNK
        a1 = min(nq, a0 + _QUERY_CHUNK)
        re = np.empty((nf, nb_), np.float32)
        im = np.empty((nf, nb_), np.float32)
        t1 = np.empty(nb_, np.float32)
        t2 = np.empty(nb_, np.float32)
        t3 = np.empty(nb_, np.float32)
        e = np.empty(nb_, np.float32)
        o = np.empty(nb_, np.float32)
        e2 = np.empty(nb_, np.float32)
        o2 = np.empty(nb_, np.float32)
        best = np.empty(nb_, np.float32)
        b0 = blk * nb_
        nbb = min(nb_, nr - b0)
        for a in range(a0, a1):
            for f in range(nf):
                t1[:] = 0.0
                t2[:] = 0.0
                t3[:] = 0.0
                for k in range(nring):
                    x = qa[a, f, k]
                    y = qb[a, f, k]
                    z = qs[a, f, k]
                    for j in range(nb_):
                        t1[j] += x * rc[blk, f, k, j]
                        t2[j] += y * rd[blk, f, k, j]
                        t3[j] += z * rm[blk, f, k, j]
                for j in range(nb_):
                    re[f, j] = t1[j] + t2[j]
                    im[f, j] = t3[j] - t1[j] + t2[j]
            best[:] = -np.inf
            if quarter:
                # S % 4 == 0: shifts s and S/2 - s from the even and odd frequencies' sums
                for s in range(nh // 2 + 1):
                    e[:] = 0.0
                    o[:] = 0.0
                    e2[:] = 0.0
                    o2[:] = 0.0
                    for f in range(0, nf, 2):
                        c = cosw[s, f]
                        sn = sinw[s, f]
                        for j in range(nb_):
                            e[j] += c * re[f, j]
                            o[j] += sn * im[f, j]
                    for f in range(1, nf, 2):
                        c = cosw[s, f]
                        sn = sinw[s, f]
                        for j in range(nb_):
                            e2[j] += c * re[f, j]
                            o2[j] += sn * im[f, j]
                    for j in range(nb_):
                        v = max((e[j] + e2[j]) + abs(o[j] + o2[j]), (e[j] - e2[j]) + abs(o2[j] - o[j]))
                        if v > best[j]:
                            best[j] = v
            else:
                for s in range(nh):
                    e[:] = 0.0
                    o[:] = 0.0
                    for f in range(nf):
                        c = cosw[s, f]
                        sn = sinw[s, f]
                        for j in range(nb_):
                            e[j] += c * re[f, j]
                            o[j] += sn * im[f, j]
                    for j in range(nb_):
                        v = e[j] + abs(o[j])
                        if v > best[j]:
                            best[j] = v
            for j in range(nbb):
                out[a, b0 + j] = best[j]


def _tables(sectors: int) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin weights (S // 2 + 1, F) float32 of E and O (module doc), 1/S included."""
    nf = sectors // 2 + 1
    s = np.arange(sectors // 2 + 1)[:, None]
    f = np.arange(nf)[None, :]
    w = np.full(nf, 2.0)
    w[0] = 1.0
    if sectors % 2 == 0:
        w[-1] = 1.0
    k = (f * s) % sectors
    cosw = w * np.cos(2 * np.pi * k / sectors) / sectors
    sinw = -w * np.sin(2 * np.pi * k / sectors) / sectors
    sinw[(2 * k) % sectors == 0] = 0.0  # sin(0) and sin(pi): exactly 0
    return cosw.astype(np.float32), sinw.astype(np.float32)


def max_correlation(q_unit: np.ndarray, r_unit: np.ndarray) -> np.ndarray:
    """max over circular column shifts s of sum(q * np.roll(r, s, axis=sectors)), (nq, nr)
    float32, for unit-column matrices q_unit (nq, rings, S) and r_unit (nr, rings, S).
    Uses as many threads as numba has, at most OMP_NUM_THREADS when that is set."""
    nq, nring, ns = q_unit.shape
    nr = r_unit.shape[0]
    out = np.empty((nq, nr), np.float32)
    if out.size == 0:
        return out
    qf = np.fft.rfft(np.asarray(q_unit, np.float32), axis=2)  # (nq, rings, F)
    rf = np.fft.rfft(np.asarray(r_unit, np.float32), axis=2)
    qa = np.ascontiguousarray(qf.real.transpose(0, 2, 1), np.float32)  # (nq, F, rings)
    qb = np.ascontiguousarray(qf.imag.transpose(0, 2, 1), np.float32)
    nf = qf.shape[2]
    nblk = (nr + _REF_BLOCK - 1) // _REF_BLOCK

    def blocks(x: np.ndarray) -> np.ndarray:  # (nr, rings, F) -> (blocks, F, rings, _REF_BLOCK)
        padded = np.zeros((nblk * _REF_BLOCK, nring, nf), np.float32)
        padded[:nr] = x
        return np.ascontiguousarray(padded.reshape(nblk, _REF_BLOCK, nring, nf).transpose(0, 3, 2, 1))

    rc, rd = blocks(rf.real), blocks(rf.imag)
    cosw, sinw = _tables(ns)
    nb.set_num_threads(kernel_threads(nb.config.NUMBA_NUM_THREADS))
    _max_total(qa, qb, qa + qb, rc, rd, rc - rd, cosw, sinw, ns % 4 == 0, out)
    return out
