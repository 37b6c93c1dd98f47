"""The simulated world changes with time: traffic moves consistently between scans and fades from
the log-odds map, parked cars come and go between passes, foliage and fences return partially."""

from __future__ import annotations

import numpy as np
import pytest

from lcdbench.datasets.sim import SimDataset, SimSequence
from lcdbench.sim import config as C
from lcdbench.sim.dynamics import SLOT_KERB_CAR
from lcdbench.simcheck.revisit_stats import revisit_pairs, xy_yaw_from_z_up


@pytest.fixture(autouse=True)
def _no_scan_cache(monkeypatch: pytest.MonkeyPatch) -> None:
    """These tests check the simulator itself, not scans read back from the scan cache."""
    monkeypatch.setenv("LCDBENCH_SCAN_CACHE", "0")


@pytest.fixture(scope="module")
def seq() -> SimSequence:
    return SimDataset().open("00")


def _world_points(seq: SimSequence, i: int) -> np.ndarray:
    p = seq.points(i)[:, :3].astype(np.float64)
    pose = seq.poses[i]
    return p @ pose[:3, :3].T + pose[:3, 3]


def _in_box(pts: np.ndarray, cx: float, cy: float, yaw: float, hx: float, hy: float, z0: float, z1: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dy = pts[:, 0] - cx, pts[:, 1] - cy
    return (np.abs(c * dx + s * dy) <= hx) & (np.abs(-s * dx + c * dy) <= hy) & (pts[:, 2] >= z0) & (pts[:, 2] <= z1)


def _passing_mover(seq: SimSequence, lo: float = 6.0, hi: float = 14.0) -> tuple[int, int]:
    """A frame at which some moving car is lo..hi m from the ego car, and that car."""
    dyn = seq.dynamics
    for i in range(len(seq) - 30):
        xyh, idx = dyn.mover_poses(seq.time_of(i))
        if len(idx):
            d = np.hypot(xyh[:, 0] - seq.poses[i, 0, 3], xyh[:, 1] - seq.poses[i, 1, 3])
            k = int(np.argmin(d))
            if lo < d[k] < hi:
                return i, int(idx[k])
    raise AssertionError("no moving car passes the ego car")


def test_dynamics_are_deterministic_and_change_with_time(seq: SimSequence) -> None:
    from lcdbench.sim.scenario import procedural

    dyn = seq.dynamics
    again = procedural("00").build_dynamics(seq.lidar.world)
    for t in (0.0, 12.3, 71.0):
        np.testing.assert_array_equal(dyn.boxes(t), again.boxes(t))
    assert not np.array_equal(dyn.boxes(10.0), dyn.boxes(10.1))  # traffic and pedestrians move
    assert len(dyn.mover_s0) >= 20 and len(dyn.ped_s0) >= 10 and len(dyn.slots) > 500


def test_movers_follow_their_lanes_in_time(seq: SimSequence) -> None:
    """A car's position at t + dt is its position at t moved by speed * dt along its heading."""
    dyn = seq.dynamics
    dt = 1.0 / C.RATE_HZ
    for t in (5.0, 33.3, 80.0):
        a, ia = dyn.mover_poses(t)
        b, ib = dyn.mover_poses(t + dt)
        common, ka, kb = np.intersect1d(ia, ib, return_indices=True)
        assert len(common) >= 10
        step = b[kb, :2] - a[ka, :2]
        np.testing.assert_allclose(np.linalg.norm(step, axis=1), dyn.mover_speed[common] * dt, rtol=0.03)
        along = step[:, 0] * np.cos(a[ka, 2]) + step[:, 1] * np.sin(a[ka, 2])
        assert (along > 0.95 * np.linalg.norm(step, axis=1)).all()  # forwards, along the heading


def test_moving_car_leaves_returns_that_move_with_it(seq: SimSequence) -> None:
    i, m = _passing_mover(seq)
    dyn = seq.dynamics
    centroids = []
    for f in (i, i + 1):
        xyh, idx = dyn.mover_poses(seq.time_of(f))
        x, y, h = xyh[list(idx).index(m)]
        gz = float(seq.lidar.world.ground_z(x, y))
        pts = _world_points(seq, f)
        inside = _in_box(pts, x, y, h, 2.5, 1.1, gz + 0.3, gz + 1.2)
        assert inside.sum() > 30  # the car shows in a single scan
        centroids.append(pts[inside, :2].mean(axis=0))
    moved = dyn.mover_speed[m] / C.RATE_HZ
    assert abs(np.linalg.norm(centroids[1] - centroids[0]) - moved) < 0.4


def test_moving_car_fades_from_the_log_odds_map(seq: SimSequence) -> None:
    from lcdbench.mapping.localmap import LocalMapper

    i, m = _passing_mover(seq, 8.0, 16.0)
    dyn = seq.dynamics
    xyh, idx = dyn.mover_poses(seq.time_of(i))
    x, y, h = xyh[list(idx).index(m)]
    gz = float(seq.lidar.world.ground_z(x, y))
    mapper = LocalMapper()
    mapper.insert(seq.points(i), seq.poses[i])
    pts = _world_points(seq, i)
    car = pts[_in_box(pts, x, y, h, 2.2, 0.9, gz + 0.4, gz + 1.2)]
    assert len(car) > 30
    held = (mapper.log_odds_at(car) > 0).mean()
    for f in range(i + 1, i + 25):
        mapper.insert(seq.points(f), seq.poses[f])
    faded = (mapper.log_odds_at(car) > 0).mean()
    assert held > 0.8
    assert faded < 0.5 * held  # free space swept through where the car was


def test_parked_car_present_on_one_pass_absent_on_the_next(seq: SimSequence) -> None:
    dyn = seq.dynamics
    pairs = revisit_pairs(*xy_yaw_from_z_up(seq.poses))
    sl = dyn.slots
    xy = seq.poses[:, :2, 3]
    for i, j in zip(pairs["i"], pairs["j"]):
        now, then = dyn.slot_present(seq.time_of(i)), dyn.slot_present(seq.time_of(j))
        near = (np.hypot(*(sl[:, :2] - xy[i]).T) < 8) & (np.hypot(*(sl[:, :2] - xy[j]).T) < 8)
        changed = np.flatnonzero(near & (sl[:, 3] == SLOT_KERB_CAR) & (now != then))
        if len(changed):
            break
    else:
        raise AssertionError("no parked car changes between two passes")
    k = int(changed[0])
    cx, cy, yaw, _, _, gz = sl[k]
    counts = {}
    for f in (int(i), int(j)):
        counts[f] = int(_in_box(_world_points(seq, f), cx, cy, yaw, 1.9, 0.75, gz + 0.4, gz + 1.0).sum())
    present, absent = (i, j) if now[k] else (j, i)
    assert counts[int(present)] > 20
    assert counts[int(absent)] <= 2
    # Most parking spaces keep their state between passes (the street stays recognisable).
    kerb = sl[:, 3] == SLOT_KERB_CAR
    kept = [(dyn.slot_present(seq.time_of(a))[kerb] == dyn.slot_present(seq.time_of(b))[kerb]).mean()
            for a, b in zip(pairs["i"][::20], pairs["j"][::20])]
    assert 0.5 < np.mean(kept) < 0.95


def _porous_scan(mat: int, thick: float) -> tuple[int, int]:
    """Returns from a 2 m tall porous box 10 m ahead and a wall 16 m ahead."""
    from lcdbench.sim.sensor import LidarSim
    from lcdbench.sim.world import MAT_SOLID, World

    boxes = np.array([[10.0, 0.0, 0.0, thick / 2, 8.0, 0.0, 2.0, 0.4, mat],
                      [16.2, 0.0, 0.0, 0.15, 8.0, 0.0, 3.0, 0.4, MAT_SOLID]])
    world = World(boxes, np.zeros((0, 7)), np.zeros(3), np.full((4, 4), 0.3, np.float32), (-50.0, -50.0), 25.0)
    pose = np.eye(4)
    pose[2, 3] = C.SENSOR.mount_height_m
    p = LidarSim(world, C.SENSOR).scan(pose, np.random.default_rng(3))
    win = (np.abs(p[:, 1]) < 4.0) & (p[:, 2] > -1.4) & (p[:, 2] < 0.2)
    front = win & (p[:, 0] > 9.4) & (p[:, 0] < 11.5)
    behind = win & (p[:, 0] > 15.8) & (p[:, 0] < 16.6)
    return int(front.sum()), int(behind.sum())


def test_foliage_and_fences_return_partially() -> None:
    from lcdbench.sim.world import MAT_FENCE, MAT_SOLID, MAT_VEGETATION

    solid = _porous_scan(MAT_SOLID, 0.8)
    hedge = _porous_scan(MAT_VEGETATION, 0.8)
    fence = _porous_scan(MAT_FENCE, 0.06)
    assert solid[0] > 200 and solid[1] == 0  # a wall hides what stands behind it
    for front, behind in (hedge, fence):
        assert front > 0.15 * solid[0] and behind > 0.05 * solid[0]  # returns from both
    assert hedge[0] > fence[0] and fence[1] > hedge[1]  # a fence lets more through than a hedge
