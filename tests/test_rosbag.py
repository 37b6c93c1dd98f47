"""`--dataset rosbag:PATH`: ROS 1 and ROS 2 bags written with the `rosbags` writer from simulator
output, read back without ROS."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from recordings import T0, Frames, kitti_layout, run_on, same_numbers, sim_frames, write_bag

from lcdbench.cli import cli
from lcdbench.datasets.poses import write_tum
from lcdbench.datasets.rosbag import RosbagDataset
from lcdbench.errors import DataError

pytest.importorskip("rosbags")

FRAMES = 40
PROTOCOL = "T10_R1.5"  # on 40 frames some matches fail, so every metric is defined


@pytest.fixture(scope="module")
def frames() -> Frames:
    return sim_frames(FRAMES)


@pytest.fixture(scope="module")
def kitti_run(frames: Frames, tmp_path_factory: pytest.TempPathFactory):
    tmp = tmp_path_factory.mktemp("kitti")
    kitti_layout(tmp / "kitti", frames)
    return run_on(f"kitti:{tmp / 'kitti'}", tmp / "run", PROTOCOL, ("00",))


def _few(frames: Frames, n: int = 5, points: int = 3000) -> Frames:
    return Frames("00", [s[:points].copy() for s in frames.scans[:n]], frames.poses[:n], frames.times[:n])


# The bags are named 00 as the KITTI sequence is: the protocol's viewpoint noise is seeded by the sequence id.
@pytest.mark.parametrize("ros, storage, poses", [(1, "", "odometry"), (2, "sqlite3", "odometry"), (2, "mcap", "tum")])
def test_bag_run_equals_the_kitti_layout_run(frames: Frames, kitti_run, tmp_path: Path, ros: int, storage: str,
                                             poses: str) -> None:
    """ROS 1: padded float32 clouds, nav_msgs/Odometry of base_link at 3x the scan rate; ROS 2:
    organised float64 clouds, Odometry at the scan rate, or no pose topic and a TUM file."""
    from lcdbench import registry
    from lcdbench.datasets.kitti import KittiDataset
    from lcdbench.frames import pose_xy_yaw
    from lcdbench.mapping import extract_maps

    bag = write_bag(tmp_path / ("00.bag" if ros == 1 else "00"), frames, ros=ros, storage=storage,
                    poses="none" if poses == "tum" else poses, pose_rate=3 if ros == 1 else 1)
    spec = f"rosbag:{bag}"
    if poses == "tum":
        write_tum(tmp_path / "gt.txt", T0 + frames.times, frames.poses)
        spec += ",poses=gt.txt"
    got = run_on(spec, tmp_path / "run", PROTOCOL)  # no --sequence: the bag's own
    assert got.info["sequences"] == ["00"]
    same_numbers(got, kitti_run)
    notes = got.info["dataset_notes"]["00"]
    assert notes["unposed_scans"] == 0
    if poses == "odometry":
        assert notes["pose_source"] == "/odom (topic)"
        assert notes["extrinsic"] == "base_link -> velodyne from /tf_static"
    else:
        assert notes["pose_source"] == "gt.txt (file)"
    if ros == 2:  # odd scans were padded with one NaN point to fill the organised cloud
        assert got.info["dropped_points"]["00"] == sum(len(s) % 2 for s in frames.scans)
    # the same local maps (read back from the cache both runs filled)
    sad = registry.create("descriptor", "sad")
    a = registry.create_dataset(spec).open("00")
    b = KittiDataset(str(Path(kitti_run.info["dataset"].partition(":")[2]))).open("00")
    ma = extract_maps(a, {"ref": pose_xy_yaw(a.poses)}, sad.map_spec, sad.inputs, None)["ref"]
    mb = extract_maps(b, {"ref": pose_xy_yaw(b.poses)}, sad.map_spec, sad.inputs, None)["ref"]
    np.testing.assert_array_equal(ma.top_view, mb.top_view)


def test_an_open_bag_pickles(frames: Frames, tmp_path: Path) -> None:
    """dask workers receive sequences by pickle: the open reader stays behind, scans still read."""
    import pickle

    few = _few(frames, 3, 500)
    seq = RosbagDataset(str(write_bag(tmp_path / "x.bag", few, ros=1))).open("x")
    seq.points(0)
    again = pickle.loads(pickle.dumps(seq))
    np.testing.assert_array_equal(again.points(1), few.scans[1])


def test_tf_and_tum_pose_sources_on_an_mcap_bag(frames: Frames, tmp_path: Path) -> None:
    few = _few(frames)
    bag = write_bag(tmp_path / "drive", few, ros=2, storage="mcap", poses="tf")
    seq = RosbagDataset(f"{bag},poses=tf").open("drive")
    assert seq.notes["pose_source"] == "/tf odom -> velodyne"
    np.testing.assert_allclose(seq.poses, few.poses, atol=1e-12)
    np.testing.assert_allclose(seq.times, T0 + few.times, atol=1e-6)
    for i in range(len(few)):
        np.testing.assert_array_equal(seq.points(i), few.scans[i][np.isfinite(few.scans[i]).all(1)])
    # the fixed frame named: the same
    np.testing.assert_allclose(RosbagDataset(f"{bag},poses=tf,world_frame=odom").open("drive").poses, seq.poses)
    # a TUM file beside the bag, stamped half a frame late: every scan has poses 0.05 s away
    write_tum(tmp_path / "gt.txt", T0 + few.times + 0.05, few.poses)
    seq = RosbagDataset(f"{bag},poses=gt.txt,tolerance=0.06").open("drive")
    assert len(seq) == len(few) and seq.notes["pose_source"] == "gt.txt (file)"
    np.testing.assert_allclose(seq.poses[0], few.poses[0], atol=1e-12)  # nearest: none before it
    with pytest.raises(DataError, match="gt.txt: poses do not cover the scans: 0 of 5 scans have a pose within 0.04 s"):
        RosbagDataset(f"{bag},poses=gt.txt,tolerance=0.04").open("drive")


def test_pose_topics_are_interpolated(frames: Frames, tmp_path: Path) -> None:
    """Odometry at 4x the scan rate, stamped 1/8 of a frame off the scans: an inner scan's pose
    is interpolated between the two odometry poses around it (the nearest one alone would be a
    1/8 frame of travel away)."""
    few = _few(frames, 6)
    bag = write_bag(tmp_path / "a.bag", few, ros=1, pose_rate=4, pose_phase=0.5)
    seq = RosbagDataset(f"{bag},tolerance=0.02").open("a")
    assert len(seq) == 6  # the first scan takes the nearest pose, 0.0125 s after it
    step = np.linalg.norm(np.diff(few.poses[:, :3, 3], axis=0), axis=1).mean()
    err = np.linalg.norm(seq.poses[1:-1, :3, 3] - few.poses[1:-1, :3, 3], axis=1)
    assert err.max() < 0.02 * step, (err, step)
    assert np.linalg.norm(seq.poses[0, :3, 3] - few.poses[0, :3, 3]) > 0.1 * step


def test_folder_of_bags(frames: Frames, tmp_path: Path) -> None:
    few = _few(frames, 3)
    (tmp_path / "bags").mkdir()
    write_bag(tmp_path / "bags" / "b.bag", few, ros=1)
    write_bag(tmp_path / "bags" / "a", few, ros=2)
    ds = RosbagDataset(str(tmp_path / "bags"))
    assert ds.sequences() == ["a", "b"] == ds.default_sequences()


def _cli_run(spec: str, out: Path):
    return CliRunner().invoke(cli, ["run", "-d", "sad", "-p", "T1_R1", "--dataset", spec, "-o", str(out)])


@pytest.mark.parametrize("bag_kw, opts, message", [
    ({"extra_cloud_topic": True}, "", "2 PointCloud2 topics (/other_points, /velodyne_points); name one with topic=TOPIC"),
    ({}, ",topic=/points", "topic /points does not exist (PointCloud2 topics: /velodyne_points)"),
    ({}, ",topic=/odom", "topic /odom is not a PointCloud2 topic"),
    ({"poses": "none"}, "", "no pose topics"),
    ({"poses": "none"}, ",poses=tf", "/tf has only static transforms from base_link to the cloud frame velodyne"),
    ({"poses": "none"}, ",poses=tf,world_frame=map", "/tf has no transform from map to the cloud frame velodyne"),
    ({}, ",poses=/nope", "pose source /nope is neither a topic of the bag nor a file"),
    ({}, ",world=map", "unknown option 'world=map'"),
])
def test_bad_bags_are_one_line_errors(frames: Frames, tmp_path: Path, bag_kw: dict, opts: str, message: str) -> None:
    bag = write_bag(tmp_path / "x.bag", _few(frames, 3, 500), ros=1, **bag_kw)
    r = _cli_run(f"rosbag:{bag}{opts}", tmp_path / "out")
    assert r.exit_code == 2, r.output
    assert message in r.output and len(r.output.strip().splitlines()) == 1, r.output
    assert not (tmp_path / "out").exists()


def test_truncated_bag_names_the_file(frames: Frames, tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "x.bag", _few(frames, 3, 500), ros=1)
    data = bag.read_bytes()
    bag.write_bytes(data[: len(data) // 2])
    with pytest.raises(DataError, match="x.bag: cannot read bag"):
        RosbagDataset(str(bag)).open("x")


def test_odometry_topic_on_another_clock_does_not_cover_the_scans(frames: Frames, tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "x", _few(frames, 4, 500), ros=2)
    write_tum(tmp_path / "late.txt", 1e6 + frames.times[:4], frames.poses[:4])
    with pytest.raises(DataError, match="poses do not cover the scans: 0 of 4 scans"):
        RosbagDataset(f"{bag},poses=late.txt").open("x")


def test_a_second_open_reads_no_cloud(frames: Frames, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The scan index of a bag is cached: reopening it (every run and bench cell does) reads
    only the pose messages, no point cloud."""
    from rosbags.highlevel import AnyReader

    bag = write_bag(tmp_path / "x.bag", _few(frames, 4, 500), ros=1)
    first = RosbagDataset(str(bag)).open("x")
    clouds = []
    real = AnyReader.deserialize

    def counting(self, raw, msgtype):
        clouds.append(msgtype) if msgtype == "sensor_msgs/msg/PointCloud2" else None
        return real(self, raw, msgtype)

    monkeypatch.setattr(AnyReader, "deserialize", counting)
    again = RosbagDataset(str(bag)).open("x")
    assert clouds == []
    np.testing.assert_array_equal(again.poses, first.poses)
    np.testing.assert_array_equal(again.times, first.times)
    again.points(2)
    assert len(clouds) == 1


def test_truncated_cloud_message_names_the_scan(frames: Frames, tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader

    from lcdbench.datasets.rosbag import cloud_points

    bag = write_bag(tmp_path / "x.bag", _few(frames, 2, 500), ros=1)
    with AnyReader([bag]) as reader:
        conn = next(c for c in reader.connections if c.topic == "/velodyne_points")
        _, _, raw = next(reader.messages(connections=[conn]))
        msg = reader.deserialize(raw, conn.msgtype)
    msg.data = msg.data[:-40]
    with pytest.raises(DataError, match=r"x.bag scan 0: PointCloud2 data holds 15960 bytes, 1 x 16000 expected"):
        cloud_points(msg, f"{bag} scan 0")
