"""Scan Context++: polar and Cartesian contexts, keys, lateral augmentation, checked against the
authors' MATLAB algorithm (tro2022/) written out loop by loop on real KITTI scans."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lcdbench import registry
from lcdbench.descriptors.scancontext_pp import ScanContextPP, ScanContextPPCart, grid_average
from lcdbench.errors import ConfigError
from lcdbench.maps import MapBatch
from worlds import street_cloud

KITTI_FRAMES = (94, 95, 198)


def kitti_scans(root: Path) -> dict:
    """Scans 94, 95, 198 of KITTI 00 and "r": 95 turned by 17 sectors (102 degrees) about z."""
    velo = root / "sequences" / "00" / "velodyne"
    paths = [velo / f"{i:06d}.bin" for i in KITTI_FRAMES]
    if not all(p.exists() for p in paths):
        pytest.skip("KITTI scans 94/95/198 of sequence 00 are not present")
    out = {i: np.fromfile(p, np.float32).reshape(-1, 4) for i, p in zip(KITTI_FRAMES, paths)}
    out["r"] = rot_z(out[95], 2 * np.pi * 17 / 60)
    return out


def rot_z(points: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    q = np.array(points, np.float64)
    q[:, 0], q[:, 1] = c * points[:, 0] - s * points[:, 1], s * points[:, 0] + c * points[:, 1]
    return q.astype(np.float32)

#: 1 - similarity by the loop reference below (ptcloud2polarcontext + sc_dist, no augmentation):
#: 94-95, 94-198, and the turned 95 against 94.
REFERENCE = {95: 0.14262513289207368, 198: 0.49020865053975127, "r": 0.13150116996239936}
#: The same for the Cartesian context (ptcloud2cartcontext + sc_dist); "m": 95 moved 4 m along y.
CART_REFERENCE = {95: 0.14056223362569453, 198: 0.6748132615782418, "m": 0.12949430654968674}


# ---- the authors' algorithm, loop by loop (independent of the plugin) --------------------
def xy2theta(x, y):
    if x >= 0 and y >= 0: return 180/np.pi*np.arctan(y/x) if x != 0 else 90.0
    if x < 0 and y >= 0: return 180 - 180/np.pi*np.arctan(y/(-x))
    if x < 0 and y < 0: return 180 + 180/np.pi*np.arctan(y/x)
    return 360 - 180/np.pi*np.arctan((-y)/x)

def downsample(p, step=0.5):
    p = p[:, :3].astype(np.float64)
    lo = p.min(0)
    vox = {}
    for pt in p:
        k = tuple(np.floor((pt - lo) / step).astype(int))
        vox.setdefault(k, []).append(pt)
    return np.array([np.mean(vox[k], axis=0) for k in sorted(vox)])

def polar_context(p, nr=20, ns=60, max_range=80.0, h=1.9):
    p = downsample(p); p[:, 2] += h
    gap, ang = max_range / nr, 360 / ns
    bins = {}
    for x, y, z in p:
        r = np.sqrt(x*x + y*y)
        t = int(np.floor(r / gap)); ring = nr if t >= nr else t + 1
        s = int(np.ceil(xy2theta(x, y) / ang)); sec = 1 if s == 0 else (ns if (s > ns or s < 1) else s)
        bins.setdefault((ring, sec), []).append(z)
    img = np.zeros((nr, ns))
    for (ring, sec), zs in bins.items():
        if len(zs) >= 5: img[ring-1, sec-1] = max(zs)
    return img

def sc_dist(sc1, sc2):
    best = -np.inf
    for i in range(sc1.shape[1]):
        a = np.roll(sc1, i + 1, axis=1)
        tot, k = 0.0, 0
        for j in range(sc1.shape[1]):
            c1, c2 = a[:, j], sc2[:, j]
            if not c1.any() or not c2.any(): continue
            tot += c1 @ c2 / (np.linalg.norm(c1) * np.linalg.norm(c2)); k += 1
        best = max(best, tot / k)
    return 1 - best


def cart_context(p, num_x=40, num_y=40, x_max=100.0, y_max=40.0, h=1.9):
    p = downsample(p); p[:, 2] += h
    xu, yu = 2 * x_max / num_x, 2 * y_max / num_y
    img = np.zeros((num_x, num_y))
    for x, y, z in p:
        if x == 0 or y == 0 or not (-x_max < x < x_max) or not (-y_max < y < y_max): continue
        u = int(np.sign(x) * np.floor(abs(x) / xu)) + num_x // 2 + 1
        v = int(np.sign(y) * np.floor(abs(y) / yu)) + num_y // 2 + 1
        if img[u - 1, v - 1] < z: img[u - 1, v - 1] = z
    return img


def test_registered_flags_and_docs() -> None:
    pc, cc = registry.create("descriptor", "scancontext-pp"), registry.create("descriptor", "scancontext-pp-cc")
    assert isinstance(pc, ScanContextPP) and pc.rotation_invariant and pc.inputs == ("scan",)
    assert isinstance(cc, ScanContextPPCart) and not cc.rotation_invariant
    for d in (pc, cc):
        assert set(d.param_docs) == set(d.default_conf)


def test_kitti_matches_the_reference_numbers(kitti_root: Path) -> None:
    s = kitti_scans(kitti_root)
    sc = ScanContextPP({"lateral_augment": 0.0})
    f = sc.describe(MapBatch.from_scans(s[94], s[95], s[198], s["r"]))
    d = sc.distance(f[:1], f[1:])[0]
    assert d == pytest.approx([REFERENCE[95], REFERENCE[198], REFERENCE["r"]], abs=2e-6)
    # the turned copy: found 17 sectors back, about as near as the original
    dist, shift = sc.align(f[3:4], f[1:2])
    assert shift[0, 0] == 17 and dist[0, 0] < 0.05
    # augmentation can only bring references nearer: 94-198 drops, 94-95 keeps its own copy
    aug = ScanContextPP()
    fa = aug.describe(MapBatch.from_scans(s[94], s[95], s[198]))
    da = aug.distance(fa[:1], fa[1:])[0]
    assert da[0] == pytest.approx(REFERENCE[95], abs=2e-6) and da[1] < REFERENCE[198] - 1e-4


def test_kitti_cartesian_matches_the_reference_numbers(kitti_root: Path) -> None:
    s = kitti_scans(kitti_root)
    moved = s[95].copy()
    moved[:, 1] += 4.0
    cc = ScanContextPPCart()
    f = cc.describe(MapBatch.from_scans(s[94], s[95], s[198], moved))
    d = cc.distance(f[:1], f[1:])[0]
    assert d == pytest.approx([CART_REFERENCE[95], CART_REFERENCE[198], CART_REFERENCE["m"]], abs=2e-6)


@pytest.mark.slow
def test_reference_numbers_from_the_loops(kitti_root: Path) -> None:
    """The pinned numbers, recomputed by the loop references (about 20 s)."""
    s = kitti_scans(kitti_root)
    pc = {k: polar_context(v) for k, v in s.items()}
    for k, want in REFERENCE.items():
        assert sc_dist(pc[94], pc[k]) == pytest.approx(want, abs=1e-12)
    assert ScanContextPP().polar_context(_cloud(s[95])) == pytest.approx(pc[95].astype(np.float32), abs=1e-5)
    s["m"] = s[95].copy()
    s["m"][:, 1] += 4.0
    cc = {k: cart_context(s[k]) for k in (94, 95, 198, "m")}
    for k, want in CART_REFERENCE.items():
        assert sc_dist(cc[94], cc[k]) == pytest.approx(want, abs=1e-12)


def _cloud(scan: np.ndarray) -> np.ndarray:
    c = grid_average(scan)
    c[:, 2] += 1.9
    return c


def test_grid_average_and_bins() -> None:
    """Voxels from the minimum corner, averaged; a bin needs 5 points; far points in the last ring."""
    pts = np.array([[0.1, 0.1, 0.0], [0.3, 0.2, 0.2], [0.6, 0.1, 0.0]])
    assert grid_average(pts) == pytest.approx(np.array([[0.2, 0.15, 0.1], [0.6, 0.1, 0.0]]))
    sc = ScanContextPP({"lateral_augment": 0.0})
    ring = np.array([[100.0 + k, 0.5, 1.0 + k] for k in range(5)])  # beyond 80 m, sector 0
    ctx = sc.polar_context(ring)
    assert ctx[19, 0] == pytest.approx(5.0) and np.count_nonzero(ctx) == 1
    assert not sc.polar_context(ring[:4]).any()  # 4 points: noise
    north = np.array([[0.0, 10.0 + 0.1 * k, 2.0] for k in range(5)])  # azimuth exactly 90: ceil(90 / 6) - 1 = 14
    assert sc.polar_context(north)[2, 14] == pytest.approx(2.0)


def test_cartesian_bins() -> None:
    """sign(v) * floor(|v| / unit) + bins // 2: the central bins span (-unit, unit); outside the
    open ranges, or on an axis, a point is dropped; a bin is max(0, highest z)."""
    cc = ScanContextPPCart()
    pts = np.array([[3.0, 3.0, 1.0], [-3.0, -3.0, 2.0], [-3.0, 1.0, -4.0], [3.0, 50.0, 9.0], [101.0, 1.0, 9.0],
                    [0.0, 5.0, 9.0], [99.0, -39.0, 3.0]])
    img = cc.cart_context(pts)
    assert img[20, 21] == 1.0 and img[20, 19] == 2.0 and img[39, 1] == 3.0
    assert img[20, 20] == 0.0  # only a negative height there
    assert np.count_nonzero(img) == 3


def test_rotation_invariance() -> None:
    sc = ScanContextPP()
    cloud = street_cloud(2)
    f = sc.describe(MapBatch.from_scans(cloud, rot_z(cloud, 13 * 2 * np.pi / 60), street_cloud(7)))
    d = sc.distance(f[1:2], f[[0, 2]])[0]
    assert d[0] < 0.05 and d[0] < 0.2 * d[1]
    assert sc.align(f[1:2], f[:1])[1][0, 0] == 13
    keys = sc.ring_keys(f)
    assert np.linalg.norm(keys[1] - keys[0]) < 0.2 * np.linalg.norm(keys[2] - keys[0])


def test_cartesian_context_lateral_shift_is_a_column_shift() -> None:
    """The cloud moved 4 m sideways (2 columns of 2 m): the context's columns move by 2 and the
    distance found at that shift is far below another place's."""
    cc = ScanContextPPCart()
    cloud = street_cloud(3)
    moved = cloud + np.array([0.0, 4.0, 0.0], np.float32)
    f = cc.describe(MapBatch.from_scans(cloud, moved, street_cloud(8)))
    a, b = f[0].reshape(40, 40), f[1].reshape(40, 40)
    inner = slice(4, 17)  # away from the central double-width column and the edges
    assert np.mean(np.isclose(b[:, 2:][:, inner], a[:, inner], atol=1e-3)) > 0.9
    dist, shift = cc.align(f[1:2], f[:1])
    assert shift[0, 0] == 2
    other = cc.distance(f[1:2], f[2:3])[0, 0]
    assert dist[0, 0] < 0.3 * other
    # a turn is not a column shift of the Cartesian context
    turned = cc.describe(MapBatch.from_scans(rot_z(cloud, 1.2)))
    assert cc.distance(turned, f[:1])[0, 0] > 3 * dist[0, 0]


def test_lateral_augmentation_meets_a_query_from_another_lane() -> None:
    """A query 2 m to the side of the reference's sensor: the reference's +2 m copy is its
    context exactly (the same grid-averaged cloud moved), so the distance is about 0."""
    pc = ScanContextPP()
    cloud = street_cloud(5).astype(np.float64)
    f = pc.describe(MapBatch.from_scans(cloud.astype(np.float32)))
    shifted = _cloud(cloud) - np.array([0.0, 2.0, 0.0])
    q = pc.polar_context(shifted).reshape(1, -1)
    query = np.concatenate([q, q, q], axis=1)
    assert pc.distance(query, f)[0, 0] < 1e-5
    assert ScanContextPP({"lateral_augment": 0.0}).distance(q, f[:, :1200])[0, 0] > 0.02


@pytest.mark.parametrize("cls, conf", [(ScanContextPP, {"num_rings": 0}), (ScanContextPP, {"min_points": 0}),
                                       (ScanContextPP, {"lateral_augment": -1}), (ScanContextPP, {"input": "points"}),
                                       (ScanContextPPCart, {"num_y": 2.5}), (ScanContextPPCart, {"x_range": 0})])
def test_bad_conf(cls, conf: dict) -> None:
    with pytest.raises(ConfigError):
        cls(conf)


@pytest.mark.parametrize("name", ["scancontext-pp", "scancontext-pp-cc", "lidar-iris"])
def test_runs_through_lcdbench_run(tmp_path: Path, name: str) -> None:
    """20 simulated frames of 00 under T0_R0 with the nearest matcher: the scan-input peers run
    end to end and are saved with their configuration."""
    import json

    from click.testing import CliRunner

    from lcdbench.cli import cli

    out = tmp_path / "run"
    res = CliRunner().invoke(cli, ["run", "--descriptor", name, "--protocol", "T0_R0", "--sequence", "00", "--frames",
                                   "20", "--matcher", "nearest", "--out", str(out)])
    assert res.exit_code == 0, res.output + repr(res.exception)
    result = json.loads((out / "result.json").read_text())
    assert result["descriptor"] == name and result["n_frames"] == {"00": 20}
    assert result["descriptor_conf"] == registry.load("descriptor", name).default_conf
    assert result["metrics"]["n_correct"] > 0
