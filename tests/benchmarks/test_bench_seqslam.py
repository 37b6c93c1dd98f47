"""SeqSLAM on a 4541 x 4541 distance matrix (the length of KITTI 00); target <= 0.5 s on this
2-core machine (a naive numpy version took about 5 s). Also the causal variant, the revisit mask
(earlier frames outside 50) and the nearest-neighbour matcher for scale. The SeqSLAM rounds
follow one warm-up round that loads (the first time: compiles) the numba kernel.

The matrix is the L1 distance between a query and a reference random walk (the query noisy),
so the search works on realistic structure; its values do not change the cost.
"""

from __future__ import annotations

import numpy as np
import pytest

from lcdbench.matchers.nearest import Nearest
from lcdbench.matchers.seqslam import OpenSeqSLAM, SeqSLAM

N = 4541


@pytest.fixture(scope="module")
def dist() -> np.ndarray:
    from scipy.spatial.distance import cdist

    rng = np.random.default_rng(0)
    ref = np.cumsum(rng.normal(size=(N, 16)), axis=0)
    query = ref + rng.normal(scale=1.0, size=ref.shape)
    return cdist(query, ref, metric="cityblock").astype(np.float32)


@pytest.fixture(scope="module")
def revisit_mask() -> np.ndarray:
    i = np.arange(N)
    return i[None, :] < i[:, None] - 50


@pytest.mark.parametrize("causal", [False, True], ids=["centred", "causal"])
def test_seqslam_4541(benchmark, dist: np.ndarray, causal: bool) -> None:
    m = OpenSeqSLAM({"causal": causal})
    out = benchmark.pedantic(m.match, args=(dist,), rounds=3, iterations=1, warmup_rounds=1)
    assert np.mean(out.pred_ref == np.arange(N)) > 0.9


def test_seqslam_4541_revisit_mask(benchmark, dist: np.ndarray, revisit_mask: np.ndarray) -> None:
    m = OpenSeqSLAM()
    out = benchmark.pedantic(m.match, args=(dist, revisit_mask), rounds=3, iterations=1, warmup_rounds=1)
    has = revisit_mask.any(1)
    assert np.all(revisit_mask[np.nonzero(has)[0], out.pred_ref[has]])


def test_nearest_4541(benchmark, dist: np.ndarray) -> None:
    out = benchmark.pedantic(Nearest().match, args=(dist,), rounds=3, iterations=1, warmup_rounds=0)
    assert out.pred_ref.shape == (N,)
