"""The field's datasets by name (mulran, nclt, kitti360, kitti-raw, boreas, newer-college, helipr)
on fixtures written at test time in each dataset's own layout (tests/field_layouts.py): a run on
each equals the KITTI-layout run on the same frames, and broken layouts are one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from field_layouts import WRITERS, rebased
from recordings import Frames, kitti_layout, same_numbers, sim_frames

from lcdbench import registry
from lcdbench.cli import cli
from lcdbench.errors import ConfigError, DataError
from lcdbench.pipeline import RunConfig, run
from lcdbench.protocol import load_protocol

pytest.importorskip("kiss_icp")

FRAMES = 20
PROTOCOL = "T10_R1.5"  # on 20 frames some matches fail, so every metric is defined
#: How close each reader's poses come to the frames' (kiss-icp keeps NCLT's and Boreas's as float32;
#: the Newer College extrinsic is float32 in kiss-icp).
POSE_ATOL = {"nclt": 1e-5, "boreas": 1e-5, "newer-college": 1e-5}


@pytest.fixture(scope="module")
def frames() -> Frames:
    return rebased(sim_frames(FRAMES))


@pytest.fixture(scope="module")
def few(frames: Frames) -> Frames:
    """Six frames of 3000 points, for the error tests."""
    return Frames("00", [s[:3000].copy() for s in frames.scans[:6]], frames.poses[:6], frames.times[:6])


def _run(spec: str, out: Path):
    cfg = RunConfig(descriptor="sad", protocol=load_protocol(PROTOCOL), dataset=spec, sequences=("00",), matcher="nearest")
    return run(cfg, out)


@pytest.mark.parametrize("name", sorted(WRITERS))
def test_run_equals_the_kitti_layout_run(name: str, frames: Frames, tmp_path: Path) -> None:
    from lcdbench.frames import pose_xy_yaw
    from lcdbench.mapping import extract_maps

    spec, scans = WRITERS[name](tmp_path / name, frames)
    seq = registry.create_dataset(spec).open("00")
    assert len(seq) == FRAMES and seq.notes["unposed_scans"] == 0 and seq.notes["scans"] == FRAMES
    np.testing.assert_allclose(seq.poses, frames.poses, atol=POSE_ATOL.get(name, 1e-8))
    np.testing.assert_allclose(np.diff(seq.times), np.diff(frames.times), atol=1e-6)
    for i in (0, FRAMES - 1):
        np.testing.assert_array_equal(seq.points(i), scans[i])
    # the same frames (the reader's poses, to the last bit) in the KITTI layout
    kroot = kitti_layout(tmp_path / "kitti", Frames("00", scans, seq.poses.copy(), frames.times))
    ref = _run(f"kitti:{kroot}", tmp_path / "ref")
    got = _run(spec, tmp_path / "run")
    same_numbers(got, ref)
    assert got.info["simulated"] is False
    assert got.info["dataset_notes"]["00"]["pose_source"] == seq.notes["pose_source"]
    sad = registry.create("descriptor", "sad")
    b = registry.create_dataset(f"kitti:{kroot}").open("00")
    ma = extract_maps(seq, {"ref": pose_xy_yaw(seq.poses)}, sad.map_spec, sad.inputs, None)["ref"]
    mb = extract_maps(b, {"ref": pose_xy_yaw(b.poses)}, sad.map_spec, sad.inputs, None)["ref"]
    np.testing.assert_array_equal(ma.top_view, mb.top_view)


def _cli(spec: str, out: Path):
    return CliRunner().invoke(cli, ["run", "-d", "sad", "-p", "T1_R1", "--dataset", spec, "-s", "00", "-o", str(out)])


def _cut(path: Path, n: int = 1) -> None:
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:-n]))


def _third_scan(root: Path, pattern: str) -> Path:
    return sorted(root.rglob(pattern))[2]


#: (dataset, damage, message): a damaged layout and the error it must give.
DAMAGES = [
    ("mulran", lambda r: (r / "00" / "global_pose.csv").unlink(), "global_pose.csv: missing MulRan poses file"),
    ("mulran", lambda r: _shift_csv(r / "00" / "global_pose.csv", 10**10), "poses do not cover the scans: 0 of 6"),
    ("mulran", lambda r: _truncate(_third_scan(r, "*.bin"), 15), "is not a multiple of 16 (truncated scan?)"),
    ("nclt", lambda r: (r / "ground_truth" / "groundtruth_00.csv").unlink(), "groundtruth_00.csv: missing NCLT ground-truth"),
    ("nclt", lambda r: _cut(r / "ground_truth" / "groundtruth_00.csv", 6), "poses do not cover the scans: 2 of 6"),
    ("nclt", lambda r: _truncate(_third_scan(r, "*.bin"), 7), "is not a multiple of 8 (truncated scan?)"),
    ("kitti360", lambda r: (r / "calibration" / "calib_cam_to_velo.txt").unlink(), "calib_cam_to_velo.txt: missing"),
    ("kitti360", lambda r: _drop_last_scan(r), "frame 5 has a pose but no scan"),
    ("kitti360", lambda r: _cut(r / "data_3d_raw" / "00" / "velodyne_points" / "timestamps.txt"), "5 timestamps but 6 scans"),
    ("kitti-raw", lambda r: sorted(r.rglob("oxts/data/*.txt"))[-1].unlink(), "5 OXTS packets but 6 scans"),
    ("kitti-raw", lambda r: (r / "2011_10_03" / "calib_imu_to_velo.txt").unlink(), "calib_imu_to_velo.txt: missing"),
    ("boreas", lambda r: _cut(r / "00" / "applanix" / "lidar_poses.csv"), "5 poses but 6 scans"),
    ("boreas", lambda r: _shift_first(r / "00" / "applanix" / "lidar_poses.csv", ",", 1, 10**6), "row 2 is at"),
    ("helipr", lambda r: _shift_first(r / "00" / "LiDAR_GT" / "global_Ouster_gt.txt", " ", 0, 10**9), "line 1 is at"),
    ("boreas", lambda r: _truncate(_third_scan(r, "*.bin"), 23), "is not a multiple of 24 (truncated scan?)"),
    ("newer-college", lambda r: (r / "00" / "ground_truth" / "registered_poses.csv").unlink(), "missing Newer College"),
    ("newer-college", lambda r: _cut(r / "00" / "ground_truth" / "registered_poses.csv", 4), "2 of 6 scans have a pose"),
    ("helipr", lambda r: _cut(r / "00" / "LiDAR_GT" / "global_Ouster_gt.txt"), "5 poses but 6 scans"),
    ("helipr", lambda r: _truncate(_third_scan(r, "*.bin"), 25), "is not a multiple of 26 (truncated scan?)"),
]


def _drop_last_scan(root: Path) -> None:
    sorted(root.rglob("*.bin"))[-1].unlink()
    _cut(root / "data_3d_raw" / "00" / "velodyne_points" / "timestamps.txt")


def _truncate(path: Path, by: int) -> None:
    """Cut `by` bytes off a scan: one byte more than a whole record is left over."""
    path.write_bytes(path.read_bytes()[:-by])


def _shift_first(path: Path, sep: str, row: int, by: int) -> None:
    """Move the time of line `row` by `by` (the file's unit) off its scan's."""
    lines = path.read_text().splitlines()
    t, rest = lines[row].split(sep, 1)
    lines[row] = f"{int(float(t)) + by}{sep}{rest}"
    path.write_text("\n".join(lines) + "\n")


def _shift_csv(path: Path, by: int) -> None:
    rows = [ln.split(",", 1) for ln in path.read_text().splitlines()]
    path.write_text("".join(f"{int(t) + by},{rest}\n" for t, rest in rows))


@pytest.mark.parametrize("name, damage, message", DAMAGES, ids=[f"{d[0]}-{d[2][:24]}" for d in DAMAGES])
def test_broken_layouts_are_one_line_errors(name: str, damage, message: str, few: Frames, tmp_path: Path) -> None:
    spec, _ = WRITERS[name](tmp_path / name, few)
    damage(tmp_path / name)
    r = _cli(spec, tmp_path / "out")
    assert r.exit_code == 2, r.output
    assert message in r.output and len(r.output.strip().splitlines()) == 1, r.output
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name", sorted(WRITERS))
def test_unknown_sequence_and_sequences_listed(name: str, few: Frames, tmp_path: Path) -> None:
    spec, _ = WRITERS[name](tmp_path / name, few)
    ds = registry.create_dataset(spec)
    assert ds.sequences() == ["00"] == ds.default_sequences()
    assert ds.simulated is False
    with pytest.raises(ConfigError, match="has no sequence '99'; known: 00"):
        ds.open("99")


def test_unposed_scans_are_dropped_and_counted(few: Frames, tmp_path: Path) -> None:
    # KITTI-360's poses.txt does not list every frame
    spec, scans = WRITERS["kitti360"](tmp_path / "k360", few, posed=slice(2, None))
    seq = registry.create_dataset(spec).open("00")
    assert len(seq) == 4 and seq.notes["unposed_scans"] == 2
    np.testing.assert_array_equal(seq.points(0), scans[2])
    np.testing.assert_allclose(seq.poses, few.poses[2:], atol=1e-9)
    # MulRan: a scan whose nearest pose is further than `tolerance` gets none
    spec, _ = WRITERS["mulran"](tmp_path / "mulran", few)
    csv = tmp_path / "mulran" / "00" / "global_pose.csv"
    lines = csv.read_text().splitlines(keepends=True)
    csv.write_text("".join(lines[:-1]))  # the last scan lies 0.1 s after the last pose
    gap = int(lines[-1].split(",")[0]) * 1e-9 - int(lines[-2].split(",")[0]) * 1e-9  # as the reader computes it
    seq = registry.create_dataset(spec + f",tolerance={gap * 0.999!r}").open("00")
    assert len(seq) == 5 and seq.notes["unposed_scans"] == 1
    seq = registry.create_dataset(spec + f",tolerance={gap!r}").open("00")  # exactly at the tolerance: kept
    assert len(seq) == 6 and seq.notes["unposed_scans"] == 0
    # Newer College: poses are paired with the scans by time, not by position
    spec, scans = WRITERS["newer-college"](tmp_path / "ncd", few)
    gt = tmp_path / "ncd" / "00" / "ground_truth" / "registered_poses.csv"
    header, first, *rest = gt.read_text().splitlines(keepends=True)
    gt.write_text(header + "".join(rest))
    seq = registry.create_dataset(spec + ",tolerance=0.05").open("00")
    assert len(seq) == 5 and seq.notes["unposed_scans"] == 1
    np.testing.assert_array_equal(seq.points(0), scans[1])
    np.testing.assert_allclose(seq.poses, np.linalg.inv(few.poses[1]) @ few.poses[1:], atol=1e-5)  # re-based on the first


def test_invalid_points_are_dropped_and_counted(few: Frames, tmp_path: Path) -> None:
    bad = Frames("00", [s.copy() for s in few.scans], few.poses, few.times)
    bad.scans[1][:5, 0] = np.nan
    bad.scans[1][5:7, 2] = 2e4  # beyond 10 km
    spec, _ = WRITERS["boreas"](tmp_path / "b", bad)
    seq = registry.create_dataset(spec).open("00")
    np.testing.assert_array_equal(seq.points(1), few.scans[1][7:])
    assert seq.dropped_points == 7


def test_identity_follows_the_poses_and_the_options(few: Frames, tmp_path: Path) -> None:
    spec, _ = WRITERS["helipr"](tmp_path / "h", few)
    a = registry.create_dataset(spec).open("00").identity()
    assert a.startswith("helipr-") and a == registry.create_dataset(spec).open("00").identity()
    assert registry.create_dataset(spec + ",tolerance=0.01").open("00").identity() != a
    gt = tmp_path / "h" / "00" / "LiDAR_GT" / "global_Ouster_gt.txt"
    gt.write_text(gt.read_text() + "\n")
    assert registry.create_dataset(spec).open("00").identity() != a


def test_nclt_coordinates_beyond_64_m(tmp_path: Path) -> None:
    """NCLT stores uint16 coordinates: kiss-icp reads int16 and wraps every one beyond +63.8 m."""
    from kiss_icp.datasets.nclt import NCLTDataset

    from lcdbench.datasets.nclt import read_velodyne_sync, write_velodyne_sync

    pts = np.array([[80.0, -90.0, -5.0, 7.0], [-99.0, 20.0, 60.0, 200.0]], np.float32)
    got = write_velodyne_sync(tmp_path / "1.bin", pts)
    np.testing.assert_allclose(got, pts, atol=0.003)
    np.testing.assert_array_equal(read_velodyne_sync(tmp_path / "1.bin")[0], got)
    kiss = NCLTDataset.read_point_cloud(None, str(tmp_path / "1.bin"))
    assert abs(kiss[0, 0] - 80.0) > 300 and abs(kiss[0, 1] - -90.0) > 300  # wrapped by 327.68 m
    np.testing.assert_allclose(kiss[1], pts[1, :3], atol=0.003)


def test_mulran_extrinsic_conjugated_the_right_way(few: Frames, tmp_path: Path) -> None:
    """kiss-icp's MulRan poses are E P inv(E); the LiDAR's are inv(E) P E (E: the Ouster on the base)."""
    from scipy.spatial.transform import Rotation

    tilted = few.poses.copy()
    tilted[3, :3, :3] = tilted[3, :3, :3] @ Rotation.from_euler("xy", [0.05, -0.08]).as_matrix()  # pitch and roll
    spec, _ = WRITERS["mulran"](tmp_path / "m", Frames("00", few.scans, tilted, few.times))
    seq = registry.create_dataset(spec).open("00")
    np.testing.assert_allclose(seq.poses, tilted, atol=1e-9)
    from kiss_icp.datasets.mulran import MulranDataset

    kiss = MulranDataset(str(tmp_path / "m" / "00")).gt_poses
    assert np.abs(kiss[3, :3, 3] - tilted[3, :3, 3]).max() > 0.05


def test_kitti_raw_odometry_range_needs_the_whole_drive(few: Frames, tmp_path: Path) -> None:
    spec, _ = WRITERS["kitti-raw"](tmp_path / "r", few)
    with pytest.raises(DataError, match="6 scans, but odometry sequence 00 is frames 0-4540 of the drive"):
        registry.create_dataset(spec.replace(",range=drive", "")).open("00")
    # odometry sequence 04 is frames 0-270 of its drive: 271 frames are enough, 270 are not
    n = 271
    long = Frames("04", [few.scans[i % 6][:50] for i in range(n)], few.poses[np.arange(n) % 6], np.arange(n) * 0.1)
    spec, _ = WRITERS["kitti-raw"](tmp_path / "r04", long, "2011_09_30/2011_09_30_drive_0016_sync")
    spec = spec.replace(",range=drive", "")
    assert len(registry.create_dataset(spec).open("04")) == n
    sorted((tmp_path / "r04").rglob("*.bin"))[-1].unlink()
    with pytest.raises(DataError, match="270 scans, but odometry sequence 04 is frames 0-270"):
        registry.create_dataset(spec).open("04")
    with pytest.raises(ConfigError, match="range must be one of odometry, drive"):
        registry.create_dataset(spec + ",range=all")


def test_helipr_sensor_option(few: Frames, tmp_path: Path) -> None:
    spec, _ = WRITERS["helipr"](tmp_path / "h", few)
    with pytest.raises(ConfigError, match="sensor must be one of Ouster, Velodyne, Aeva, Avia"):
        registry.create_dataset(spec + ",sensor=Hesai")
    with pytest.raises(DataError, match="no helipr sequence"):
        registry.create_dataset(spec + ",sensor=Velodyne").sequences()
    # kiss-icp's record loop stops one record short: every scan's last point is lost there
    from kiss_icp.datasets.helipr import HeLiPRDataset

    seq = registry.create_dataset(spec).open("00")
    assert len(seq.points(0)) == len(few.scans[0]) == len(HeLiPRDataset(str(tmp_path / "h" / "00"), "Ouster").get_data(0)) + 1


def test_listed_with_their_origin_and_options() -> None:
    r = CliRunner().invoke(cli, ["list"])
    assert r.exit_code == 0
    for name in WRITERS:
        assert any(ln.split("|")[2].strip() == name and "lcdbench" in ln for ln in r.output.splitlines()
                   if ln.count("|") > 3 and ln.split("|")[1].strip() == "dataset"), name
    r = CliRunner().invoke(cli, ["list", "helipr"])
    assert r.exit_code == 0 and "sensor" in r.output and "tolerance" in r.output


def test_notes_record_the_pose_source_and_sensor(few: Frames, tmp_path: Path) -> None:
    spec, _ = WRITERS["nclt"](tmp_path / "n", few)
    notes = registry.create_dataset(spec).open("00").notes
    assert notes["sensor"] == {"name": "Velodyne HDL-32E", "beams": 32, "vertical_fov_deg": [10.67, -30.67]}
    assert "body poses, the frame of the velodyne_sync points" in notes["pose_source"]
    json.dumps(notes)

