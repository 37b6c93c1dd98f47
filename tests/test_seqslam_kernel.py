"""SeqSLAM's compiled loops (lcdbench/matchers/seqslam_kernel.py) give bit for bit what the numpy
version they replaced gave: contrast enhancement (kept here) and trajectory sums."""

from __future__ import annotations

import numpy as np
import pytest

from lcdbench.matchers.seqslam import _FLAT_STD, OpenSeqSLAM, contrast_enhance


def _sliding_sums(a: np.ndarray, span: int) -> np.ndarray:
    inner = a.shape[1] - span + 1
    result = None
    offset, width, level = 0, 1, a
    while True:
        if span & width:
            term = level[:, offset : offset + inner]
            result = term.copy() if result is None else np.add(result, term, out=result)
            offset += width
        if 2 * width > span:
            return result
        level = level[:, :-width] + level[:, width:]
        width *= 2


def numpy_enhance(dist: np.ndarray, allowed: np.ndarray | None, window: int) -> tuple[np.ndarray, float]:
    """lcdbench's numpy contrast enhancement before the compiled loop, all rows at once."""
    nr = dist.shape[1]
    x = np.asarray(dist, dtype=np.float32)
    w = allowed
    out = np.empty(x.shape, np.float32)
    h = window // 2
    span = min(2 * h + 1, nr)
    x64 = x.astype(np.float64)
    if w is not None:
        np.copyto(x64, 0.0, where=~w)
    s1 = _sliding_sums(x64, span)
    s2 = _sliding_sums(np.square(x64), span)
    n = np.float64(span) if w is None else _sliding_sums(w.astype(np.float64), span)
    with np.errstate(divide="ignore", invalid="ignore"):
        mean = s1 / n
        s2 -= s1 * mean
        s2 /= n - 1.0
        scale = np.abs(x64).max(axis=1, keepdims=True)
        flat = ~(s2 > (_FLAT_STD * scale) ** 2)
        if w is not None:
            flat |= n < 2
        inv = s2.astype(np.float32)
        np.sqrt(inv, out=inv)
        np.divide(np.float32(1.0), inv, out=inv)
    np.copyto(inv, np.float32(0.0), where=flat)
    mean32 = mean.astype(np.float32)
    inner = nr - span + 1
    if span == nr:
        np.subtract(x, mean32, out=out)
        out *= inv
    else:
        mid = slice(h, h + inner)
        np.subtract(x[:, mid], mean32, out=out[:, mid])
        out[:, mid] *= inv
        np.subtract(x[:, :h], mean32[:, :1], out=out[:, :h])
        out[:, :h] *= inv[:, :1]
        np.subtract(x[:, h + inner :], mean32[:, -1:], out=out[:, h + inner :])
        out[:, h + inner :] *= inv[:, -1:]
    if w is not None:
        np.copyto(out, np.float32(np.inf), where=~w)
    return out, float(out.min())


@pytest.mark.parametrize("n,window", [(40, 10), (33, 4), (20, 19), (12, 30), (50, 1)])
@pytest.mark.parametrize("masked", [False, True])
def test_enhancement_equals_the_numpy_version(n: int, window: int, masked: bool) -> None:
    rng = np.random.default_rng(n + window)
    D = (rng.random((n, n + 3)) * 10).astype(np.float32)
    D[3] = 2.5  # a flat row
    D[4, :7] = 1.0  # a flat stretch
    allowed = None
    if masked:
        allowed = rng.random(D.shape) > 0.3
        allowed[5] = False
        allowed[7] = False
        allowed[7, :2] = True
    got, gmin = contrast_enhance(D, window, allowed)
    want, wmin = numpy_enhance(D, allowed, window)
    assert got.tobytes() == want.tobytes()
    assert gmin == wmin


def test_trajectory_costs_equal_chain_sums_in_numpy() -> None:
    rng = np.random.default_rng(2)
    m = OpenSeqSLAM({"ds": 7, "vmin": 0.5, "vmax": 1.5, "vskip": 0.25})
    b, nr = 5, 37
    padded = rng.random((b + m.ds, m.pad_left + nr + m.pad_right)).astype(np.float32)
    got = m._block_costs(padded, b, nr, (np.empty(nr, np.float32), np.empty(nr, np.float32)),
                         np.empty((b, nr), np.float32))
    term_k, term_rel, n_left, n_terms = m.terms
    want = None
    for v in range(len(term_k)):
        def term(d: int) -> np.ndarray:
            col = m.pad_left + term_rel[v, d]
            return padded[term_k[v, d] : term_k[v, d] + b, col : col + nr]

        left = term(0)
        for d in range(1, n_left[v]):
            left = left + term(d)
        right = term(n_left[v])
        for d in range(n_left[v] + 1, n_terms[v]):
            right = right + term(d)
        total = left + right
        want = total if want is None else np.minimum(want, total)
    assert got.tobytes() == want.tobytes()


_WARM_UP_SCRIPT = r"""
import json
import numpy as np
from lcdbench.matcher import MatchGeometry
from lcdbench.matchers import seqslam_kernel as K
from lcdbench.matchers.seqslam import OpenSeqSLAM, SeqSLAM
from lcdbench.matchers.streaming import MatrixRows, stream_match

kernels = {"costs": K._costs, "enhance": K._enhance}
def sigs():
    return {k: sorted(map(str, f.signatures)) for k, f in kernels.items()}
before = sigs()
seconds = {"open": OpenSeqSLAM().warm_up(), "seq": SeqSLAM().warm_up()}
warm = sigs()
rng = np.random.default_rng(0)
n = 70
xy = np.stack([np.arange(n) * 1.5, np.zeros(n)], axis=1)
geo = MatchGeometry(xy, xy, 3.0)
dist = rng.random((n, n)).astype(np.float32)
revisit = np.arange(n)[None, :] < np.arange(n)[:, None] - 5
for m in (OpenSeqSLAM(), SeqSLAM(), SeqSLAM({"ds": 0, "contrast_window": 3, "rwindow": 4}), OpenSeqSLAM({"causal": True})):
    for d in (dist, dist[:17], dist[:1], dist.astype(np.float64)):
        for allowed in (None, revisit[: len(d)]):
            m.match(d, allowed, MatchGeometry(xy, xy[: len(d)], 3.0))
            stream_match(m, MatrixRows(d, allowed), MatchGeometry(xy, xy[: len(d)], 3.0))
print(json.dumps({"before": before, "warm": warm, "after": sigs(), "seconds": seconds}))
"""


def test_warm_up_compiles_every_signature_a_match_uses() -> None:
    """In a fresh process: after warm_up, the full and streaming matches of several confs and
    shapes (one-row blocks, float64 input, masks) add no kernel signature."""
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _WARM_UP_SCRIPT], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["before"] == {"costs": [], "enhance": []}
    assert got["warm"]["costs"] and got["warm"]["enhance"]
    assert got["after"] == got["warm"]
    assert all(isinstance(s, float) and s > 0 for s in got["seconds"].values())


def test_warm_up_of_matchers_without_kernels_is_free() -> None:
    from lcdbench import registry

    assert registry.create("matcher", "nearest").warm_up() == 0.0
    assert registry.create("matcher", "oracle").warm_up() == 0.0
