"""Scan Context all-pairs distance from the columns' spectra equals the direct product over
every shifted reference (the implementation before it, kept for `align`) to float32 rounding."""

from __future__ import annotations

import numpy as np
import pytest

from lcdbench.descriptors.scancontext import ScanContext


def _contexts(rng: np.random.Generator, n: int, rings: int, sectors: int, empty: bool) -> np.ndarray:
    f = (rng.random((n, rings, sectors)) * (rng.random((n, rings, sectors)) > 0.5) * 8).astype(np.float32)
    if empty:  # empty columns in some contexts, an empty context, a context with one column
        f[::3, :, : sectors // 3] = 0
        f[1::5, :, ::2] = 0
        f[min(2, n - 1)] = 0
        if n > 4:
            f[4, :, 1:] = 0
    return f.reshape(n, rings * sectors)


def _direct(sc: ScanContext, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    return sc._blockwise(q, r, want_shift=False)[0].astype(np.float32)


@pytest.mark.parametrize("sectors", [60, 61, 8, 7, 2, 1])
@pytest.mark.parametrize("empty", [False, True], ids=["full", "empty-columns"])
def test_equals_the_direct_product(sectors: int, empty: bool) -> None:
    rings = 20 if sectors == 60 else 5
    rng = np.random.default_rng(sectors)
    sc = ScanContext({"num_rings": rings, "num_sectors": sectors})
    q = _contexts(rng, 23, rings, sectors, empty)
    r = _contexts(rng, 70, rings, sectors, empty)  # a partial last block of 64 references
    got = sc.distance(q, r)
    np.testing.assert_allclose(got, _direct(sc, q, r), rtol=0, atol=2e-6)
    assert np.all(got >= 0)


@pytest.mark.parametrize("nq,nr", [(1, 1), (300, 65), (5, 128), (257, 3)])
def test_block_edges(nq: int, nr: int) -> None:
    # query chunks of 256 and reference blocks of 64, full and partial
    rng = np.random.default_rng(nq * 1000 + nr)
    sc = ScanContext()
    q, r = _contexts(rng, nq, 20, 60, nq > 4), _contexts(rng, nr, 20, 60, False)
    got = sc.distance(q, r)
    np.testing.assert_allclose(got, _direct(sc, q, r), rtol=0, atol=2e-6)
    # rows computed alone are the rows of the whole
    np.testing.assert_array_equal(sc.distance(q[-1:], r), got[-1:])


def test_rotated_copy_is_at_distance_zero() -> None:
    rng = np.random.default_rng(3)
    sc = ScanContext()
    f = _contexts(rng, 6, 20, 60, False)
    turned = np.stack([np.roll(x.reshape(20, 60), s, axis=1).ravel() for x, s in zip(f, [0, 1, 17, 30, 43, 59])])
    d = sc.distance(turned, f)
    assert np.abs(np.diag(d)).max() < 1e-5
    assert (d + np.eye(6) > 1e-3).all()
