"""Peer descriptors (Scan Context, M2DP, Scan Context++, LiDAR-Iris): inference ms/frame and the Scan Context distance matrix.

Inference runs on map-like frames (the `points` input: centres of 0.5 m occupied cells within
30 m, about 10k per frame like the simulator's local maps) and, where ../shared/kitti is present, on raw HDL-64E scans
(~122k points). ms/frame = benchmark mean / frames, in extra_info.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lcdbench.descriptors.m2dp import M2DP
from lcdbench.descriptors.lidar_iris import LidarIris
from lcdbench.descriptors.scancontext import ScanContext
from lcdbench.descriptors.scancontext_pp import ScanContextPP, ScanContextPPCart
from lcdbench.maps import MapBatch

FRAMES = 16
KITTI_VELO = Path(__file__).resolve().parents[2].parent / "shared" / "kitti" / "sequences" / "00" / "velodyne"
DESCRIPTORS = {"scancontext": ScanContext, "m2dp": M2DP}
#: Peers that read the raw scan only (no `points` input).
SCAN_PEERS = {"scancontext-pp": ScanContextPP, "scancontext-pp-cc": ScanContextPPCart, "lidar-iris": LidarIris}


def _batch(clouds: list[np.ndarray]) -> MapBatch:
    return MapBatch.from_clouds(*clouds)


def _scan_batch(scans: list[np.ndarray]) -> MapBatch:
    """Raw scans (x, y, z, intensity) as the `scan` input."""
    sizes = [len(c) for c in scans]
    return MapBatch(scan=np.concatenate([np.asarray(c, np.float32)[:, :4] for c in scans]),
                    scan_offsets=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64))


def _map_frame(seed: int, res: float = 0.5, radius: float = 30.0) -> np.ndarray:
    """Occupied-cell centres of a street-like local map: ground cells and a few dozen blocks."""
    rng = np.random.default_rng(seed)
    g = np.arange(-radius, radius, res) + res / 2
    gx, gy = np.meshgrid(g, g)
    keep = (np.hypot(gx, gy) <= radius) & (rng.random(gx.shape) < 0.4)  # ground partly seen
    cells = [np.c_[gx[keep], gy[keep], np.full(keep.sum(), -1.75)]]
    for _ in range(12):
        cx, cy = rng.uniform(-radius, radius, 2)
        w, d, h = rng.uniform(1, 8), rng.uniform(1, 8), rng.uniform(1, 7)
        xs, ys, zs = np.arange(cx - w, cx + w, res), np.arange(cy - d, cy + d, res), np.arange(-1.25, h - 1.75, res)
        bx, by, bz = np.meshgrid(xs, ys, zs, indexing="ij")
        shell = (bx == xs[0]) | (bx == xs[-1]) | (by == ys[0]) | (by == ys[-1]) | (bz == zs[-1])
        cells.append(np.c_[bx[shell], by[shell], bz[shell]])
    pts = np.concatenate(cells)
    return pts[np.hypot(pts[:, 0], pts[:, 1]) <= radius].astype(np.float32)


@pytest.fixture(scope="module")
def map_batch() -> MapBatch:
    return _batch([_map_frame(s) for s in range(FRAMES)])


@pytest.fixture(scope="module")
def kitti_batch() -> MapBatch:
    paths = [KITTI_VELO / f"{i:06d}.bin" for i in (94, 95, 198, 199)]
    if not all(p.exists() for p in paths):
        pytest.skip("KITTI scans of sequence 00 are not present")
    return _scan_batch([np.fromfile(p, np.float32).reshape(-1, 4) for p in paths])


@pytest.mark.parametrize("name", sorted(DESCRIPTORS))
def test_bench_describe_maps(benchmark, map_batch: MapBatch, name: str) -> None:
    """Features of FRAMES map-like frames, the `points` input (ms/frame = mean / FRAMES)."""
    desc = DESCRIPTORS[name]({"input": "points"})
    feats = benchmark(desc.describe, map_batch)
    assert feats.shape[0] == FRAMES and np.isfinite(feats).all()
    n = len(map_batch)
    benchmark.extra_info["points_per_frame"] = int(len(map_batch.points) / n)
    if benchmark.stats is not None:  # None under --benchmark-disable
        benchmark.extra_info["ms_per_frame"] = benchmark.stats.stats.mean * 1000 / n


@pytest.mark.parametrize("name", sorted({**DESCRIPTORS, **SCAN_PEERS}))
def test_bench_describe_kitti_scans(benchmark, kitti_batch: MapBatch, name: str) -> None:
    """Features of 4 raw KITTI scans, the `scan` input (ms/frame = mean / 4)."""
    desc = {**DESCRIPTORS, **SCAN_PEERS}[name]()
    feats = benchmark(desc.describe, kitti_batch)
    n = len(kitti_batch)
    assert feats.shape[0] == n
    if benchmark.stats is not None:  # None under --benchmark-disable
        benchmark.extra_info["ms_per_frame"] = benchmark.stats.stats.mean * 1000 / n


@pytest.mark.parametrize("candidates", [0, 10], ids=["all-pairs", "ring-key-10"])
def test_bench_scancontext_distance(benchmark, candidates: int) -> None:
    """Scan Context distance matrix 2000 x 2000 (every pair, every column shift, or ring-key
    pre-selection of 10 candidates per query); target <= 1 s for all pairs. The warm-up round
    loads (the first time: compiles) the numba kernel."""
    rng = np.random.default_rng(0)
    feats = (rng.random((2000, 1200)) * (rng.random((2000, 1200)) > 0.5) * 8).astype(np.float32)
    sc = ScanContext({"ring_key_candidates": candidates})
    d = benchmark.pedantic(sc.distance, args=(feats, feats), rounds=3, iterations=1, warmup_rounds=1)
    assert d.shape == (2000, 2000) and float(np.abs(np.diag(d)).max()) < 1e-4


def test_bench_lidar_iris_distance(benchmark) -> None:
    """LiDAR-Iris distance matrix 256 x 256 (every pair: phase-correlation shift, then the
    Hamming search over 5 turns); ms per pair in extra_info. The warm-up round compiles the
    numba kernel the first time."""
    li = LidarIris()
    scans = MapBatch.from_scans(*[_map_frame(i) for i in range(256)])
    feats = li.describe(scans)
    d = benchmark.pedantic(li.distance, args=(feats, feats), rounds=3, iterations=1, warmup_rounds=1)
    assert d.shape == (256, 256) and float(np.abs(np.diag(d)).max()) < 1e-6
    if benchmark.stats is not None:
        benchmark.extra_info["ms_per_pair"] = benchmark.stats.stats.mean * 1000 / 256**2
