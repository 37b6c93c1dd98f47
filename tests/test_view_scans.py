"""Scans taken at the perturbed viewpoint: simulated on the simulator, virtual on recorded data."""

from __future__ import annotations

import numpy as np
import pytest

from lcdbench.datasets import scan_cache
from lcdbench.descriptor import Descriptor
from lcdbench.datasets.sim import SimDataset
from lcdbench.frames import HeadSequence, pose_xy_yaw
from lcdbench.mapping.build import scan_batch
from lcdbench.mapping.extract import scan_to_view
from lcdbench.mapping.view_scans import ViewScans, moved_pose, scan_simulator, scan_source
from lcdbench.mapping.virtual_scan import BeamGeometry, virtual_scan
from lcdbench.maps import MapBatch
from worlds import PosedSequence


@pytest.fixture(scope="module")
def sim3():
    return HeadSequence(SimDataset().open("00"), 3)


def test_moved_pose_stands_at_the_viewpoint_with_the_true_height_roll_and_pitch() -> None:
    c, s = np.cos(0.3), np.sin(0.3)
    tilt = np.array([[1, 0, 0], [0, np.cos(0.05), -np.sin(0.05)], [0, np.sin(0.05), np.cos(0.05)]])
    pose = np.eye(4)
    pose[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ tilt
    pose[:3, 3] = (5.0, -2.0, 1.7)
    true = pose_xy_yaw(pose[None])[0]
    vp = np.array([8.0, 1.0, -1.2])
    got = moved_pose(pose, true, vp)
    np.testing.assert_allclose(pose_xy_yaw(got[None])[0], vp, atol=1e-12)
    assert got[2, 3] == pose[2, 3]
    # relative to its heading the sensor is tilted as before
    def level(p, yaw):
        cy, sy = np.cos(yaw), np.sin(yaw)
        return np.array([[cy, sy, 0], [-sy, cy, 0], [0, 0, 1]]) @ p[:3, :3]
    np.testing.assert_allclose(level(got, vp[2]), level(pose, true[2]), atol=1e-12)


def test_a_scan_at_the_perturbed_viewpoint_is_simulated_there_not_the_moved_original(sim3, monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("LCDBENCH_CACHE", str(tmp_path))
    i = 1
    xy = pose_xy_yaw(sim3.poses)
    q = xy.copy()
    q[:, :2] += (4.0, -3.0)
    q[:, 2] += 0.6
    out, _ = scan_batch(sim3, range(3), {"ref": xy, "query": q}, sensor_at={"query": q})
    got = out["query"].frame_scan(i)
    at = moved_pose(sim3.poses[i], xy[i], q[i])
    direct = scan_to_view(sim3.base.simulate_at(i, at), at, q[i], sim3.poses[i, 2, 3])
    np.testing.assert_array_equal(got, direct)  # a direct simulation at that pose
    moved = scan_to_view(sim3.points(i), sim3.poses[i], q[i], sim3.poses[i, 2, 3])
    assert len(got) != len(moved) or not np.allclose(got, moved, atol=0.05)
    # the reference set still sees the frame's own scan
    np.testing.assert_array_equal(out["ref"].frame_scan(i), scan_to_view(sim3.points(i), sim3.poses[i], xy[i],
                                                                           sim3.poses[i, 2, 3]))
    # cached beside the frame's own scan, keyed by the pose, and read back the same
    entries = sorted(p.name for p in (tmp_path / "scans").rglob("*.npz"))
    assert "000001.npz" in entries and any(e.startswith("000001-") for e in entries)
    again, _ = scan_batch(sim3, range(i, i + 1), {"query": q}, sensor_at={"query": q})
    np.testing.assert_array_equal(again["query"].frame_scan(0), got)


def test_a_scan_simulated_at_the_true_pose_is_the_frame_own_scan(sim3, monkeypatch) -> None:
    monkeypatch.setenv(scan_cache.ENV_SWITCH, "0")
    np.testing.assert_array_equal(sim3.base.points_at(2, sim3.poses[2]), sim3.base.simulate(2))
    assert scan_source(sim3) == "simulated"
    # wrappers that slice the frames map them to the reader's
    from lcdbench.frames import SlicedSequence

    sliced = SlicedSequence(sim3.base, slice(1, 3))
    np.testing.assert_array_equal(scan_simulator(sliced)(1, sim3.poses[2]), sim3.base.simulate(2))


def _wall(x: float, y0: float, y1: float, z0: float, z1: float, step: float) -> np.ndarray:
    y, z = np.meshgrid(np.arange(y0, y1, step), np.arange(z0, z1, step), indexing="ij")
    return np.c_[np.full(y.size, x), y.ravel(), z.ravel(), np.full(y.size, 0.5)]


def _beams(rows: int = 32, cols: int = 720) -> BeamGeometry:
    return BeamGeometry(np.linspace(np.radians(-25), np.radians(15), rows + 1), cols, 1.0, 100.0)


def test_a_virtual_scan_drops_a_wall_hidden_behind_a_nearer_one() -> None:
    near = _wall(10.0, -3.0, 3.0, -1.5, 3.0, 0.05)        # 6 m wide, 10 m ahead
    far = _wall(20.0, -12.0, 12.0, -1.5, 3.0, 0.05)       # 24 m wide, 20 m ahead
    pose = np.eye(4)
    got = virtual_scan(np.r_[near, far], pose, _beams())
    at_far = got[np.abs(got[:, 0] - 20.0) < 0.01]
    at_near = got[np.abs(got[:, 0] - 10.0) < 0.01]
    assert len(at_near) > 100 and len(at_far) > 100
    # the far wall shows only where the near one does not hide it: |y| / 20 > 3 / 10
    slope = np.abs(at_far[:, 1]) / 20.0
    assert slope.min() >= 0.3 - 0.01
    assert (slope > 0.3 + 0.05).sum() > 100
    # one return per pixel: never more points than pixels
    assert len(got) <= 32 * 720
    np.testing.assert_array_equal(got[:, 3], 0.5)
    # from a viewpoint beside the near wall the far wall behind it shows again
    side = np.eye(4)
    side[1, 3] = 8.0
    seen = virtual_scan(np.r_[near, far], side, _beams())
    behind = seen[(np.abs(seen[:, 0] - 20.0) < 0.01) & (np.abs(seen[:, 1] + 8.0) < 1.0)]
    assert len(behind) > 10


def test_a_sparse_near_wall_still_hides_what_stands_behind_it() -> None:
    """Points 5 cm apart on a wall 3 m ahead are two pixels apart at 720 columns: each stands
    for a 10 cm patch, so the far wall does not show through the gaps between them."""
    near = _wall(3.0, -1.0, 1.0, -0.5, 0.5, 0.05)
    far = _wall(20.0, -12.0, 12.0, -3.0, 3.0, 0.05)
    got = virtual_scan(np.r_[near, far], np.eye(4), _beams())
    at_far = got[np.abs(got[:, 0] - 20.0) < 0.01]
    behind = (np.abs(at_far[:, 1]) < 20.0 * 0.9 / 3.0) & (np.abs(at_far[:, 2]) < 20.0 * 0.4 / 3.0)
    assert behind.sum() == 0 and len(at_far) > 100
    assert len(virtual_scan(np.r_[near, far], np.eye(4), _beams(), point_size_m=0.01)) > len(got)  # no splat: gaps


def test_a_virtual_scan_keeps_the_nearest_point_of_a_pixel() -> None:
    pts = np.array([[10.0, 0.0, 0.0, 1.0], [10.5, 0.0, 0.0, 2.0], [-7.0, 0.0, 0.0, 3.0]])
    got = virtual_scan(pts, np.eye(4), _beams())
    np.testing.assert_allclose(got, [[10.0, 0.0, 0.0, 1.0], [-7.0, 0.0, 0.0, 3.0]], atol=1e-6)


def test_recorded_data_get_virtual_scans_of_the_accumulated_map() -> None:
    rng = np.random.default_rng(0)
    poses = np.stack([np.eye(4)] * 3)
    poses[:, 0, 3] = [0.0, 1.0, 2.0]

    el = np.radians(np.linspace(-24.0, 2.0, 64))
    az = np.radians(np.arange(-180.0, 180.0, 0.25))
    e, a = np.meshgrid(el, az, indexing="ij")
    rays = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)
    walls = [(15.0, -4.0, 4.0), (30.0, -20.0, 20.0)]  # x, y from, y to (world), z in [-1.5, 3]

    class Walls(PosedSequence):
        """A 64-beam sensor facing two walls: the nearer hides part of the farther."""

        def points(self, i: int) -> np.ndarray:
            o = poses[i, :3, 3]
            t = np.full(len(rays), np.inf)
            for x, y0, y1 in walls:
                with np.errstate(divide="ignore", invalid="ignore"):
                    ti = (x - o[0]) / rays[:, 0]
                hit = o + rays * ti[:, None]
                ok = (ti > 0) & (hit[:, 1] >= y0) & (hit[:, 1] <= y1) & (hit[:, 2] >= -1.5) & (hit[:, 2] <= 3.0)
                t = np.where(ok & (ti < t), ti, t)
            keep = np.isfinite(t)
            pts = rays[keep] * t[keep, None]
            return np.c_[pts, rng.uniform(0, 1, len(pts))].astype(np.float32)

        def identity(self) -> str:
            return "walls"

    seq = Walls("walls", poses)
    xy = pose_xy_yaw(poses)
    q = xy + [0.0, 6.0, 0.0]
    scans = ViewScans(seq, {"query": q}, {"query": q})
    assert scans.source == "virtual" and scan_source(seq) == "virtual"
    out, _ = scans.batch(range(3))
    got = out["query"].frame_scan(2)
    # in the query's frame (6 m to the left) the near wall spans y / x in [-10 / 13, -2 / 13]:
    # the far wall (x = 28) shows outside that span only
    near = got[np.abs(got[:, 0] - 13.0) < 0.2]
    far = got[np.abs(got[:, 0] - 28.0) < 0.2]
    assert len(near) > 50 and len(far) > 50
    slope = far[:, 1] / 28.0
    assert not ((slope > -10.0 / 13.0 + 0.02) & (slope < -2.0 / 13.0 - 0.02)).any()
    assert (slope > -2.0 / 13.0 + 0.05).sum() > 50
    # the moved original would have kept the hidden part
    moved = scan_to_view(seq.points(2), poses[2], q[2], poses[2, 2, 3])
    mslope = moved[np.abs(moved[:, 0] - 28.0) < 0.2, 1] / 28.0
    assert ((mslope > -10.0 / 13.0 + 0.02) & (mslope < -2.0 / 13.0 - 0.02)).sum() > 50


class _ScanStats(Descriptor):
    """A scan descriptor: the scan's size and mean point."""

    name = "test-scan-stats"
    inputs = ("scan",)

    def _describe(self, maps: MapBatch) -> np.ndarray:
        return np.stack([np.r_[len(s := maps.frame_scan(k)), s[:, :3].mean(0)] for k in range(len(maps))])


def test_the_engine_describes_queries_from_scans_taken_at_their_viewpoints(sim3) -> None:
    from lcdbench.pipeline import sequence_distances
    from lcdbench.protocol import load_protocol

    proto = load_protocol("T10_R1.5")
    d = _ScanStats()
    sd = sequence_distances(sim3, proto, d)
    assert sd.query_scan == "simulated"
    xy = pose_xy_yaw(sim3.poses)
    q = proto.query_viewpoints(xy, sim3.id)
    want = []
    for i in range(3):
        at = moved_pose(sim3.poses[i], xy[i], q[i])
        want.append(scan_to_view(sim3.base.points_at(i, at), at, q[i], sim3.poses[i, 2, 3]))
    ref = d.describe(MapBatch.from_scans(*[scan_to_view(sim3.points(i), sim3.poses[i], xy[i], sim3.poses[i, 2, 3])
                                           for i in range(3)]))
    np.testing.assert_allclose(sd.dist, d.distance(d.describe(MapBatch.from_scans(*want)), ref), rtol=1e-6)
    assert sequence_distances(sim3, load_protocol("T0_R0"), d).query_scan == "own"


def test_a_run_records_where_its_query_scans_came_from(tmp_path) -> None:
    import json

    from lcdbench.pipeline import RunConfig, run
    from lcdbench.protocol import load_protocol

    res = run(RunConfig(descriptor="scancontext", protocol=load_protocol("T1_R1"), sequences=("00",), frames=3,
                        matcher="nearest"), tmp_path / "r")
    assert res.info["query_scans"] == {"00": "simulated"}
    assert json.loads((tmp_path / "r" / "result.json").read_text())["query_scans"] == {"00": "simulated"}
    maps = run(RunConfig(descriptor="sad", protocol=load_protocol("T1_R1"), sequences=("00",), frames=3,
                         matcher="nearest"), tmp_path / "m")
    assert "query_scans" not in maps.info  # map descriptors are unchanged
