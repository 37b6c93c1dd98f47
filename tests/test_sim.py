"""The embedded simulator: split, trajectories, revisits, determinism, scan shape, identity."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from scipy.spatial import cKDTree

from lcdbench.datasets import sim as simds
from lcdbench.datasets.sim import SimDataset, SimSequence
from lcdbench.errors import ConfigError
from lcdbench.frames import pose_xy_yaw
from lcdbench.sim import config as C
from lcdbench.sim.scenario import procedural


@pytest.fixture(autouse=True)
def _no_scan_cache(monkeypatch: pytest.MonkeyPatch) -> None:
    """These tests check the simulator itself, not scans read back from the scan cache."""
    monkeypatch.setenv("LCDBENCH_SCAN_CACHE", "0")


def revisits(poses: np.ndarray, d: float = 5.0, exclude: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Per frame: whether an earlier frame (outside `exclude`) lies within d m on the ground
    plane, and whether the nearest such frame was driven in the same direction."""
    xyh = pose_xy_yaw(poses)
    tree = cKDTree(xyh[:, :2])
    has = np.zeros(len(poses), bool)
    same = np.zeros(len(poses), bool)
    for i in range(len(poses)):
        js = [j for j in tree.query_ball_point(xyh[i, :2], d) if j < i - exclude]
        if js:
            j = min(js, key=lambda j: np.linalg.norm(xyh[i, :2] - xyh[j, :2]))
            has[i] = True
            same[i] = abs(np.angle(np.exp(1j * (xyh[i, 2] - xyh[j, 2])))) < np.pi / 2
    return has, same


def test_split_and_lengths() -> None:
    ds = SimDataset()
    assert ds.sequences() == [f"{k:02d}" for k in range(11)]
    for s in ("00", "09", "10"):
        seq = ds.open(s)
        assert len(seq) == C.SEQUENCES[s].frames
        assert seq.poses.shape == (len(seq), 4, 4) and seq.poses.dtype == np.float64
        np.testing.assert_allclose(np.diff(seq.times), 1.0 / C.RATE_HZ)
    assert sum(C.SEQUENCES[s].frames for s in ("00", "09", "10")) == 2000


@pytest.mark.parametrize("seq", list(C.SEQUENCES))
def test_trajectory_is_driveable(seq: str) -> None:
    poses = procedural(seq).poses
    rot = poses[:, :3, :3]
    np.testing.assert_allclose(rot @ rot.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rot.shape), atol=1e-9)
    assert (poses[:, 2, 2] > 0.999).all()  # z up, gentle slope
    speed = np.linalg.norm(np.diff(poses[:, :2, 3], axis=0), axis=1) * C.RATE_HZ
    vmin, vmax = C.CITY.speed_mps
    assert speed.min() > vmin - 0.1 and speed.max() < vmax + 0.1
    yaw = pose_xy_yaw(poses)[:, 2]
    turn = np.abs(np.angle(np.exp(1j * np.diff(yaw))))
    assert turn.max() < 0.25  # no U-turns (< 2.5 rad/s)


def test_revisits_like_kitti() -> None:
    has, same = revisits(procedural("00").poses)
    assert has.sum() > 100 and same[has].mean() > 0.9  # 00: same-direction loops
    has, same = revisits(procedural("08").poses)
    assert has.sum() > 50 and (~same[has]).mean() > 0.9  # 08: opposite direction
    for s in ("09", "10"):
        assert revisits(procedural(s).poses)[0].sum() > 50  # the revisit protocol has positives
    assert revisits(procedural("01").poses)[0].sum() == 0


def test_identity_needs_no_scan() -> None:
    seq = SimDataset("frames=3").open("10")
    ident = seq.identity()
    assert seq._sim is None  # no world built, nothing cast
    assert ident == SimDataset("frames=3").open("10").identity()
    assert ident != SimDataset("frames=4").open("10").identity()
    assert ident != SimDataset("frames=3").open("09").identity()


def test_frames_option_is_a_prefix() -> None:
    short = SimDataset("frames=7").open("09")
    full = SimDataset().open("09")
    assert len(short) == 7
    np.testing.assert_array_equal(short.poses, full.poses[:7])
    assert np.array_equal(short.points(6), full.points(6))


def test_deterministic_under_random_access() -> None:
    seq = SimDataset("frames=4").open("09")
    a3, a0 = seq.points(3), seq.points(0)
    simds._CASTERS.clear()  # a fresh world and scene
    seq2 = SimDataset("frames=4").open("09")
    assert np.array_equal(seq2.points(0), a0)
    assert np.array_equal(seq2.points(3), a3)
    assert np.array_equal(seq2.points(-1), a3)
    assert not np.array_equal(a0[:1000], a3[:1000])


def test_scan_looks_like_an_hdl64() -> None:
    seq = SimDataset("frames=2").open("00")
    p = seq.points(1)
    assert p.dtype == np.float32 and p.ndim == 2 and p.shape[1] == 4
    assert 80_000 < len(p) < 128_000
    assert np.isfinite(p).all()
    r = np.linalg.norm(p[:, :3], axis=1)
    assert r.min() >= C.SENSOR.min_range_m - 0.1 and r.max() <= C.SENSOR.max_range_m + 0.1
    el = np.degrees(np.arcsin(p[:, 2] / r))
    assert el.max() < 2.2 and el.min() > -25.0
    assert 0.0 <= p[:, 3].min() and p[:, 3].max() <= 0.99
    ground = np.abs(p[:, 2] + C.SENSOR.mount_height_m) < 0.1
    assert 0.25 < ground.mean() < 0.8  # KITTI scans are ~45% ground
    assert (p[~ground, 2] > 0.5).mean() > 0.02  # and something taller than the car around


def _occupancy(points: np.ndarray, pose: np.ndarray | None = None, res: float = 0.5) -> set:
    xyz = points[:, :3].astype(np.float64)
    keep = (xyz[:, 2] > -1.2) & (np.linalg.norm(xyz[:, :2], axis=1) < 30)
    xyz = xyz[keep]
    if pose is not None:
        xyz = xyz @ pose[:3, :3].T + pose[:3, 3]
    return set(map(tuple, np.floor(xyz[:, :2] / res).astype(np.int64)))


def _iou(a: set, b: set) -> float:
    return len(a & b) / max(1, len(a | b))


def test_same_place_same_look_different_places_differ() -> None:
    seq = SimDataset().open("00")
    has, same = revisits(seq.poses, d=1.5)
    i = int(np.flatnonzero(has & same)[10])
    xy = seq.poses[:, :2, 3]
    d = np.linalg.norm(xy[: i - 50] - xy[i], axis=1)
    j = int(np.argmin(d))
    revisit = _iou(_occupancy(seq.points(i), seq.poses[i]), _occupancy(seq.points(j), seq.poses[j]))
    elsewhere = int(np.argmax(np.linalg.norm(xy - xy[i], axis=1)))
    other = _iou(_occupancy(seq.points(i)), _occupancy(seq.points(elsewhere)))
    assert revisit > 0.5  # the same place, seen from another lane position, parked cars changed
    assert other < 0.2


def test_pickles_without_its_scene() -> None:
    seq = SimDataset("frames=2").open("10")
    seq.points(0)
    back = pickle.loads(pickle.dumps(seq))
    assert isinstance(back, SimSequence) and back._sim is None
    assert np.array_equal(back.points(0), seq.points(0))


@pytest.mark.parametrize("arg", ["bogus=1", "frames=x", "frames=0", "frames"])
def test_bad_options(arg: str) -> None:
    with pytest.raises(ConfigError):
        SimDataset(arg)


def test_unknown_sequence() -> None:
    with pytest.raises(ConfigError, match="11"):
        SimDataset().open("11")


def test_thread_safe() -> None:
    from concurrent.futures import ThreadPoolExecutor

    seq = SimDataset("frames=4").open("10")
    ref = [seq.points(i) for i in range(4)]
    with ThreadPoolExecutor(2) as ex:
        got = list(ex.map(seq.points, [3, 2, 1, 0, 3, 2, 1, 0]))
    assert all(np.array_equal(g, ref[i]) for g, i in zip(got, [3, 2, 1, 0, 3, 2, 1, 0]))
