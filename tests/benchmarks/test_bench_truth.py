"""Loop ground truth: the overlap of one pair of real KITTI scans from scratch (a range image of
each and the comparison), the part every further candidate pair of a query costs (the reference's
visible points moved into the query's range image, and the comparison), and the distance rule's
counts of KITTI 00 (what `lcdbench truth` spends per protocol on 4541 poses). Target (issue 31):
a further candidate pair under 10 ms, so that a 1000-frame sequence's ~30 000 candidate pairs
within 25 m take minutes once (then cached)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lcdbench.protocol import load_protocol
from lcdbench.truth.overlap import KITTI_HDL64E, image_overlap, pair_overlaps, range_image

KITTI = Path(__file__).resolve().parents[2].parent / "shared" / "kitti"


@pytest.fixture(scope="module")
def kitti00():
    if not (KITTI / "sequences" / "00" / "velodyne" / "000094.bin").exists():
        pytest.skip("../shared/kitti is not present")
    from lcdbench.datasets.kitti import camera_to_lidar, read_calib
    from lcdbench.datasets.poses import read_trajectory

    poses = camera_to_lidar(read_trajectory(KITTI / "poses" / "00.txt").poses,
                            read_calib(KITTI / "calib" / "calib_00-02.txt")["Tr"])
    scans = {i: np.fromfile(KITTI / "sequences" / "00" / "velodyne" / f"{i:06d}.bin", np.float32).reshape(-1, 4)
             for i in (94, 95)}
    return poses, scans


def test_bench_overlap_of_a_pair(benchmark, kitti00) -> None:
    """Overlap of consecutive real scans 95 and 94 (both range images computed each round)."""
    poses, scans = kitti00
    pair_overlaps(scans.__getitem__, poses, np.array([[95, 94]]), KITTI_HDL64E, 1.0)  # compile / load kernels
    ov = benchmark(pair_overlaps, scans.__getitem__, poses, np.array([[95, 94]]), KITTI_HDL64E, 1.0)
    assert 0.5 < ov[0] <= 1.0
    benchmark.extra_info["overlap"] = float(ov[0])


def test_bench_overlap_further_pair(benchmark, kitti00) -> None:
    """Scan 94's visible points moved into scan 95's range image and compared (query image and
    reference points already computed, as within a sequence)."""
    poses, scans = kitti00
    img_q = range_image(scans[95], KITTI_HDL64E)[0]
    visible = range_image(scans[94], KITTI_HDL64E)[1]
    rel = np.linalg.inv(poses[95]) @ poses[94]

    def further() -> float:
        return image_overlap(img_q, range_image(visible, KITTI_HDL64E, rel)[0], 1.0)

    ov = benchmark(further)
    assert 0.5 < ov <= 1.0
    benchmark.extra_info["visible_points"] = int(len(visible))


def test_bench_distance_truth_kitti00(benchmark, kitti00) -> None:
    """The 5 m ground-plane rule's GroundTruth of KITTI 00 (4541 poses)."""
    poses, _ = kitti00
    p = load_protocol("revisit")
    gt = benchmark(p.ground_truth_of, poses)
    assert int(gt.has_true_match.sum()) == 805
