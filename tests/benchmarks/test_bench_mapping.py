"""Local-map benchmarks: map update plus viewpoint extraction per frame (target >= 100 Hz on
2 cores; the paper reports 7-10 Hz), beside real OctoMap (pyoctomap, optional) on the same scan,
and a warm extract_maps (cache hit) per frame.

The scan is the real HDL-64 scan ../shared/kitti/sequences/00/velodyne/000094.bin (~122k points)
when present, else a synthetic one of the same size. Each round moves the robot 1 m (and turns
it a little), so the window shift is part of the cost; reading the scan is not.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from worlds import PosedSequence
from lcdbench.mapping import LocalMapper, extract_maps
from lcdbench.mapping.extract import cut_view
from lcdbench.maps import MapSpec

SCAN = Path(__file__).resolve().parents[2].parent / "shared" / "kitti" / "sequences" / "00" / "velodyne" / "000094.bin"
SPEC = MapSpec()


def synthetic_scan(n: int = 122_000) -> np.ndarray:
    """An HDL-64-like scan: 64 rings hitting a ground plane 1.73 m down and walls 8-40 m away."""
    rng = np.random.default_rng(0)
    elev = np.deg2rad(rng.uniform(-24.8, 2.0, n))
    az = rng.uniform(-np.pi, np.pi, n)
    wall_r = 8 + 32 * (0.5 + 0.5 * np.sin(3 * az)) ** 2
    ground_r = np.where(elev < -0.01, 1.73 / np.tan(-np.minimum(elev, -0.01)), np.inf)
    r = np.minimum(wall_r / np.cos(elev), ground_r)
    r = np.minimum(r, 80.0)
    p = np.stack([r * np.cos(elev) * np.cos(az), r * np.cos(elev) * np.sin(az), r * np.sin(elev), np.zeros(n)], 1)
    return p.astype(np.float32)


@pytest.fixture(scope="module")
def scan() -> np.ndarray:
    if SCAN.exists():
        return np.fromfile(SCAN, np.float32).reshape(-1, 4)
    return synthetic_scan()


def pose_of(k: int) -> np.ndarray:
    th = 0.01 * k
    T = np.eye(4)
    T[:2, :2] = [[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]
    T[:3, 3] = [1.0 * k, 0.2 * k, 0.01 * k]
    return T


class Driver:
    """Insert the scan at the next pose and cut `views` viewpoints from the map."""

    def __init__(self, scan: np.ndarray, views: int = 1) -> None:
        self.scan, self.views, self.k = scan, views, 0
        self.mapper = LocalMapper()
        for _ in range(10):  # an accumulated map, not an empty one
            self()

    def __call__(self):
        T = pose_of(self.k)
        self.k += 1
        m = self.mapper
        m.insert(self.scan, T)
        keys = m.occupied_keys()
        out = None
        for v in range(self.views):
            vp = np.array([T[0, 3] + 0.5 * v, T[1, 3] - 0.3 * v, 0.01 * self.k + 0.2 * v])
            out = cut_view(keys, m.origin + m.half, m.res, m.radius, vp, T[2, 3], SPEC)
        return out


@pytest.mark.parametrize("views", [1, 2], ids=["1view", "2views"])
def test_bench_update_and_extract(benchmark, scan, views):
    """Map update + extraction of `views` viewpoints per frame; target >= 100 Hz for 1 view."""
    drive = Driver(scan, views)
    top, vox, near = benchmark(drive)
    benchmark.extra_info["points_per_scan"] = int(len(scan))
    benchmark.extra_info["occupied_cells"] = int(len(drive.mapper.occupied_keys()))
    benchmark.extra_info["real_kitti_scan"] = SCAN.exists()
    assert vox.any() and top.any() and len(near)


def test_bench_update_only(benchmark, scan):
    """Map update alone (insert + occupied cells)."""
    drive = Driver(scan, 0)
    benchmark(drive)


def test_bench_pyoctomap_insert(benchmark, scan):
    """Real OctoMap's insertPointCloud on the same scan (pyoctomap, optional), 0.5 m."""
    pyoctomap = pytest.importorskip("pyoctomap")
    tree = pyoctomap.OcTree(0.5)
    state = {"k": 0}

    def insert():
        T = pose_of(state["k"])
        state["k"] += 1
        world = scan[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        tree.insertPointCloud(world, T[:3, 3], max_range=30.0)

    benchmark.pedantic(insert, rounds=10, iterations=1, warmup_rounds=1)


def test_bench_update_vs_pyoctomap(benchmark, scan):
    """Our map update (insert + occupied cells) side by side with pyoctomap's insertPointCloud
    of the same scan at the same poses (0.5 m, 30 m): the OctoMap inserts are timed before and
    after our rounds (half each, so that a change in machine load hits both), and extra_info
    gets both medians and their ratio (target: ours >= 15x faster)."""
    pyoctomap = pytest.importorskip("pyoctomap")
    import time

    tree = pyoctomap.OcTree(0.5)
    world = scan[:, :3].astype(np.float64)
    octo_ms: list[float] = []

    def octomap_inserts(ks: range) -> None:
        for k in ks:
            T = pose_of(k)
            pts = world @ T[:3, :3].T + T[:3, 3]  # the transform is outside the timing
            t0 = time.perf_counter()
            tree.insertPointCloud(pts, T[:3, 3], max_range=30.0)
            octo_ms.append((time.perf_counter() - t0) * 1000)

    octomap_inserts(range(0, 11))  # an accumulated map, as Driver's
    octo_ms.clear()
    octomap_inserts(range(11, 16))
    drive = Driver(scan, 0)
    benchmark.pedantic(drive, rounds=30, iterations=1, warmup_rounds=2)
    octomap_inserts(range(16, 21))
    octo = float(np.median(octo_ms))
    benchmark.extra_info["pyoctomap_insert_ms_median"] = round(octo, 3)
    if benchmark.stats is not None:  # None under --benchmark-disable
        ours = benchmark.stats.stats.median * 1000
        benchmark.extra_info["update_ms_median"] = round(ours, 3)
        benchmark.extra_info["speedup_vs_pyoctomap"] = round(octo / ours, 2)


class _Repeat(PosedSequence):
    """n frames of one scan along the benchmark's trajectory."""

    def __init__(self, scan: np.ndarray, n: int) -> None:
        super().__init__("bench", np.stack([pose_of(k) for k in range(n)]))
        self.scan = scan

    def points(self, i: int) -> np.ndarray:
        return self.scan

    def identity(self) -> str:
        return f"bench-repeat:{len(self._poses)}:{len(self.scan)}"


def test_bench_extract_maps_warm(benchmark, scan, tmp_path, monkeypatch):
    """A warm extract_maps (cache hit, all inputs) of 50 frames, ref + query sets."""
    monkeypatch.setenv("LCDBENCH_CACHE", str(tmp_path))
    seq = _Repeat(scan, 50)
    from lcdbench.frames import pose_xy_yaw

    ref = pose_xy_yaw(seq.poses)
    vps = {"ref": ref, "query": ref + [1.0, -1.0, 0.2]}
    inputs = ("top_view", "voxels", "points")
    extract_maps(seq, vps, SPEC, inputs)
    out = benchmark(extract_maps, seq, vps, SPEC, inputs)
    benchmark.extra_info["frames"] = len(seq)
    assert len(out["ref"]) == 50


@pytest.mark.parametrize("rotations", [1, 12, 48], ids=["K1", "K12", "K48"])
def test_bench_rotation_search_cut(benchmark, scan, rotations):
    """Map update + the cut of one query viewpoint at K headings (+ 2 pi k / K) in one vectorised
    pass (extract.cut_views), per frame: the mapping-side cost of `--rotations K`. The extra
    cost of the search is this minus K1 (describing K sets comes on top)."""
    from lcdbench.mapping.extract import cut_views

    drive = Driver(scan, 0)
    m = drive.mapper

    def frame():
        drive()
        T = pose_of(drive.k)
        heads = 0.01 * drive.k + 2 * np.pi * np.arange(rotations) / rotations
        return cut_views(m.occupied_keys(), m.origin + m.half, m.res, m.radius, T[:2, 3], heads, T[2, 3], SPEC,
                         near_of=(0,))

    tops, voxs, near = benchmark(frame)
    benchmark.extra_info["rotations"] = rotations
    benchmark.extra_info["real_kitti_scan"] = SCAN.exists()
    assert tops.shape[0] == rotations and voxs.any() and len(near[0])
