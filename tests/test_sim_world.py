"""The simulated world and its ray caster: agreement with the analytic oracle, clear roads,
worlds built around a given route."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lcdbench.datasets.sim import SimDataset, SimSequence
from lcdbench.sim import config as C
from lcdbench.sim import oracle
from lcdbench.sim.scenario import along_route
from lcdbench.sim.trajectory import poses_on_plane
from lcdbench.sim.world import box_corners


@pytest.fixture(autouse=True)
def _no_scan_cache(monkeypatch: pytest.MonkeyPatch) -> None:
    """These tests check the simulator itself, not scans read back from the scan cache."""
    monkeypatch.setenv("LCDBENCH_SCAN_CACHE", "0")


def _agreement(seq: SimSequence, i: int, stride: int = 4) -> tuple[float, int]:
    """Fraction of beams (every `stride`-th) on which the Open3D caster and the oracle agree
    (both miss, or both hit within 5 cm), and how many hit."""
    lidar = seq.lidar
    pose = seq.poses[i]
    mesh = seq.ranges(i)[::stride]
    dirs = lidar.dirs[::stride].astype(np.float64) @ pose[:3, :3].T
    # The moving objects of frame i join the static world's boxes.
    world = dataclasses.replace(lidar.world, boxes=np.concatenate([lidar.world.boxes, seq.boxes(i)]))
    exact = oracle.cast(world, pose[:3, 3], dirs, C.SENSOR.max_range_m, C.SENSOR.min_range_m)
    hit_a, hit_b = np.isfinite(mesh), np.isfinite(exact)
    close = np.zeros_like(hit_a)
    both = hit_a & hit_b
    close[both] = np.abs(mesh[both] - exact[both]) < 0.05
    return float(np.mean((~hit_a & ~hit_b) | close)), int(both.sum())


def test_raycaster_agrees_with_oracle() -> None:
    seq = SimDataset().open("00")
    assert len(seq.boxes(400)) > 50  # parked cars, traffic, pedestrians, bins
    agree, hits = _agreement(seq, 400)
    assert hits > 20_000
    assert agree >= 0.999


def test_oracle_primitives() -> None:
    """The oracle itself on hand-made cases."""
    from lcdbench.sim.world import World

    boxes = np.array([[10.0, 0.0, np.pi / 4, 1.0, 1.0, 0.0, 3.0, 0.3, 0]])
    cyl = np.array([[0.0, 10.0, 0.5, 0.0, 2.0, 0.3, 0]])
    w = World(boxes, cyl, np.array([0.0, 0.0, 0.0]), np.zeros((2, 2), np.float32), (0.0, 0.0), 1.0)
    o = np.array([0.0, 0.0, 1.0])
    dirs = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0], [0, 0, 1.0], [-1.0, 0, 0]])
    t = oracle.cast(w, o, dirs, 120.0)
    np.testing.assert_allclose(t[:3], [10 - np.sqrt(2), 9.5, 1.0])
    assert np.isinf(t[3]) and np.isinf(t[4])


def _square_route(n: int = 120) -> np.ndarray:
    """A lap around a 60 m square at ~6 m/s, sensor poses with z up."""
    s = np.linspace(0, 240, n, endpoint=False)
    pts = []
    for v in s:
        k, f = divmod(v, 60.0)
        corner = [np.array(c, float) for c in ((0, 0), (60, 0), (60, 60), (0, 60), (0, 0))]
        pts.append(corner[int(k)] + (corner[int(k) + 1] - corner[int(k)]) * f / 60.0)
    xy = np.array(pts)
    d = np.gradient(xy, axis=0)
    return poses_on_plane(xy, np.arctan2(d[:, 1], d[:, 0]), np.array([0.0, 0.0, 5.0]), 1.73)


def test_world_around_route_keeps_the_road_clear() -> None:
    route = _square_route()
    scen = along_route(route, seq="00")
    np.testing.assert_allclose(scen.poses[:, :2, 3], route[:, :2, 3])
    world = scen.build_world()
    assert len(world.boxes) > 50 and len(world.cylinders) > 10 and len(world.slots) > 10
    path = np.array([scen.poses[:, :2, 3]]).reshape(-1, 2)
    dense = np.concatenate([np.linspace(a, b, 20) for a, b in zip(path[:-1], path[1:])])
    corners = box_corners(world.boxes)[:, :4, :2]
    centres = np.concatenate([corners, world.boxes[:, None, :2]], axis=1).reshape(-1, 2)
    from scipy.spatial import cKDTree

    tree = cKDTree(dense)
    d_box = tree.query(centres)[0]
    d_cyl = tree.query(world.cylinders[:, :2])[0] - world.cylinders[:, 2]
    thin = world.cylinders[:, 2] < 0.3  # trunks and poles stand on the sidewalk or beyond
    assert d_box.min() > 2.5
    assert tree.query(world.slots[:, :2])[0].min() > 3.4  # parking spaces keep clear of the lane
    assert d_cyl[thin].min() > C.CITY.road_half_width_m - 0.6
    assert d_cyl.min() > 3.5  # crowns may overhang the kerb a little


def test_route_sequence_scans() -> None:
    seq = SimSequence("00", along_route(_square_route(), seq="00", frames=3))
    assert len(seq) == 3
    assert len(seq.boxes(2)) > 5  # parked cars and bins along the route
    p = seq.points(2)
    assert len(p) > 50_000
    ground = np.abs(p[:, 2] + C.SENSOR.mount_height_m) < 0.1
    assert ground.mean() > 0.2
    agree, _ = _agreement(seq, 1, stride=8)
    assert agree >= 0.999


def test_route_fits_ground_to_trajectory_height() -> None:
    route = _square_route()
    route[:, 2, 3] += 0.02 * route[:, 0, 3]  # climbing 2% along x
    scen = along_route(route, seq="00")
    gx, gy, c = scen.build_world().plane
    assert gx == pytest.approx(0.02, abs=1e-6) and gy == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_allclose(scen.poses[:, 2, 3], route[:, 2, 3], atol=0.01)
