"""Scan cache: reading a cached simulated scan, and storing one (what a cold run adds per
simulated frame), beside simulating it (the simulator's own benchmark is test_bench_sim.py)."""

from __future__ import annotations

import numpy as np
import pytest

from lcdbench.datasets import scan_cache
from lcdbench.datasets.sim import SimDataset


@pytest.fixture
def seq(tmp_path, monkeypatch):
    monkeypatch.setenv("LCDBENCH_CACHE", str(tmp_path))
    monkeypatch.delenv(scan_cache.ENV_SWITCH, raising=False)
    return SimDataset("frames=8").open("00")


def test_bench_scan_cache_read(benchmark, seq) -> None:
    """A second access to a frame: read back from the cache."""
    first = seq.points(5)
    got = benchmark(seq.points, 5)
    assert np.array_equal(got, first)
    benchmark.extra_info["points"] = int(len(first))
    benchmark.extra_info["entry_bytes"] = scan_cache.entry_path(
        scan_cache.sequence_meta(seq.scenario, seq.sensor), 5).stat().st_size


def test_bench_scan_cache_store(benchmark, seq) -> None:
    """Storing a simulated scan (the write a first access adds to the simulation)."""
    points = seq.points(3)
    path = scan_cache.entry_path(scan_cache.sequence_meta(seq.scenario, seq.sensor), 3)

    def remove() -> None:
        path.unlink(missing_ok=True)

    benchmark.pedantic(scan_cache.cached_scan, args=(seq.scenario, seq.sensor, 3, lambda: points),
                       setup=remove, rounds=20, iterations=1)
    assert path.is_file()
