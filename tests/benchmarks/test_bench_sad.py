"""SAD benchmarks: features of a batch of 64 x 64 top views (ms/frame = mean / BATCH; the paper
reports 3.2-3.3 ms/frame) and the 2000 x 2000 distance matrix (cityblock on 1024-d features; target <= 0.5 s)."""

from __future__ import annotations

import numpy as np
import pytest

from lcdbench.descriptors.sad import SAD
from lcdbench.maps import MapBatch

BATCH = 512
N_DIST = 2000


@pytest.fixture(scope="module")
def top_views() -> np.ndarray:
    rng = np.random.default_rng(0)
    return ((rng.random((BATCH, 64, 64)) < 0.2) * rng.integers(0, 256, (BATCH, 64, 64))).astype(np.uint8)


def test_sad_describe_batch(benchmark, top_views: np.ndarray) -> None:
    sad = SAD()
    maps = MapBatch(top_view=top_views)
    f = benchmark(sad.describe, maps)
    assert f.shape == (BATCH, 1024)


def test_sad_distance_2000(benchmark) -> None:
    rng = np.random.default_rng(1)
    f = rng.normal(size=(N_DIST, 1024)).astype(np.float32)
    sad = SAD()
    # the warm-up round loads (or, the first time, compiles) the numba kernel
    d = benchmark.pedantic(sad.distance, args=(f, f), rounds=3, iterations=1, warmup_rounds=1)
    assert d.shape == (N_DIST, N_DIST)
