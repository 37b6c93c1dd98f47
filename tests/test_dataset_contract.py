"""The dataset contract (`lcdbench.dataset`): invalid points dropped and counted alike by every
reader, frame slices of a sequence, the recording-sequence base, and the names frames.py keeps."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
from recordings import Frames, sim_frames

import lcdbench.dataset as D
import lcdbench.frames as F
from lcdbench.datasets.folder import FolderDataset
from lcdbench.datasets.kitti import read_bin
from lcdbench.datasets.poses import write_kitti
from lcdbench.datasets.scan_files import read_scan
from lcdbench.errors import ConfigError

#: x of each point: kept up to 10 km exactly, dropped beyond, and non-finite values dropped.
XS = [1.0, 9_999.0, 10_000.0, 10_000.5, 50_000.0, np.nan, np.inf, 3.0, 1e30]
KEPT = [0, 1, 2, 7]


def _scan() -> np.ndarray:
    pts = np.zeros((len(XS) + 1, 4), dtype=np.float32)
    pts[: len(XS), 0] = XS
    pts[:, 3] = np.arange(len(pts))
    pts[-1] = [1.0, 2.0, 3.0, np.nan]  # a non-finite intensity
    return pts


def test_drop_invalid_points() -> None:
    pts = _scan()
    kept, dropped = D.drop_invalid_points(pts)
    np.testing.assert_array_equal(kept, pts[KEPT])
    assert dropped == len(pts) - len(KEPT)
    far = np.zeros((3, 4), np.float32)
    far[:, :3] = [[6_000, 6_000, 6_000], [5_000, 5_000, 0], [0, 0, -10_001]]  # 10.4 km, 7.1 km, 10.0 km below
    assert D.drop_invalid_points(far)[1] == 2
    clean = pts[KEPT]
    assert D.drop_invalid_points(clean)[0] is clean  # nothing dropped: no copy


def _cloud_msg(pts: np.ndarray):
    """A PointCloud2-like message of float32 x, y, z, intensity."""
    from types import SimpleNamespace as NS

    fields = [NS(name=k, offset=4 * j, datatype=7, count=1) for j, k in enumerate(("x", "y", "z", "intensity"))]
    return NS(fields=fields, is_bigendian=False, point_step=16, row_step=16 * len(pts), height=1, width=len(pts),
              data=np.frombuffer(pts.astype("<f4").tobytes(), np.uint8))


@pytest.mark.parametrize("reader", [".bin", ".npy", ".ply", "cloud"])
def test_every_reader_drops_far_and_non_finite_points_alike(reader: str, tmp_path: Path) -> None:
    pts = _scan()
    if reader == "cloud":
        from lcdbench.datasets.ros_messages import cloud_points

        got, dropped = cloud_points(_cloud_msg(pts), "test")
    else:
        f = tmp_path / f"s{reader}"
        if reader == ".bin":
            pts.astype("<f4").tofile(f)
        elif reader == ".npy":
            np.save(f, pts)
        else:
            head = ("ply\nformat binary_little_endian 1.0\nelement vertex %d\nproperty float x\nproperty float y\n"
                    "property float z\nproperty float intensity\nend_header\n" % len(pts))
            f.write_bytes(head.encode() + pts.astype("<f4").tobytes())
        got, dropped = read_bin(f) if reader == ".bin" else read_scan(f)
    np.testing.assert_array_equal(got, pts[KEPT])
    assert dropped == len(pts) - len(KEPT)


def test_a_folder_counts_far_points_as_dropped(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    d = tmp_path / "d"
    d.mkdir()
    for i in range(3):
        np.save(d / f"{i:06d}.npy", _scan() if i == 1 else _scan()[KEPT])
    write_kitti(d / "poses.txt", np.tile(np.eye(4), (3, 1, 1)))
    seq = FolderDataset(str(d)).open("d")
    np.testing.assert_array_equal(seq.points(1), _scan()[KEPT])
    seq.points(1)
    seq.points(-2)  # the same frame
    assert seq.dropped_points == len(XS) + 1 - len(KEPT) and seq.dropped_by_frame == {1: 6}
    assert F.dropped_points(F.HeadSequence(seq, 2)) == 6
    assert "dropped 6 non-finite points or points beyond 10 km" in caplog.text
    with pytest.raises(IndexError):
        seq.points(3)


# -- frame slices ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def frames() -> Frames:
    return sim_frames(10)


@pytest.mark.parametrize("sl", [slice(2, 9, 3), slice(None, None, 2), slice(4, None), slice(3, 4), slice(1, 100, 4)])
def test_a_slice_of_a_sequence(frames: Frames, sl: slice) -> None:
    seq = F.SlicedSequence(frames, sl)
    idx = list(range(10))[sl]
    assert len(seq) == len(idx) and seq.id == frames.id
    np.testing.assert_array_equal(seq.poses, frames.poses[idx])
    np.testing.assert_array_equal(seq.times, frames.times[idx])
    for k, i in enumerate(idx):
        np.testing.assert_array_equal(seq.points(k), frames.scans[i])
    with pytest.raises(IndexError):
        seq.points(len(idx))
    with pytest.raises(IndexError):
        seq.points(-1)
    assert [f.index for f in seq] == list(range(len(idx)))


def test_slice_identities(frames: Frames) -> None:
    def ident(sl: slice) -> str:
        return F.SlicedSequence(frames, sl).identity()

    assert ident(slice(2, 9, 3)) == "frames[2:9:3]" == ident(slice(2, 10, 3))  # the same frames 2, 5, 8
    assert ident(slice(2, 9, 2)) == "frames[2:9:2]"
    assert ident(slice(1, 10)) == "frames[1:10:1]" != ident(slice(0, 10))
    # a head is named as HeadSequence always named it: map and odometry caches stay valid
    assert ident(slice(None, 4)) == ident(slice(0, 4, 1)) == F.HeadSequence(frames, 4).identity() == "frames[:4]"
    assert F.HeadSequence(frames, 50).identity() == "frames[:10]" and len(F.HeadSequence(frames, 50)) == 10
    assert F.HeadSequence(frames, 4).n == 4
    assert len({ident(s) for s in (slice(0, 9, 2), slice(1, 9, 2), slice(0, 9, 3), slice(0, 8, 2))}) == 4
    assert F.SlicedSequence(F.HeadSequence(frames, 8), slice(1, None, 2)).identity() == "frames[:8][1:8:2]"
    with pytest.raises(ConfigError, match="step must be >= 1"):
        F.SlicedSequence(frames, slice(None, None, -1))


# -- the contract module and its re-exports ------------------------------------------------
def test_frames_re_exports_the_contract() -> None:
    from lcdbench.datasets import folder, spec

    for name in ("Sequence", "Dataset", "RecordingDataset", "RecordingSequence", "DropCounter", "Frame"):
        assert getattr(F, name) is getattr(D, name), name
    assert folder.split_spec is spec.split_spec


def test_folder_identity_is_unchanged_by_the_frame_option(frames: Frames, tmp_path: Path) -> None:
    """The digest a folder sequence had before `frame=` existed, so caches keyed on it stay valid."""
    d = tmp_path / "d"
    d.mkdir()
    for i in range(3):
        frames.scans[i][:100].astype("<f4").tofile(d / f"{i:06d}.bin")
    write_kitti(d / "poses.txt", frames.poses[:3])
    seq = FolderDataset(str(d)).open("d")
    opts = {"poses": "poses.txt", "format": "auto", "times": None, "calib": None, "tolerance": 0.1}
    h = hashlib.sha256(repr(sorted((k, str(v)) for k, v in opts.items())).encode())
    for f in sorted(d.glob("*.bin")):
        st = f.stat()
        h.update(f"{f.name}:{st.st_size}:{st.st_mtime_ns};".encode())
    h.update((d / "poses.txt").read_bytes())
    assert seq.identity() == "folder-" + h.hexdigest()[:16]
    assert FolderDataset(f"{d},frame=lidar").open("d").identity() != seq.identity()


def test_kitti_identity_is_unchanged_by_the_recording_base(frames: Frames, tmp_path: Path) -> None:
    from recordings import kitti_layout

    from lcdbench.datasets.kitti import KittiDataset

    few = Frames("00", [s[:100] for s in frames.scans[:3]], frames.poses[:3], frames.times[:3])
    root = kitti_layout(tmp_path / "k", few)
    h = hashlib.sha256()
    for f in sorted((root / "sequences/00/velodyne").glob("*.bin")):
        st = f.stat()
        h.update(f"{f.name}:{st.st_size}:{st.st_mtime_ns};".encode())
    for rel in ("sequences/00/calib.txt", "poses/00.txt", "sequences/00/times.txt"):
        h.update((root / rel).read_bytes())
    assert KittiDataset(str(root)).open("00").identity() == "kitti-" + h.hexdigest()[:16]


def test_bag_identity_is_unchanged_by_the_new_options(frames: Frames, tmp_path: Path) -> None:
    pytest.importorskip("rosbags")
    from recordings import write_bag

    from lcdbench.datasets.rosbag import RosbagDataset

    few = Frames("00", [s[:100] for s in frames.scans[:3]], frames.poses[:3], frames.times[:3])
    bag = write_bag(tmp_path / "b.bag", few, ros=1)
    opts = {"topic": None, "poses": None, "world_frame": None, "tolerance": 0.1}
    h = hashlib.sha256(repr(sorted((k, str(v)) for k, v in opts.items())).encode())
    st = bag.stat()
    h.update(f"{bag.name}:{st.st_size}:{st.st_mtime_ns}".encode())
    assert RosbagDataset(str(bag)).open("b").identity() == "rosbag-" + h.hexdigest()[:16]
