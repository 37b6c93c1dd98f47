"""Simulator benchmarks: ms per simulated HDL-64E scan (target <= 30 ms, docs/design.md), the same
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


def test_sim_scan_vs_bare_open3d(benchmark, seq: SimSequence) -> None:
    """Side by side (issue 16's anchor): one whole simulated scan against a bare Open3D
    RaycastingScene.cast_rays of the same rays on the same mesh (the primary cast alone, no
    porous passes, moving objects, relief or noise), interleaved frame by frame so that both see
    the same machine load. Medians and their ratio go to extra_info; the benchmark's own figure
    is the whole scan."""
    import time

    import numpy as np
    import open3d as o3d

    lidar = seq.lidar
    bare = o3d.t.geometry.RaycastingScene()  # the same triangles, added the same way
    from lcdbench.sim.sensor import ground_mesh, world_mesh

    v, t, _ = world_mesh(lidar.world)
    bare.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(t))
    gv, gt = ground_mesh(lidar.world)
    bare.add_triangles(o3d.core.Tensor(gv), o3d.core.Tensor(gt))
    frames = list(range(0, len(seq), 7))[:20]
    rays = {f: o3d.core.Tensor.from_numpy(lidar.cast(seq.poses[f])["rays"].copy()) for f in frames}
    ours, theirs = [], []
    for f in frames * 2:
        t0 = time.perf_counter()
        bare.cast_rays(rays[f])
        t1 = time.perf_counter()
        seq.points(f)
        t2 = time.perf_counter()
        theirs.append(t1 - t0)
        ours.append(t2 - t1)
    med_ours, med_bare = float(np.median(ours)) * 1e3, float(np.median(theirs)) * 1e3
    benchmark.extra_info.update({"scan_ms_median": med_ours, "bare_open3d_cast_ms_median": med_bare,
                                 "ratio_scan_to_bare_cast": med_ours / med_bare, "rays": int(len(lidar.dirs))})
    cycle = itertools.cycle(frames)
    pts = benchmark(lambda: seq.points(next(cycle)))
    assert len(pts) > 50_000
