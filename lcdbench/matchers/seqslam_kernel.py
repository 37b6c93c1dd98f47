"""SeqSLAM's contrast enhancement and trajectory sums compiled with numba (imported lazily by
the matcher).

The same float operations in the same order as the matcher's numpy version (window statistics
from the same power-of-two partial sums in float64, z values in float32; each chain summed
outward from the anchor, the two chains added, the minimum over velocities), so enhanced rows
and costs are bit for bit those of numpy; without the numpy version's temporaries and call
overhead, and without the GIL (`nogil`), so the matcher's threads run in parallel.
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


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _sliding(a, span, out, level):  # pragma: no cover - compiled
    """Sums of `span` consecutive values of row `a`, one per start: power-of-two partial sums
    added in the order of the numpy version (tests/test_seqslam_kernel.py keeps it); `level`
    is scratch space of a's length."""
    inner = a.shape[0] - span + 1
    first = True
    offset, width = 0, 1
    m = a.shape[0]
    level[:m] = a
    while True:
        if span & width:
            if first:
                out[:inner] = level[offset : offset + inner]
                first = False
            else:
                for p in range(inner):
                    out[p] = out[p] + level[offset + p]
            offset += width
        if 2 * width > span:
            return
        m -= width
        for p in range(m):  # in place: level[p + width] is read before it is overwritten
            level[p] = level[p] + level[p + width]
        width *= 2


@nb.njit(cache=True, nogil=True, error_model="numpy")  # 0 / 0 is NaN, as in numpy
def _enhance(x, w, has_mask, span, h, flat_std, scales, out):  # pragma: no cover - compiled
    rows, nr = x.shape
    inner = nr - span + 1
    x64 = np.empty(nr)
    sq = np.empty(nr)
    wf = np.empty(nr)
    level = np.empty(nr)
    s1 = np.empty(inner)
    s2 = np.empty(inner)
    n = np.full(inner, np.float64(span))
    inv = np.empty(inner, np.float32)
    mean32 = np.empty(inner, np.float32)
    one = np.float32(1.0)
    zero = np.float32(0.0)
    for i in range(rows):
        xi = x[i]
        for j in range(nr):
            x64[j] = np.float64(xi[j])
        if has_mask:
            wi = w[i]
            for j in range(nr):
                wf[j] = 1.0 if wi[j] else 0.0
                if not wi[j]:
                    x64[j] = 0.0
        for j in range(nr):
            sq[j] = x64[j] * x64[j]
        _sliding(x64, span, s1, level)
        _sliding(sq, span, s2, level)
        if has_mask:
            _sliding(wf, span, n, level)
        t = flat_std * scales[i]
        thr = t * t
        for p in range(inner):
            mean = s1[p] / n[p]
            var = (s2[p] - s1[p] * mean) / (n[p] - 1.0)
            iv = one / np.sqrt(np.float32(var))
            inv[p] = iv if var > thr else zero
            mean32[p] = np.float32(mean)
        if has_mask:
            for p in range(inner):
                if n[p] < 2:
                    inv[p] = zero
        # Centre r uses the window starting at r - h, shifted inwards at both ends.
        oi = out[i]
        if span == nr:  # one window for all (h may exceed nr)
            for r in range(nr):
                oi[r] = (xi[r] - mean32[0]) * inv[0]
            continue
        for r in range(h):
            oi[r] = (xi[r] - mean32[0]) * inv[0]
        for p in range(inner):
            oi[h + p] = (xi[h + p] - mean32[p]) * inv[p]
        for r in range(h + inner, nr):
            oi[r] = (xi[r] - mean32[inner - 1]) * inv[inner - 1]


def enhance_rows(x: np.ndarray, w: np.ndarray | None, span: int, h: int, flat_std: float, out: np.ndarray) -> None:
    """The contrast enhancement of rows x (rows, nr) float32 into out, with
    windows of `span` references centred at r - h .. r + h and shifted inwards at the ends,
    statistics over the allowed entries `w` (masked entries are left to the caller)."""
    x = np.ascontiguousarray(x, np.float32)
    if x.size == 0:
        return
    mask = np.zeros((0, 0), np.bool_) if w is None else np.ascontiguousarray(w, np.bool_)
    # each row's largest magnitude over its allowed entries (a maximum: the same in any order)
    scales = np.abs(x if w is None else np.where(mask, x, np.float32(0))).max(axis=1).astype(np.float64)
    _enhance(x, mask, w is not None, span, h, float(flat_std), scales, out)


def warm_up(contrast: bool = True) -> None:
    """Compile (or load from the disk cache) every specialisation the matcher calls, on tiny
    inputs of its dtypes and layouts: the trajectory sums, and with `contrast` the enhancement
    into a whole array (a contiguous block of rows) and into a column slice of one (a padded
    window)."""
    nr, pad = 3, 1
    terms = (np.zeros((1, 2), np.int64), np.zeros((1, 2), np.int64), np.ones(1, np.int64), np.full(1, 2, np.int64))
    padded = np.zeros((2, nr + 2 * pad), np.float32)
    trajectory_costs(padded, 1, nr, pad, terms, np.empty((1, nr), np.float32),
                     (np.empty(nr, np.float32), np.empty(nr, np.float32)))
    if contrast:
        x = np.arange(2 * nr, dtype=np.float32).reshape(2, nr)
        enhance_rows(x, None, nr, 1, 1e-5, np.empty((2, nr), np.float32))
        enhance_rows(x, None, nr, 1, 1e-5, padded[:, pad : pad + nr])
