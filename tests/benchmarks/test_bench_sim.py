"""Simulator benchmarks: ms per simulated HDL-64E scan (target <= 30 ms, DESIGN.md), the same
after a numpy matmul (as in a mapping loop), the ray cast alone, and the world build."""

from __future__ import annotations

import itertools

import pytest

from lcdbench.datasets.sim import SimDataset, SimSequence


@pytest.fixture(scope="module", autouse=True)
def _no_scan_cache():
    """Time the simulator, not reads from the scan cache (test_bench_scan_cache.py times those)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("LCDBENCH_SCAN_CACHE", "0")
        yield


@pytest.fixture(scope="module")
def seq() -> SimSequence:
    s = SimDataset().open("00")
    s.points(0)  # build the world and the scene
    return s


def test_sim_scan(benchmark, seq: SimSequence) -> None:
    frames = itertools.cycle(range(0, len(seq), 7))
    pts = benchmark(lambda: seq.points(next(frames)))
    assert pts.shape[1] == 4 and len(pts) > 50_000


def test_sim_scan_after_numpy_matmul(benchmark, seq: SimSequence) -> None:
    """A scan read the way a mapper reads it: a numpy matmul on the previous scan first.
    OpenBLAS worker threads keep spinning after a matmul and slow the ray cast down unless
    BLAS is limited to one thread (threadpoolctl / OPENBLAS_NUM_THREADS=1)."""
    import numpy as np

    frames = itertools.cycle(range(0, len(seq), 7))
    rot = np.eye(3, dtype=np.float32)

    def step():
        pts = seq.points(next(frames))
        pts[:, :3] @ rot
        return pts

    pts = benchmark(step)
    assert len(pts) > 50_000


def test_sim_raycast_only(benchmark, seq: SimSequence) -> None:
    frames = itertools.cycle(range(0, len(seq), 7))
    out = benchmark(lambda: seq.lidar.cast(seq.poses[next(frames)]))
    assert len(out["t_hit"]) == len(seq.lidar.dirs)


def test_sim_world_build(benchmark) -> None:
    from lcdbench.sim.scenario import procedural
    from lcdbench.sim.sensor import LidarSim
    from lcdbench.sim.config import SENSOR

    scen = procedural("09", frames=1)
    sim = benchmark.pedantic(lambda: LidarSim(scen.build_world(), SENSOR), rounds=1, iterations=1)
    assert len(sim.tri_refl) > 10_000
