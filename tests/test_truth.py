"""Loop ground truth (issue 31): the distance rule's edges, the exclusions, the overlap rule, the
counts of `lcdbench truth` on real KITTI poses against a brute force, and the CSV's pairs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from lcdbench.errors import ConfigError
from lcdbench.protocol import Protocol, load_protocol, parse_protocol_name
from lcdbench.truth.overlap import KITTI_HDL64E, beam_model_of, pair_overlaps, range_image
from lcdbench.truth.pairs_csv import read_pairs_csv


def _poses(xyz: np.ndarray, yaw: np.ndarray | None = None) -> np.ndarray:
    xyz = np.asarray(xyz, np.float64)
    n = len(xyz)
    yaw = np.zeros(n) if yaw is None else np.asarray(yaw, np.float64)
    P = np.tile(np.eye(4), (n, 1, 1))
    P[:, 0, 0], P[:, 0, 1], P[:, 1, 0], P[:, 1, 1] = np.cos(yaw), -np.sin(yaw), np.sin(yaw), np.cos(yaw)
    P[:, :3, 3] = xyz if xyz.shape[1] == 3 else np.c_[xyz, np.zeros(n)]
    return P


def _line_with_planted(n: int, q: int, r: int, offset: np.ndarray) -> np.ndarray:
    """n frames 100 m apart on a line (no loops), with frame q placed at frame r + offset."""
    xyz = np.zeros((n, 3))
    xyz[:, 0] = 100.0 * np.arange(n)
    xyz[q] = xyz[r] + offset
    return xyz


# -- the distance rule: radius, dims, exclusion edges ------------------------------------------
def test_a_pair_exactly_at_the_radius_is_a_loop_and_just_beyond_is_not() -> None:
    p = load_protocol("revisit")  # 5 m, ground plane, 50 frames
    at = _poses(_line_with_planted(80, 70, 5, np.array([3.0, 4.0, 0.0])))  # exactly 5 m
    gt = p.ground_truth_of(at)
    assert gt.pairs.tolist() == [[70, 5]] and gt.has_true_match.sum() == 1
    beyond = _poses(_line_with_planted(80, 70, 5, np.array([3.0, 4.0 + 1e-9, 0.0])))
    assert len(p.ground_truth_of(beyond).pairs) == 0
    # the legacy ground-plane path (what the engine calls) agrees
    assert p.true_matches(at[:, :2, 3]).tolist() == gt.has_true_match.tolist()


def test_the_exclusion_edge_in_frames_is_strict() -> None:
    p = load_protocol("revisit")
    # q - r = 51 > 50: a candidate; q - r = 50: excluded
    inside = p.ground_truth_of(_poses(_line_with_planted(80, 56, 5, np.array([1.0, 0, 0]))))
    edge = p.ground_truth_of(_poses(_line_with_planted(80, 55, 5, np.array([1.0, 0, 0]))))
    assert inside.pairs.tolist() == [[56, 5]]
    assert len(edge.pairs) == 0
    mask = p.candidates(80)
    assert mask[56, 5] and not mask[55, 5]


def test_seconds_and_metres_exclusions_are_strict() -> None:
    xyz = _line_with_planted(40, 30, 2, np.array([1.0, 0, 0]))
    poses = _poses(xyz)
    times = np.arange(40) * 0.1
    s = Protocol("s", mode="revisit", exclusion_frames=0, exclusion_s=2.8)
    times[30] = times[2] + 2.8  # exactly the exclusion: not a candidate
    assert len(s.ground_truth_of(poses, times).pairs) == 0
    times[30] = times[2] + 2.8 + 1e-6
    assert s.ground_truth_of(poses, times).pairs.tolist() == [[30, 2]]
    # metres travelled: frames 10 m apart along y, frame 30 back beside frame 2
    xyz = np.zeros((40, 3))
    xyz[:, 1] = 10.0 * np.arange(40)
    xyz[30] = xyz[2] + [1.0, 0, 0]
    travel_to_30 = 270.0 + np.hypot(1.0, 270.0)  # frames 2..29 along the line, then the step back to 30
    m = Protocol("m", mode="revisit", exclusion_frames=0, exclusion_m=travel_to_30 - 1e-6)
    assert m.ground_truth_of(_poses(xyz)).pairs.tolist() == [[30, 2]]
    m = Protocol("m", mode="revisit", exclusion_frames=0, exclusion_m=travel_to_30 + 1e-6)
    assert len(m.ground_truth_of(_poses(xyz)).pairs) == 0


def test_3d_distance_counts_height_and_the_ground_plane_does_not() -> None:
    poses = _poses(_line_with_planted(80, 70, 5, np.array([3.0, 0.0, 4.0])))  # 3 m across, 4 m up: 5 m in 3D
    assert load_protocol("revisit_d4").ground_truth_of(poses).pairs.tolist() == [[70, 5]]
    assert len(load_protocol("revisit_d4_3d").ground_truth_of(poses).pairs) == 0
    assert load_protocol("revisit_3d").ground_truth_of(poses).pairs.tolist() == [[70, 5]]
    gt = load_protocol("revisit_3d").ground_truth_of(poses)
    assert gt.is_correct(np.where(np.arange(80) == 70, 5, -1)).tolist() == (np.arange(80) == 70).tolist()


def test_rules_beyond_the_ground_plane_refuse_the_ground_plane_path() -> None:
    xy = np.zeros((80, 2))
    for name in ("revisit_3d", "revisit_s30", "revisit_ov0.3"):
        with pytest.raises(ConfigError, match="needs the sequence"):
            load_protocol(name).true_matches(xy)
    with pytest.raises(ConfigError, match="needs frame times"):
        load_protocol("revisit_s30").ground_truth_of(_poses(np.zeros((80, 3))))
    with pytest.raises(ConfigError, match="needs the scans"):
        load_protocol("revisit_ov0.3").ground_truth_of(_poses(np.zeros((80, 3))))
    with pytest.raises(ConfigError, match="revisit protocols only"):
        Protocol("v", distance_dims=3)
    for bad in ({"distance_dims": 3.0}, {"distance_dims": 1}, {"truth": "iou"}, {"overlap_threshold": 0.0},
                {"exclusion_s": -1.0}, {"overlap_radius_m": 0.0}):
        with pytest.raises(ConfigError):
            Protocol("r", mode="revisit", **bad)


def test_names_files_and_fingerprint_fields() -> None:
    p = parse_protocol_name("revisit_ov0.3")
    assert (p.name, p.truth, p.overlap_threshold, p.mode) == ("revisit_ov0.3", "overlap", 0.3, "revisit")
    q = parse_protocol_name("revisit_d4_ov0.5_T1_R0.1")
    assert (q.d_thresh_m, q.overlap_threshold, q.translation_m, q.heading_rad) == (4.0, 0.5, 1.0, 0.1)
    # a protocol at the old rule writes exactly the fields it wrote before (same fingerprints)
    assert set(load_protocol("revisit").to_dict()) == {
        "name", "mode", "translation_m", "heading_rad", "noise", "seed", "d_thresh_m", "exclusion_frames",
        "test_sequences", "description"}
    assert load_protocol("revisit_3d").to_dict()["distance_dims"] == 3
    d = load_protocol("revisit_s30").to_dict()
    assert Protocol(**{**d, "test_sequences": tuple(d["test_sequences"])}) == load_protocol("revisit_s30")


# -- the overlap rule --------------------------------------------------------------------------
def _world(seed: int = 0, centre=(0.0, 0.0)) -> np.ndarray:
    """Points on the walls of a 60 m x 40 m courtyard and a ground plane around `centre`."""
    rng = np.random.default_rng(seed)
    cx, cy = centre
    walls = []
    for x0, y0, x1, y1 in ((-30, -20, 30, -20), (30, -20, 30, 20), (30, 20, -30, 20), (-30, 20, -30, -20)):
        t = rng.uniform(0, 1, 8000)
        z = rng.uniform(-1.7, 8.0, 8000)
        walls.append(np.c_[cx + x0 + t * (x1 - x0), cy + y0 + t * (y1 - y0), z])
    ground = np.c_[rng.uniform(cx - 29, cx + 29, 8000), rng.uniform(cy - 19, cy + 19, 8000), np.full(8000, -1.73)]
    return np.concatenate(walls + [ground])


def _scan(world: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """The world's points in the sensor frame of `pose` (no occlusion: the range image keeps the nearest)."""
    return (np.linalg.inv(pose) @ np.c_[world, np.ones(len(world))].T).T[:, :3]


def test_overlap_of_a_scan_with_itself_is_one_and_with_a_disjoint_place_zero() -> None:
    world = _world()
    far = _world(1, centre=(500.0, 0.0))
    poses = _poses(np.array([[0.0, 0.0, 0.0], [500.0, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    scans = [_scan(world, poses[0]), _scan(far, poses[1]), _scan(world, poses[2])]
    ov = pair_overlaps(scans.__getitem__, poses, np.array([[0, 0], [1, 0], [2, 0]]), KITTI_HDL64E, 1.0)
    assert ov[0] == 1.0
    assert ov[1] == 0.0
    assert ov[2] == 1.0


def test_overlap_moves_the_reference_by_the_relative_true_pose() -> None:
    world = _world()
    poses = _poses(np.array([[-4.0, 2.0, 0.3], [6.0, -3.0, 0.0]]), np.array([0.7, 2.5]))  # neither is the identity
    scans = [_scan(world, poses[0]), _scan(world, poses[1])]
    right = pair_overlaps(scans.__getitem__, poses, np.array([[0, 1], [1, 0]]), KITTI_HDL64E, 1.0)
    assert (right > 0.6).all()
    wrong = poses.copy()
    wrong[1] = np.linalg.inv(poses[1])  # the inverse pose: scans no longer line up
    assert (pair_overlaps(scans.__getitem__, wrong, np.array([[0, 1]]), KITTI_HDL64E, 1.0) < 0.3).all()


def test_range_image_keeps_the_nearest_point_and_drops_beyond_range() -> None:
    pts = np.array([[10.0, 0, 0], [5.0, 0, 0], [60.0, 0, 0]])
    img, vis = range_image(pts, KITTI_HDL64E)
    assert (img > 0).sum() == 1 and img.max() == pytest.approx(5.0)
    assert vis.tolist() == [[5.0, 0.0, 0.0]]


class _FakeSeq:
    """A tiny sequence: frames around a courtyard, driven twice (the second lap 2 m to the side)."""

    id = "fake"

    def __init__(self, n_lap: int = 20) -> None:
        a = np.linspace(0, 2 * np.pi, n_lap, endpoint=False)
        lap1 = np.c_[20 * np.cos(a), 12 * np.sin(a), np.zeros(n_lap)]
        lap2 = np.c_[18 * np.cos(a), 10 * np.sin(a), np.zeros(n_lap)]
        self.poses = _poses(np.concatenate([lap1, lap2]), np.concatenate([a + np.pi / 2] * 2))
        self.times = np.arange(2 * n_lap) * 0.1
        self.world = _world()
        self.reads = 0

    def points(self, i: int) -> np.ndarray:
        self.reads += 1
        return _scan(self.world, self.poses[i])

    def identity(self) -> str:
        return "fake-courtyard-v1"

    def __len__(self) -> int:
        return len(self.poses)


def test_overlap_protocol_scores_its_pairs_and_caches_the_overlaps(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("LCDBENCH_CACHE", str(tmp_path))
    seq = _FakeSeq()
    # independently: the candidate pairs (within 4.5 m, more than 10 frames apart) and their overlaps
    cand = np.array([(q, r) for q in range(len(seq)) for r in range(q - 10)
                     if np.linalg.norm(seq.poses[q, :2, 3] - seq.poses[r, :2, 3]) <= 4.5], np.int64)
    ov = pair_overlaps(seq.points, seq.poses, cand, KITTI_HDL64E, 1.0)
    thr = float(np.median(ov))  # half the candidates are loops: the threshold matters
    p = Protocol("ov", mode="revisit", truth="overlap", overlap_threshold=thr, overlap_radius_m=4.5,
                 exclusion_frames=10)
    gt = p.ground_truth(seq)
    assert gt.pairs.tolist() == cand[ov >= thr].tolist() and 0 < len(gt.pairs) < len(cand)
    assert list((tmp_path / "truth").glob("overlap-*.npz"))
    reads = seq.reads
    again = p.ground_truth(seq)
    assert seq.reads == reads and np.array_equal(again.pairs, gt.pairs)
    # correct = a loop pair, not merely a near candidate
    pred = np.full(len(seq), -1)
    loop, near = cand[ov >= thr][0], cand[ov < thr][0]
    pred[loop[0]], pred[near[0]] = loop[1], near[1]
    correct = gt.is_correct(pred)
    assert correct[loop[0]] and not correct[near[0]] and correct.sum() == 1


def test_beam_models() -> None:
    class Sensor:
        upper_deg, lower_deg = (2.0, -8.33), (-8.83, -24.8)

    class Sim:
        sensor = Sensor()

    class Wrapped:
        base = Sim()

    m = beam_model_of(Wrapped())
    assert (m.fov_up_deg, m.fov_down_deg, m.rows, m.cols) == (2.0, -24.8, 64, 900)
    assert beam_model_of(object()) == KITTI_HDL64E


# -- lcdbench truth: counts against a brute force, the CSV's pairs ------------------------------
def _lidar_positions(root: Path, seq: str) -> np.ndarray:
    """LiDAR positions in a z-up world (Tr^-1 P Tr) from KITTI camera poses P and calib.txt's Tr,
    computed here from the files."""
    cam = np.loadtxt(root / "poses" / f"{seq}.txt").reshape(-1, 3, 4)
    tr = next(ln for ln in (root / "calib" / "calib_00-02.txt").read_text().splitlines() if ln.startswith("Tr:"))
    T = np.eye(4)
    T[:3, :] = np.array(tr.split()[1:], float).reshape(3, 4)
    cam4 = np.tile(np.eye(4), (len(cam), 1, 1))
    cam4[:, :3, :] = cam
    return (np.linalg.inv(T) @ cam4 @ T)[:, :3, 3]


def _brute_force(pos: np.ndarray, radius: float, exclusion: int, times: np.ndarray | None = None,
                 seconds: float = 0.0) -> tuple[int, int]:
    frames = pairs = 0
    for q in range(len(pos)):
        r = np.arange(q)
        ok = r < q - exclusion
        if seconds:
            ok &= times[q] - times[r] > seconds
        d = np.sqrt(((pos[r] - pos[q]) ** 2).sum(1))
        hit = int((ok & (d <= radius)).sum())
        frames += hit > 0
        pairs += hit
    return frames, pairs


def test_truth_counts_on_kitti_00_equal_a_brute_force(kitti_root: Path, tmp_path: Path) -> None:
    from lcdbench.cli import cli

    out = tmp_path / "counts.json"
    res = CliRunner().invoke(cli, ["truth", "--poses", str(kitti_root / "poses" / "00.txt"), "--calib",
                                   str(kitti_root / "calib" / "calib_00-02.txt"), "--times",
                                   str(kitti_root / "times" / "00.txt"), "-p",
                                   "revisit,revisit_d4,revisit_3d,revisit_s30", "--json", str(out)])
    assert res.exit_code == 0, res.output
    counts = {c["protocol"]: (c["loop_frames"], c["loop_pairs"]) for c in json.loads(out.read_text())["counts"]}
    pos = _lidar_positions(kitti_root, "00")
    times = np.loadtxt(kitti_root / "times" / "00.txt")
    assert counts["revisit"] == _brute_force(pos[:, :2], 5.0, 50)
    assert counts["revisit_d4"] == _brute_force(pos[:, :2], 4.0, 50)
    assert counts["revisit_3d"] == _brute_force(pos, 5.0, 50)
    assert counts["revisit_s30"] == _brute_force(pos[:, :2], 5.0, 0, times, 30.0)
    assert counts["revisit"] == (805, 13127)  # the README's table


def test_the_csv_pairs_are_the_pairs_the_protocol_scores(tmp_path: Path) -> None:
    from lcdbench.cli import cli
    from lcdbench.datasets.poses import matrix_to_quat, write_tum

    rng = np.random.default_rng(3)
    n = 400
    a = np.linspace(0, 4 * np.pi, n)  # two laps of a circle, noisy: many pairs near 5 m
    xyz = np.c_[30 * np.cos(a) + rng.normal(0, 2, n), 30 * np.sin(a) + rng.normal(0, 2, n), np.zeros(n)]
    poses = _poses(xyz, a + np.pi / 2)
    path = tmp_path / "route.tum"
    write_tum(path, np.arange(n) * 0.1, poses)
    assert matrix_to_quat(poses).shape == (n, 4)
    csv = tmp_path / "pairs.csv"
    res = CliRunner().invoke(cli, ["truth", "--poses", str(path), "-p", "revisit", "--csv", str(csv)])
    assert res.exit_code == 0, res.output
    pairs = read_pairs_csv(csv)[("revisit", "route")]
    p = load_protocol("revisit")
    xy = poses[:, :2, 3]
    has = np.zeros(n, bool)
    has[pairs[:, 0]] = True
    assert has.tolist() == p.true_matches(xy).tolist()  # what the engine marks has_true_match
    allowed = p.candidates(n)
    in_csv = np.zeros((n, n), bool)
    in_csv[pairs[:, 0], pairs[:, 1]] = True
    for q in range(0, n, 7):  # every candidate of a query is correct exactly when it is a CSV pair
        for r in np.nonzero(allowed[q])[0]:
            pred = np.full(n, -1)
            pred[q] = r
            assert p.is_correct(xy, pred)[q] == in_csv[q, r]
    assert len(pairs) > 100


def test_counts_name_reverse_loops_and_their_offsets() -> None:
    from lcdbench.truth.stats import truth_counts

    xyz = np.zeros((120, 3))
    xyz[:, 0] = 100.0 * np.arange(120)
    xyz[100], xyz[110] = xyz[10] + [0.0, 2.0, 0.0], xyz[20] + [0.0, 1.0, 0.0]  # 2 m and 1 m across
    xyz[30] = xyz[20] + [0.0, 3.0, 0.0]  # a second, farther partner of frame 110 (2 m from it)
    yaw = np.zeros(120)
    yaw[100] = np.pi  # frame 100 passes frame 10 the other way; frame 110 passes frame 20 the same way
    c = truth_counts("x", load_protocol("revisit").ground_truth_of(_poses(xyz, yaw)), _poses(xyz, yaw))
    assert (c.loop_frames, c.loop_pairs, c.reverse_pair_share) == (2, 3, pytest.approx(1 / 3))
    assert c.geometry.opposite_share == 0.5
    assert c.geometry.planar_median_m == pytest.approx(1.5)
    assert c.geometry.heading_median_deg == pytest.approx(0.0)
