"""The simulator's compiled per-ray loops give the numpy formulation's scans bit for bit (the
simulator keeps its version): whole scans and ranges of frames with moving objects, porous
surfaces, facades and relief, against tests/sim_reference.py."""

from __future__ import annotations

import numpy as np
import pytest

from lcdbench.datasets.sim import SimDataset
from lcdbench.sim import config as C

import sim_reference as ref


@pytest.fixture(autouse=True)
def _no_scan_cache(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("LCDBENCH_SCAN_CACHE", "0")


@pytest.mark.parametrize("seq_id,frames", [("00", (0, 40, 90)), ("09", (5, 61))])
def test_scans_equal_the_numpy_formulation(seq_id: str, frames: tuple[int, ...]) -> None:
    seq = SimDataset(f"frames={max(frames) + 1}").open(seq_id)
    lidar = seq.lidar
    seen = dict.fromkeys(("porous", "boxes", "ground", "vegetation", "facade", "glass"), 0)
    for f in frames:
        pose, boxes = seq.poses[f], seq.boxes(f)
        ours = lidar.scan(pose, C.rng(C.STREAM_NOISE, 7, f), boxes)
        theirs, counts = ref.scan(lidar, pose, C.rng(C.STREAM_NOISE, 7, f), boxes)
        assert ours.dtype == theirs.dtype and ours.shape == theirs.shape
        assert ours.tobytes() == theirs.tobytes(), f"sequence {seq_id} frame {f}"
        r_ours, r_theirs = lidar.ranges(pose, boxes), ref.ranges(lidar, pose, boxes)
        assert r_ours.tobytes() == r_theirs.tobytes()
        for k in seen:
            seen[k] += counts[k]
    assert all(v > 0 for v in seen.values()), seen  # every path of the return model was compared


def test_box_hits_equal_the_pairwise_slab_test() -> None:
    """Random boxes around the sensor, many overlapping (ties and nearest-of-several)."""
    from lcdbench.sim.boxcast import cast_boxes

    seq = SimDataset("frames=1").open("00")
    lidar = seq.lidar
    rng = np.random.default_rng(3)
    pose = seq.poses[0]
    k = 40
    boxes = np.zeros((k, 8))
    boxes[:, :2] = pose[:2, 3] + rng.uniform(-25, 25, (k, 2))
    boxes[:, 2] = rng.uniform(-np.pi, np.pi, k)
    boxes[:, 3:5] = rng.uniform(0.3, 3.0, (k, 2))
    boxes[:, 5] = pose[2, 3] - 1.8
    boxes[:, 6] = boxes[:, 5] + rng.uniform(0.5, 3.0, k)
    boxes[:, 7] = rng.uniform(0.1, 0.9, k)
    boxes[:4, :2] = pose[:2, 3]  # the sensor inside a box: a full window
    d = lidar.cast(pose)["rays"][:, 3:]
    for limit in (None, np.full(len(d), 12.0, np.float32)):
        ours = cast_boxes(boxes, pose, d, lidar._el, lidar.sensor.n_azimuth, t_limit=limit)
        theirs = ref.cast_boxes(boxes, pose, d, lidar._el, lidar.sensor.n_azimuth, t_limit=limit)
        assert np.isfinite(ours[0]).sum() > 1000
        for a, b in zip(ours, theirs):
            assert a.tobytes() == b.tobytes()
