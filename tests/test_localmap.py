"""LocalMapper: hits, free space along rays, the radius, the moving window, bad conf."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lcdbench.errors import ConfigError
from lcdbench.mapping import LocalMapper


def pose_at(x: float, y: float, z: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = [x, y, z]
    return T


def wall(x: float, y: tuple[float, float], z: tuple[float, float], step: float = 0.1) -> np.ndarray:
    """World points of the plane x = const, densely sampled."""
    yy, zz = np.meshgrid(np.arange(y[0], y[1], step), np.arange(z[0], z[1], step))
    return np.stack([np.full(yy.size, x), yy.ravel(), zz.ravel()], 1)


def scan(world: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World points seen from `pose`, as an (N, 4) float32 sensor-frame scan."""
    p = (world - pose[:3, 3]) @ pose[:3, :3]
    return np.hstack([p, np.zeros((len(p), 1))]).astype(np.float32)


def cells_of(world: np.ndarray, res: float) -> np.ndarray:
    """Centres of the unique cells holding `world` points."""
    k = np.unique(np.floor(world / res).astype(np.int64), axis=0)
    return (k + 0.5) * res


def test_hits_are_occupied_and_only_there():
    m = LocalMapper()
    w = wall(10.0, (-3, 3), (-1, 2))
    m.insert(scan(w, pose_at(0, 0)), pose_at(0, 0))
    keys = m.occupied_keys()
    expect = np.unique(np.floor(w / m.res).astype(np.int64), axis=0)
    assert {tuple(k) for k in keys} == {tuple(k) for k in expect}
    # one hit: log-odds of p_hit = 0.7
    assert np.allclose(m.log_odds_at(cells_of(w, m.res)), np.log(0.7 / 0.3), atol=1e-6)
    # the space between sensor and wall is now free (negative log-odds)
    between = np.array([[5.0, 0.2, 0.2], [8.0, -1.0, 0.5], [3.0, 0.5, 0.1]])
    assert (m.log_odds_at(between) < 0).all()


def test_without_free_space_only_hits_change():
    m = LocalMapper({"free_space": False})
    w = wall(10.0, (-3, 3), (-1, 2))
    m.insert(scan(w, pose_at(0, 0)), pose_at(0, 0))
    assert len(m.occupied_keys()) == len(cells_of(w, m.res))
    assert (m.grid >= 0).all()


def test_clamping_at_octomap_defaults():
    m = LocalMapper()
    w = wall(6.0, (-2, 2), (-1, 1))
    for _ in range(20):
        m.insert(scan(w, pose_at(0, 0)), pose_at(0, 0))
    lo = m.log_odds_at(cells_of(w, m.res))
    assert np.allclose(lo, np.log(0.97 / 0.03), atol=1e-5)
    assert m.log_odds_at(np.array([[3.0, 0.2, 0.2]]))[0] == pytest.approx(np.log(0.12 / 0.88), abs=1e-5)


def test_cell_seen_through_becomes_free():
    m = LocalMapper()
    near = wall(10.0, (-3, 3), (-1, 1.5))
    far = wall(20.0, (-12, 12), (-3, 4.5))
    m.insert(scan(near, pose_at(0, 0)), pose_at(0, 0))
    near_cells = cells_of(near, m.res)
    assert (m.log_odds_at(near_cells) > 0).all()
    # the near wall goes away; rays to the far wall pass through where it stood. One hit
    # (+0.85) needs three misses (-0.41 each) to turn free, as in OctoMap.
    for i in range(6):
        p = pose_at(0.05 * i, 0)
        m.insert(scan(far, p), p)
        lo = m.log_odds_at(near_cells)
        if i == 1:
            assert (lo > 0).all()  # two misses: still occupied
        if i == 2:
            assert (lo < 0).mean() > 0.95, f"only {(lo < 0).mean():.2f} of the cells seen through are free"
    assert (lo < 0).all()
    occupied = {tuple(k) for k in m.occupied_keys()}
    assert not occupied & {tuple(k) for k in np.floor(near_cells / m.res).astype(np.int64)}
    # and the far wall is occupied
    assert (m.log_odds_at(cells_of(far, m.res)) > 0).mean() > 0.99


def test_cells_beyond_the_radius_are_gone():
    m = LocalMapper({"radius_m": 20.0})
    w = wall(5.0, (-2, 2), (-1, 1))
    m.insert(scan(w, pose_at(0, 0)), pose_at(0, 0))
    assert len(m.occupied_keys())
    # drive 30 m away in small steps, seeing nothing
    for x in np.arange(-1.0, -30.0, -1.0):
        m.insert(np.zeros((0, 4), np.float32), pose_at(x, 0.5))
    assert len(m.occupied_keys()) == 0
    assert (m.log_odds_at(cells_of(w, m.res)) == 0).all()
    assert not m.grid.any()


def test_map_keeps_only_the_radius_and_moves_with_the_robot():
    m = LocalMapper({"radius_m": 15.0})
    rng = np.random.default_rng(0)
    world = rng.uniform([-40, -40, -2], [40, 40, 3], size=(20000, 3))
    for x in (0.0, 3.7, 8.2, 12.9):
        p = pose_at(x, 0.4 * x, 0.1 * x, yaw=0.3 * x)
        m.insert(scan(world, p), p)
        c = (m.occupied_keys() + 0.5) * m.res
        r = np.hypot(c[:, 0] - p[0, 3], c[:, 1] - p[1, 3])
        assert len(c) and r.max() <= 15.0
    # points inside the radius of the last pose are occupied where they were hit last
    p = pose_at(12.9, 0.4 * 12.9, 0.1 * 12.9, yaw=0.3 * 12.9)
    near = world[np.hypot(world[:, 0] - p[0, 3], world[:, 1] - p[1, 3]) < 14.0]
    near = near[np.abs(near[:, 2] - p[2, 3]) < 5]
    assert (m.log_odds_at(near) > 0).mean() > 0.6  # random points also shadow one another


def test_rotation_is_applied():
    m = LocalMapper()
    p = pose_at(2.0, 1.0, 0.5, yaw=np.pi / 2)
    # a point 10 m ahead of the sensor lies at world (2, 11) when facing +y
    m.insert(np.array([[10.0, 0.0, 0.0, 0.0]], np.float32), p)
    assert m.log_odds_at(np.array([[2.0, 11.0, 0.5]]))[0] > 0


def test_non_finite_points_are_ignored():
    m = LocalMapper()
    pts = np.array([[5.0, 0.0, 0.0, 0], [np.nan, 1.0, 0.0, 0], [6.0, np.inf, 0.0, 0]], np.float32)
    m.insert(pts, np.eye(4))
    assert [tuple(k) for k in m.occupied_keys()] == [(10, 0, 0)]


def test_bad_conf_is_a_config_error():
    with pytest.raises(ConfigError, match="unknown"):
        LocalMapper({"resolutoin_m": 0.2})
    with pytest.raises(ConfigError):
        LocalMapper({"prob_hit": 0.3})
    with pytest.raises(ConfigError):
        LocalMapper({"z_window_m": (1.0, 5.0)})
    with pytest.raises(ConfigError):
        LocalMapper().insert(np.zeros((5, 2), np.float32), np.eye(4))


def _kitti_velo_poses(kitti: Path, frames: list[int]) -> list[np.ndarray]:
    """LiDAR-to-world poses (world = the LiDAR frame of frame 0, z up) of KITTI 00 frames."""
    calib = {}
    for line in (kitti / "calib" / "calib_00-02.txt").read_text().splitlines():
        key, _, vals = line.partition(":")
        calib[key] = np.array(vals.split(), float)
    tr = np.vstack([calib["Tr"].reshape(3, 4), [0, 0, 0, 1]])
    cam = np.loadtxt(kitti / "poses" / "00.txt")
    out = []
    for f in frames:
        p = np.vstack([cam[f].reshape(3, 4), [0, 0, 0, 1]])
        out.append(np.linalg.inv(tr) @ p @ tr)
    return out


def test_occupied_cells_agree_with_real_octomap(kitti_root):
    """Same two real scans into pyoctomap and LocalMapper at 0.5 m: the occupied cells match."""
    pyoctomap = pytest.importorskip("pyoctomap")
    frames = [94, 95]
    poses = _kitti_velo_poses(kitti_root, frames)
    scans = [np.fromfile(kitti_root / "sequences" / "00" / "velodyne" / f"{f:06d}.bin", np.float32).reshape(-1, 4)
             for f in frames]
    m = LocalMapper()
    tree = pyoctomap.OcTree(m.res)
    for s, p in zip(scans, poses):
        tree.insertPointCloud(s[:, :3].astype(np.float64) @ p[:3, :3].T + p[:3, 3], p[:3, 3], max_range=-1.0)
        m.insert(s, p)
    ref = set()
    for leaf in tree.begin_leafs():
        if tree.isNodeOccupied(leaf):
            size = leaf.getSize()
            n = int(round(size / m.res))
            lo = np.floor((np.array(leaf.getCoordinate()) - size / 2) / m.res + 1e-6).astype(int)
            ref.update((lo[0] + i, lo[1] + j, lo[2] + k) for i in range(n) for j in range(n) for k in range(n))
    ref_keys = np.array(sorted(ref))
    c = (ref_keys + 0.5) * m.res
    sensor = poses[-1][:3, 3]
    z0, z1 = m.conf["z_window_m"]
    inside = (np.hypot(c[:, 0] - sensor[0], c[:, 1] - sensor[1]) <= m.radius) & (c[:, 2] - sensor[2] >= z0) \
        & (c[:, 2] - sensor[2] < z1 - m.res)
    ref = {tuple(k) for k in ref_keys[inside]}
    ours = {tuple(k) for k in m.occupied_keys()}
    jaccard = len(ref & ours) / len(ref | ours)
    assert len(ref) > 3000
    assert jaccard > 0.95, f"occupied cells: octomap {len(ref)}, ours {len(ours)}, jaccard {jaccard:.3f}"
