"""The KITTI odometry reader and writer: round trip through the simulator, real KITTI bytes and
poses, and one-line errors for bad input."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial import cKDTree

from lcdbench.cli import cli
from lcdbench.datasets.kitti import (
    SIM_CALIB, KittiDataset, camera_to_lidar, lidar_to_camera, read_bin, read_calib, read_poses,
    write_calib, write_sequence,
)
from lcdbench.datasets.sim import SimDataset
from lcdbench.errors import DataError
from lcdbench.registry import create_dataset

REAL_FRAMES = (94, 95, 198, 199)


# -- round trip ---------------------------------------------------------------------------
def test_round_trip_sim_to_kitti(tmp_path: Path) -> None:
    sim = SimDataset("frames=3").open("10")
    write_sequence(tmp_path, "10", sim, show_progress=False)
    assert sorted(p.name for p in (tmp_path / "sequences/10/velodyne").iterdir()) == [
        "000000.bin", "000001.bin", "000002.bin"]
    back = create_dataset(f"kitti:{tmp_path}").open("10")
    assert len(back) == 3
    for i in range(3):
        assert np.array_equal(back.points(i), sim.points(i))
    np.testing.assert_allclose(back.poses, sim.poses, rtol=0, atol=1e-9)
    np.testing.assert_allclose(back.times, sim.times, atol=1e-9)
    assert back.dropped_points == 0
    # Camera-frame poses: the camera looks along the LiDAR's x axis (z forward in the camera),
    # expressed in the camera-aligned world (the LiDAR world turned by Tr).
    cam = read_poses(tmp_path / "poses/10.txt")
    tr = SIM_CALIB["Tr"][:, :3]
    np.testing.assert_allclose(cam[:, :3, 2], sim.poses[:, :3, 0] @ tr.T, atol=1e-9)


def test_identity_changes_with_files(tmp_path: Path) -> None:
    write_sequence(tmp_path, "10", SimDataset("frames=2").open("10"), show_progress=False)
    seq = KittiDataset(str(tmp_path)).open("10")
    first = seq.identity()
    assert first == KittiDataset(str(tmp_path)).open("10").identity()
    f = tmp_path / "sequences/10/velodyne/000001.bin"
    f.write_bytes(f.read_bytes()[:-16])
    assert KittiDataset(str(tmp_path)).open("10").identity() != first


def test_cli_simulate_writes_kitti_layout(tmp_path: Path) -> None:
    res = CliRunner().invoke(cli, ["simulate", "--sequence", "09", "--frames", "2", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert "SIMULATED" in res.output
    for rel in ("sequences/09/velodyne/000000.bin", "sequences/09/velodyne/000001.bin",
                "sequences/09/calib.txt", "sequences/09/times.txt", "poses/09.txt"):
        assert (tmp_path / rel).is_file(), rel
    cal = read_calib(tmp_path / "sequences/09/calib.txt")
    assert set(cal) >= {"P0", "P1", "P2", "P3", "Tr"}
    assert len(read_poses(tmp_path / "poses/09.txt")) == 2


def test_cli_simulate_along_poses_file(tmp_path: Path) -> None:
    """--poses: camera poses through Tr; the written poses keep the route's ground positions."""
    lidar = np.tile(np.eye(4), (40, 1, 1))
    lidar[:, 0, 3] = np.arange(40) * 0.8  # 8 m/s along x
    lidar[:, 2, 3] = 1.73
    cal = dict(SIM_CALIB)
    cal["Tr"] = np.array([[0.0, -1, 0, 0.1], [0, 0, -1, -0.05], [1, 0, 0, -0.3]])
    write_calib(tmp_path / "calib.txt", cal)
    cam = lidar_to_camera(lidar, cal["Tr"])
    (tmp_path / "route.txt").write_text("".join(" ".join(f"{v:.12e}" for v in p[:3].ravel()) + "\n" for p in cam))
    out = tmp_path / "out"
    res = CliRunner().invoke(cli, ["simulate", "--poses", str(tmp_path / "route.txt"), "--calib",
                                   str(tmp_path / "calib.txt"), "--sequence", "05", "--frames", "2", "--out", str(out)])
    assert res.exit_code == 0, res.output
    seq = KittiDataset(str(out)).open("05")
    assert len(seq) == 2
    np.testing.assert_allclose(seq.poses[:, :2, 3], lidar[:2, :2, 3], atol=1e-6)
    np.testing.assert_allclose(read_calib(out / "sequences/05/calib.txt")["Tr"], cal["Tr"])
    assert len(seq.points(1)) > 50_000


# -- real KITTI ---------------------------------------------------------------------------
def _real_layout(kitti: Path, root: Path) -> Path:
    """A tiny KITTI layout in root: the 4 real scans as frames 0-3 with their poses and times
    (symlinks and copies under tmp_path only, never into the repository)."""
    vel = root / "sequences/00/velodyne"
    vel.mkdir(parents=True)
    for k, f in enumerate(REAL_FRAMES):
        os.symlink(kitti / f"sequences/00/velodyne/{f:06d}.bin", vel / f"{k:06d}.bin")
    shutil.copy(kitti / "calib/calib_00-02.txt", root / "sequences/00/calib.txt")
    poses = (kitti / "poses/00.txt").read_text().splitlines()
    times = (kitti / "times/00.txt").read_text().splitlines()
    (root / "poses").mkdir()
    (root / "poses/00.txt").write_text("".join(poses[f] + "\n" for f in REAL_FRAMES))
    (root / "sequences/00/times.txt").write_text("".join(times[f] + "\n" for f in REAL_FRAMES))
    return root


def test_real_kitti_bytes(kitti_root: Path, tmp_path: Path) -> None:
    seq = KittiDataset(str(_real_layout(kitti_root, tmp_path))).open("00")
    assert len(seq) == 4
    raw = np.fromfile(kitti_root / "sequences/00/velodyne/000094.bin", dtype=np.float32).reshape(-1, 4)
    p = seq.points(0)
    assert p.shape == (121618, 4) and p.dtype == np.float32
    assert np.array_equal(p, raw)
    assert 0.0 <= p[:, 3].min() and p[:, 3].max() <= 1.0
    # The LiDAR sits 1.73 m above the road.
    assert np.median(p[p[:, 2] < -1.4, 2]) == pytest.approx(-1.73, abs=0.1)


def test_real_poses_are_z_up_lidar_poses(kitti_root: Path) -> None:
    cam = read_poses(kitti_root / "poses/00.txt")
    lidar = camera_to_lidar(cam, read_calib(kitti_root / "calib/calib_00-02.txt")["Tr"])
    assert len(lidar) == 4541
    assert lidar[:, 2, 2].min() > 0.99  # z up everywhere
    # Ground-plane distances equal the camera's x-z distances.
    i, j = np.array([0, 100, 2000, 4000]), np.array([3000, 1500, 4540, 10])
    d_cam = np.linalg.norm(cam[i][:, [0, 2], 3] - cam[j][:, [0, 2], 3], axis=1)
    d_lidar = np.linalg.norm(lidar[i, :2, 3] - lidar[j, :2, 3], axis=1)
    np.testing.assert_allclose(d_lidar, d_cam, rtol=0.01, atol=1.0)
    # The README's check: about 800 frames of 00 have an earlier frame within 5 m (not the last 50).
    tree = cKDTree(lidar[:, :2, 3])
    loops = sum(any(k < i - 50 for k in tree.query_ball_point(p, 5.0)) for i, p in enumerate(lidar[:, :2, 3]))
    assert 700 < loops < 900
    np.testing.assert_allclose(lidar_to_camera(lidar, read_calib(kitti_root / "calib/calib_00-02.txt")["Tr"]),
                               cam, atol=1e-9)


def _overlap(seq, a: int, b: int) -> float:
    """Fraction of scan b's points (every 5th) within 0.3 m of scan a's, both in the world."""
    def world(i: int) -> np.ndarray:
        p = seq.points(i)[:, :3].astype(np.float64)
        return p @ seq.poses[i][:3, :3].T + seq.poses[i][:3, 3]

    return float((cKDTree(world(a)).query(world(b)[::5])[0] < 0.3).mean())


def test_real_scans_register_with_real_poses(kitti_root: Path, tmp_path: Path) -> None:
    seq = KittiDataset(str(_real_layout(kitti_root, tmp_path))).open("00")
    near = _overlap(seq, 0, 1)  # frames 94 and 95: consecutive
    far = _overlap(seq, 0, 2)  # frames 94 and 198: another place
    assert near > 0.8
    assert far < 0.1
    assert _overlap(seq, 2, 3) > 0.8  # 198 and 199


# -- bad input ----------------------------------------------------------------------------
@pytest.fixture
def layout(tmp_path: Path) -> Path:
    write_sequence(tmp_path, "00", SimDataset("frames=2").open("10"), show_progress=False)
    return tmp_path


def test_truncated_scan(layout: Path) -> None:
    f = layout / "sequences/00/velodyne/000001.bin"
    f.write_bytes(f.read_bytes()[:-5])
    seq = KittiDataset(str(layout)).open("00")
    seq.points(0)
    with pytest.raises(DataError, match=r"000001\.bin.*multiple of 16"):
        seq.points(1)


@pytest.mark.parametrize("missing,what", [
    ("sequences/00/calib.txt", "calib.txt"), ("poses/00.txt", "00.txt"), ("sequences/00/times.txt", "times.txt"),
])
def test_missing_files(layout: Path, missing: str, what: str) -> None:
    (layout / missing).unlink()
    with pytest.raises(DataError, match=what):
        KittiDataset(str(layout)).open("00")


def test_poses_count_mismatch(layout: Path) -> None:
    p = layout / "poses/00.txt"
    p.write_text(p.read_text() + p.read_text().splitlines()[0] + "\n")
    with pytest.raises(DataError, match=r"00\.txt: 3 poses but 2 scans"):
        KittiDataset(str(layout)).open("00")


def test_times_count_mismatch(layout: Path) -> None:
    (layout / "sequences/00/times.txt").write_text("0.0\n")
    with pytest.raises(DataError, match="times.txt: 1 timestamps but 2 scans"):
        KittiDataset(str(layout)).open("00")


@pytest.mark.parametrize("text,match", [("P0: 1 2 3\n", "expected 12 numbers"), ("P0: 1 2 x\n", "not a list of numbers"),
                                        ("P0: " + " ".join(["0"] * 12) + "\n", "no 'Tr'")])
def test_bad_calib(layout: Path, text: str, match: str) -> None:
    (layout / "sequences/00/calib.txt").write_text(text)
    with pytest.raises(DataError, match=match):
        KittiDataset(str(layout)).open("00")


def test_bad_poses_line(layout: Path) -> None:
    (layout / "poses/00.txt").write_text("1 0 0 0 0 1 0 0 0 0 1\n" * 2)
    with pytest.raises(DataError, match=r"00\.txt:1: expected 12 numbers"):
        KittiDataset(str(layout)).open("00")


def test_non_finite_points_dropped_and_counted(layout: Path, caplog: pytest.LogCaptureFixture) -> None:
    f = layout / "sequences/00/velodyne/000000.bin"
    pts = np.fromfile(f, dtype=np.float32).reshape(-1, 4)
    pts[[3, 10, 11], 0] = np.nan
    pts[20, 2] = np.inf
    pts.tofile(f)
    seq = KittiDataset(str(layout)).open("00")
    with caplog.at_level("WARNING"):
        got = seq.points(0)
    assert len(got) == len(pts) - 4 and np.isfinite(got).all()
    assert seq.dropped_points == 4 and seq.dropped_by_frame == {0: 4}
    seq.points(0)
    assert seq.dropped_points == 4  # counted once per frame
    assert "dropped 4 non-finite points" in caplog.text


def test_empty_scan(layout: Path) -> None:
    (layout / "sequences/00/velodyne/000001.bin").write_bytes(b"")
    got = KittiDataset(str(layout)).open("00").points(1)
    assert got.shape == (0, 4) and got.dtype == np.float32


def test_read_bin_missing(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="nope.bin"):
        read_bin(tmp_path / "nope.bin")


def test_bad_root(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="sequences"):
        KittiDataset(str(tmp_path))
    with pytest.raises(DataError, match="kitti:ROOT"):
        KittiDataset(None)
    (tmp_path / "sequences/07").mkdir(parents=True)
    with pytest.raises(DataError, match="velodyne"):
        KittiDataset(str(tmp_path)).open("07")


def test_cli_one_line_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2 3\n")
    res = CliRunner().invoke(cli, ["simulate", "--poses", str(bad), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "bad.txt:1" in lines[0]


def test_rewrite_shorter_leaves_no_stale_scans(tmp_path: Path) -> None:
    sim = SimDataset("frames=3").open("10")
    write_sequence(tmp_path, "10", sim, show_progress=False)
    write_sequence(tmp_path, "10", sim, frames=2, show_progress=False)
    seq = KittiDataset(str(tmp_path)).open("10")  # would fail on a count mismatch
    assert len(seq) == 2


def test_dropped_points_are_counted_in_result_json(layout: Path, tmp_path: Path, monkeypatch) -> None:
    import json

    from lcdbench.pipeline import RunConfig, run
    from lcdbench.protocol import load_protocol

    monkeypatch.setenv("LCDBENCH_CACHE", str(tmp_path / "cache"))
    f = layout / "sequences/00/velodyne/000001.bin"
    pts = np.fromfile(f, dtype=np.float32).reshape(-1, 4)
    pts[[1, 2, 5], 1] = np.nan
    pts.tofile(f)
    cfg = RunConfig(descriptor="sad", protocol=load_protocol("T0_R0"), dataset=f"kitti:{layout}", sequences=("00",),
                    matcher="nearest")
    run(cfg, tmp_path / "run")
    data = json.loads((tmp_path / "run" / "result.json").read_text())
    assert data["dropped_points"] == {"00": 3}
    # from the cache (no scan read) the count is still the one of the pass that built the maps
    run(cfg, tmp_path / "run2")
    assert json.loads((tmp_path / "run2" / "result.json").read_text())["dropped_points"] == {"00": 3}
