"""The `scan` input: the frame's own raw scan in the viewpoint frame (native input of the peers)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lcdbench.frames import pose_xy_yaw
from lcdbench.mapping.build import frame_viewpoints, scan_batch
from lcdbench.descriptor import Descriptor
from lcdbench.maps import MapBatch
from lcdbench.pipeline import RunConfig, run
from worlds import PosedSequence


def pose(yaw: float, roll: float = 0.0, pitch: float = 0.0, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    out = np.eye(4)
    out[:3, :3] = rz @ ry @ rx
    out[:3, 3] = t
    return out


class ScanSequence(PosedSequence):
    """Fixed random scans (with intensity) at given poses."""

    def __init__(self, poses: np.ndarray) -> None:
        super().__init__("scans", poses)
        rng = np.random.default_rng(0)
        self.scans = [np.c_[rng.uniform(-60, 60, (500 + 10 * i, 3)), rng.uniform(0, 1, 500 + 10 * i)].astype(np.float32)
                      for i in range(len(poses))]

    def points(self, i: int) -> np.ndarray:
        return self.scans[i]

    def identity(self) -> str:
        return "scans"


def test_scan_at_the_true_pose_is_the_raw_scan_up_to_the_sensor_to_viewpoint_transform() -> None:
    poses = np.stack([pose(0.3, t=(5.0, -2.0, 1.7)), pose(-2.0, roll=0.05, pitch=-0.08, t=(12.0, 3.0, 2.1))])
    seq = ScanSequence(poses)
    xy = pose_xy_yaw(poses)
    out, _ = scan_batch(seq, range(2), {"ref": xy})
    b = out["ref"]
    for i in range(2):
        raw = seq.scans[i]
        got = b.frame_scan(i)
        assert got.shape == raw.shape and got.dtype == np.float32
        np.testing.assert_array_equal(got[:, 3], raw[:, 3])  # every return, intensity kept
        # sensor -> world -> viewpoint frame (x forward along the heading, origin at the sensor)
        yaw = xy[i, 2]
        turn = np.array([[np.cos(yaw), np.sin(yaw), 0], [-np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        world = raw[:, :3].astype(np.float64) @ poses[i, :3, :3].T + poses[i, :3, 3]
        want = (world - poses[i, :3, 3]) @ turn.T
        np.testing.assert_allclose(got[:, :3], want, atol=1e-4)
    # a level sensor: the transform is the identity, the input is the raw scan itself
    np.testing.assert_allclose(b.frame_scan(0), seq.scans[0], atol=1e-4)


def test_scan_in_a_perturbed_viewpoint() -> None:
    poses = np.stack([pose(0.0, t=(0.0, 0.0, 1.7))])
    seq = ScanSequence(poses)
    q = np.array([[1.0, -2.0, np.pi / 2]])
    out, _ = scan_batch(seq, range(1), {"q": q})
    raw = seq.scans[0]
    # viewpoint 1 m east, 2 m south, facing north: world (x, y) -> (y + 2, -(x - 1))
    want = np.c_[raw[:, 1] + 2.0, 1.0 - raw[:, 0], raw[:, 2]]
    np.testing.assert_allclose(out["q"].frame_scan(0)[:, :3], want, atol=1e-4)
    world, _ = scan_batch(seq, range(1), {"q": frame_viewpoints(q, "world")})
    np.testing.assert_allclose(world["q"].frame_scan(0)[:, :3], raw[:, :3] - [1.0, -2.0, 0.0], atol=1e-4)


def test_batch_select_keeps_the_scan() -> None:
    b = MapBatch.from_scans(np.ones((3, 4)), np.zeros((2, 3)))
    assert len(b) == 2 and b.frame_scan(1).shape == (2, 4)
    s = b.select(np.array([1]))
    assert len(s) == 1 and s.frame_scan(0).shape == (2, 4)


@pytest.mark.parametrize("descriptor", ["scancontext", "m2dp"])
def test_peers_read_scans_by_default_and_map_cells_on_request(tmp_path: Path, descriptor: str) -> None:
    from lcdbench.protocol import load_protocol

    proto = load_protocol("T1_R1")
    # nearest: 20 frames are fewer than SeqSLAM's window
    on_scan = run(RunConfig(descriptor=descriptor, protocol=proto, sequences=("00",), frames=20, matcher="nearest"),
                  tmp_path / "s")
    assert on_scan.timings["viewpoint_sets_per_mapping_pass"] == 0  # no local map built
    assert on_scan.timings["scan_ms_per_frame"] > 0
    on_cells = run(RunConfig(descriptor=descriptor, protocol=proto, sequences=("00",), frames=20, matcher="nearest",
                             descriptor_conf={"input": "points"}), tmp_path / "c")
    assert on_cells.timings["viewpoint_sets_per_mapping_pass"] == 2
    assert not np.array_equal(on_scan.arrays["score"], on_cells.arrays["score"])
    data = json.loads((tmp_path / "s" / "result.json").read_text())
    assert data["descriptor_conf"]["input"] == "scan" and data["rotations"] == 1


class _FirstPoint(Descriptor):
    """A scan descriptor that is not rotation invariant: the first return's x, y."""

    name = "test-first-point"
    inputs = ("scan",)

    def _describe(self, maps: MapBatch) -> np.ndarray:
        return np.stack([maps.frame_scan(k)[0, :2] for k in range(len(maps))])

    def _rotation_distance(self, query: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.seen = query
        return super()._rotation_distance(query, ref)


@pytest.mark.parametrize("frame", ["heading", "world"])
def test_rotation_search_turns_the_scan_in_either_frame(frame: str) -> None:
    """With K = 4 the queries' scans are turned by k * 90 degrees from the map frame's heading;
    a scan descriptor that is not invariant then finds the unturned reference at distance 0."""
    from lcdbench.pipeline import sequence_distances
    from lcdbench.protocol import load_protocol

    poses = np.stack([pose(0.0, t=(3.0 * i, 0.0, 1.7)) for i in range(3)])
    seq = ScanSequence(poses)
    proto = load_protocol("T0_R0")  # query = reference viewpoints; the search turns them
    d = _FirstPoint()
    sd = sequence_distances(seq, proto, d, {"frame": frame} if frame == "world" else None, rotations=4)
    np.testing.assert_allclose(np.diag(sd.dist), 0.0, atol=1e-6)
    x, y = d.seen[0, :, 0], d.seen[0, :, 1]
    # turning the viewpoint by +90 degrees turns the points by -90: (x, y) -> (y, -x)
    np.testing.assert_allclose(d.seen[1], np.c_[y, -x], atol=1e-4)
    np.testing.assert_allclose(d.seen[2], np.c_[-x, -y], atol=1e-4)
    assert (np.diag(sd.rotation_argmin) == 0).all()
    assert sd.rotations == 4
