"""Revisit statistics (hand-made trajectories with known offsets and headings), simulated routes
against real KITTI ones, and top-view statistics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lcdbench.sim import config as C
from lcdbench.simcheck import revisit_stats as R
from lcdbench.sim.scenario import procedural

KITTI = Path(__file__).resolve().parents[2] / "shared" / "kitti"


def _line(x0: float, x1: float, y: float, yaw: float) -> tuple[np.ndarray, np.ndarray]:
    x = np.arange(x0, x1 + 1e-9, 1.0) if x1 >= x0 else np.arange(x0, x1 - 1e-9, -1.0)
    return np.column_stack([x, np.full(len(x), y)]), np.full(len(x), yaw)


def test_revisit_pairs_on_a_hand_made_trajectory() -> None:
    """Pass 1 along x; far away; pass 2 0.8 m to the left, 0.5 m shifted along, turned 5 deg;
    pass 3 back the other way 1.2 m to the right."""
    parts = [_line(0, 100, 0.0, 0.0), _line(100, 0, 50.0, np.pi), _line(0.5, 99.5, 0.8, np.radians(5)),
             _line(100, 0, -1.2, np.pi)]
    xy = np.concatenate([p[0] for p in parts])
    yaw = np.concatenate([p[1] for p in parts])
    pairs = R.revisit_pairs(xy, yaw)
    second = (pairs["i"] >= 202) & (pairs["i"] < 302)
    third = pairs["i"] >= 302
    assert second.sum() == 100 and third.sum() == 101 and len(pairs["i"]) == 201
    np.testing.assert_allclose(pairs["lateral"][second], 0.8, atol=1e-9)
    np.testing.assert_allclose(pairs["planar"][second], np.hypot(0.5, 0.8), atol=1e-9)
    np.testing.assert_allclose(pairs["heading"][second], np.radians(5), atol=1e-9)
    assert not pairs["opposite"][second].any()
    assert (pairs["j"][third] < 101).all()  # pass 1 (1.2 m) is nearer than pass 2 (2.0 m)
    np.testing.assert_allclose(pairs["lateral"][third], 1.2, atol=1e-9)
    np.testing.assert_allclose(pairs["heading"][third], 0.0, atol=1e-9)  # anti-parallel: folded to 0
    assert pairs["opposite"][third].all()
    s = R.summarize(pairs, len(xy))
    assert s.revisits == 201 and s.frames == len(xy)
    assert s.opposite_share == pytest.approx(101 / 201)
    assert s.heading_p90_deg == pytest.approx(5.0)
    assert s.lateral_p90_m == pytest.approx(1.2)


def test_no_revisit_gives_nan() -> None:
    xy, yaw = _line(0, 200, 0.0, 0.0)
    s = R.revisit_stats(xy, yaw)
    assert s.revisits == 0 and np.isnan(s.lateral_median_m)
    assert "nan" in R.markdown_table([("line", s)])


def test_kitti_camera_ground_plane() -> None:
    """Camera poses: x and z are the ground plane; heading from the optical axis."""
    p = np.tile(np.eye(4), (2, 1, 1))
    p[1, :3, 3] = [3.0, -0.5, 4.0]  # y (down) ignored
    c, s = np.cos(0.3), np.sin(0.3)
    p[1, :3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]  # turned about the camera's y axis
    xy, yaw = R.xy_yaw_from_kitti_camera(p)
    np.testing.assert_allclose(xy, [[0, 0], [3, 4]])
    assert abs(np.angle(np.exp(1j * (yaw[1] - yaw[0])))) == pytest.approx(0.3)


#: Real statistics (pooled KITTI 00, 05, 06, 08), measured here with `lcdbench simulate
#: --revisit-stats --kitti ../shared/kitti`; used when ../shared/kitti is absent.
REAL_POOLED = {"lateral_median_m": 0.40, "lateral_p90_m": 1.71, "heading_median_deg": 1.1, "heading_p90_deg": 26.7}


def _real_pooled() -> dict[str, float]:
    if not (KITTI / "poses").is_dir():
        return REAL_POOLED
    from lcdbench.datasets.kitti import read_poses

    pairs = [R.revisit_pairs(*R.xy_yaw_from_kitti_camera(read_poses(KITTI / "poses" / f"{s}.txt")))
             for s in ("00", "05", "06", "08")]
    return {k: getattr(R.pooled(pairs, 0), k) for k in REAL_POOLED}


def test_simulated_revisits_are_as_varied_as_real_ones() -> None:
    """Pooled over the revisiting sequences, the simulated offsets and headings lie within a
    factor of 2.5 of the real ones (median and 90th percentile); every style revisits as it says."""
    real = _real_pooled()
    pairs = []
    for s, spec in C.SEQUENCES.items():
        p = R.revisit_pairs(*R.xy_yaw_from_z_up(procedural(s).poses))
        if spec.revisit == "none":
            assert len(p["i"]) == 0
            continue
        assert len(p["i"]) > 40
        opp = p["opposite"].mean()
        assert opp > 0.9 if spec.revisit == "opposite" else opp < 0.1
        pairs.append(p)
    sim = R.pooled(pairs, 0)
    for key, value in real.items():
        assert value / 2.5 <= getattr(sim, key) <= value * 2.5, (key, getattr(sim, key), value)


def test_top_view_stats() -> None:
    from lcdbench.simcheck.topview_stats import top_view_stats

    tv = np.zeros((8, 8), np.uint8)
    tv[2, :] = 200  # a wall line
    tv[5:7, 5:7] = 20  # a patch of ground
    s = top_view_stats(tv)
    assert s["occupied"] == pytest.approx(12 / 64)
    assert s["hist"][0] == pytest.approx(4 / 12) and s["hist"][-1] == pytest.approx(8 / 12)
    # wall: 16 vertical transitions; patch: 4 horizontal + 4 vertical transitions
    assert s["edges"] == pytest.approx((16 + 8) / 112)


@pytest.mark.skipif(not (KITTI / "sequences" / "00" / "velodyne").is_dir(), reason="../shared/kitti absent")
def test_top_view_stats_of_real_scans() -> None:
    from lcdbench.simcheck.topview_stats import kitti_frames, summarize

    s = summarize(kitti_frames(KITTI))
    assert s["views"] == 2 and 0.1 < s["occupied"] < 0.8 and 0.02 < s["edges"] < 0.3
    assert sum(s["hist"]) == pytest.approx(1.0) and sum(s["refl"]) == pytest.approx(1.0)
