"""M2DP: the authors' signature matrix, the 192-d [u1; v1] signature, rotation invariance."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from lcdbench import registry
from lcdbench.cli import cli
from lcdbench.descriptors.m2dp import M2DP, _principal_frame
from lcdbench.errors import ConfigError
from lcdbench.maps import MapBatch
from worlds import street_cloud


def batch(*clouds: np.ndarray) -> MapBatch:
    """The clouds as both cloud inputs: map cells (`points`) and raw scans (`scan`, the default)."""
    out = MapBatch.from_clouds(*clouds)
    scans = MapBatch.from_scans(*clouds)
    out.scan, out.scan_offsets = scans.scan, scans.scan_offsets
    return out


scene = street_cloud


def reference_signature_matrix(data: np.ndarray) -> np.ndarray:
    """GetSignatureMatrix of M2DP.m with CountVote2D.c's bin search, in double precision,
    on an already centred and PCA-aligned cloud."""
    num_t, num_r = 16, 8
    max_rho = np.sqrt((data**2).sum(1).max())
    theta_list = np.linspace(-np.pi, np.pi, num_t + 1)
    rho_list = np.linspace(0, np.sqrt(max_rho), num_r + 1) ** 2
    rho_list[-1] += 0.001
    rows = []
    for azm in np.linspace(-np.pi / 2, np.pi / 2, 4):
        for elv in np.linspace(0, np.pi / 2, 16):
            vec_n = np.array([np.cos(elv) * np.cos(azm), np.cos(elv) * np.sin(azm), np.sin(elv)])
            px = np.array([1.0, 0, 0]) - vec_n[0] * vec_n
            py = np.cross(vec_n, px)
            x, y = data @ px, data @ py
            theta, rho = np.arctan2(y, x), np.hypot(x, y)
            it = np.array([next((i for i in range(num_t - 1) if t < theta_list[i + 1]), num_t - 1) for t in theta])
            ir = np.array([next((i for i in range(num_r - 1) if r < rho_list[i + 1]), num_r - 1) for r in rho])
            rows.append(np.bincount(ir * num_t + it, minlength=num_t * num_r) / len(data))
    return np.array(rows)


def random_rotation(seed: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def test_registered_and_shape() -> None:
    m = registry.create("descriptor", "m2dp")
    assert isinstance(m, M2DP) and m.inputs == ("scan",) and m.rotation_invariant
    assert M2DP({"input": "points"}).inputs == ("points",)
    f = m.describe(batch(scene(0), scene(1)))
    assert f.shape == (2, 192) and f.dtype == np.float32
    # [u1; v1]: two unit vectors, sign fixed so the (non-negative) Perron vectors come out >= 0
    assert np.linalg.norm(f[:, :64], axis=1) == pytest.approx(1.0, abs=1e-5)
    assert np.linalg.norm(f[:, 64:], axis=1) == pytest.approx(1.0, abs=1e-5)
    assert (f > -1e-6).all()


def test_signature_matrix_matches_the_reference() -> None:
    cloud = scene(2, n=1200)
    m = M2DP()
    a = m.signature_matrix(cloud)
    want = reference_signature_matrix(_principal_frame(cloud.astype(np.float64)))
    assert a.shape == (64, 128)
    assert a.sum(1) == pytest.approx(1.0)
    # float32 binning may move a point lying within rounding of a bin edge
    assert np.abs(a - want).sum() * len(cloud) <= 4
    u, _, vt = np.linalg.svd(want)
    ref = np.concatenate([u[:, 0], vt[0]])
    ref *= np.sign(ref.sum())
    assert m.signature(cloud) == pytest.approx(ref, abs=1e-3)


def test_principal_frame() -> None:
    rng = np.random.default_rng(3)
    p = rng.normal(size=(500, 3)) * [9.0, 3.0, 1.0] + [4, 5, 6]
    p[:, 0] += rng.exponential(3.0, 500)  # skew, so the axis signs are defined
    p[:, 1] += rng.exponential(1.0, 500)
    d = _principal_frame(p)
    assert d.mean(0) == pytest.approx(0.0, abs=1e-9)
    cov = np.cov(d.T)
    assert np.abs(cov - np.diag(np.diag(cov))).max() < 1e-8
    assert cov[0, 0] > cov[1, 1] > cov[2, 2]
    assert (d[:, :2] ** 3).sum(0).min() > 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rotation_invariant(seed: int) -> None:
    m = M2DP()
    cloud = scene(10 + seed)
    r = random_rotation(seed)
    c, s = np.cos(2.0 + seed), np.sin(2.0 + seed)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    moved = [(cloud.astype(np.float64) @ q.T + [3.0, -7.0, 1.0]).astype(np.float32) for q in (r, rz)]
    f = m.describe(batch(cloud, *moved, scene(20 + seed)))
    d = m.distance(f[:1], f)[0]
    assert d[1] < 1e-4 and d[2] < 1e-4, d
    assert d[3] > 100 * max(d[1], d[2], 1e-6), d


def test_small_and_nan_frames() -> None:
    m = M2DP()
    cloud = scene(4)
    dirty = np.concatenate([cloud, np.full((5, 3), np.nan, np.float32)])
    f = m.describe(batch(cloud, np.zeros((0, 3)), cloud[:2], dirty))
    assert not f[1].any() and not f[2].any()
    assert f[3] == pytest.approx(f[0])
    assert m.distance(f[1:2], f[:1])[0, 0] == pytest.approx(2.0, abs=1e-5)


def test_other_sizes() -> None:
    m = M2DP({"num_azimuths": 2, "num_elevations": 3, "num_angle_bins": 4, "num_radius_bins": 5})
    assert m.describe(batch(scene(5))).shape == (1, 2 * 3 + 4 * 5)


@pytest.mark.parametrize("conf", [{"num_azimuths": 0}, {"num_radius_bins": 2.0}, {"num_angle_bins": True}, {"bins": 3},
                                  {"input": "voxels"}, {"sign_rule": "max"}])
def test_bad_conf(conf: dict) -> None:
    with pytest.raises(ConfigError):
        M2DP(conf)


def test_kitti_consecutive_scans_are_closer(kitti_root: Path) -> None:
    velo = kitti_root / "sequences" / "00" / "velodyne"
    paths = [velo / f"{i:06d}.bin" for i in (94, 95, 198)]
    if not all(p.exists() for p in paths):
        pytest.skip("KITTI scans 94/95/198 of sequence 00 are not present")
    scans = [np.fromfile(p, np.float32).reshape(-1, 4)[:, :3] for p in paths]
    m = M2DP()
    f = m.describe(batch(*scans))
    d = m.distance(f[:1], f[1:])[0]
    assert d[0] < d[1], d


@pytest.mark.parametrize("protocol", ["T1_R1", "revisit"])
def test_runs_through_lcdbench_run(tmp_path: Path, protocol: str) -> None:
    """60 simulated frames of 00 (viewpoint; under SeqSLAM's former 20 m window, as its 80 m
    default needs 104 frames) at the default parameters, or the first 340 of 09, which hold its
    first revisits (frames 308-339), so that the revisit metrics are defined; there with 4 of the
    default 16 elevations (a quarter of the projection planes, so a quarter of M2DP's ~200 ms a
    scan: the run, not M2DP's numbers, is under test)."""
    out = tmp_path / "run"
    want = dict(registry.load("descriptor", "m2dp").default_conf)
    if protocol == "revisit":
        seq, frames, extra = "09", 340, ["--set", "num_elevations=4"]
        want["num_elevations"] = 4
    else:
        seq, frames, extra = "00", 60, ["--matcher-set", "ds=20m"]
    args = ["run", "--descriptor", "m2dp", "--protocol", protocol, "--sequence", seq, "--frames", str(frames), *extra,
            "--out", str(out)]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0, res.output + repr(res.exception)
    result = json.loads((out / "result.json").read_text())
    assert result["descriptor"] == "m2dp" and result["n_frames"] == {seq: frames}
    if protocol == "revisit":
        assert result["metrics"]["n_correct"] > 0 and result["metrics"]["roc_auc"] is not None
    assert result["descriptor_conf"] == want


def test_sign_rules_on_real_scans_turned_about_z(kitti_root: Path) -> None:
    """Scan 95 (0.5 m after 94) turned by 180 degrees about z is scan 94's place seen in the
    reverse direction. `skew` is rotation invariant: the turn changes nothing and 95 stays
    nearer than the other place (198). `pca` (the original's signs) depends on the heading:
    the turn moves 95 far away, beyond 198."""
    velo = kitti_root / "sequences" / "00" / "velodyne"
    paths = [velo / f"{i:06d}.bin" for i in (94, 95, 198)]
    if not all(p.exists() for p in paths):
        pytest.skip("KITTI scans 94/95/198 of sequence 00 are not present")
    s94, s95, s198 = (np.fromfile(p, np.float32).reshape(-1, 4) for p in paths)
    turned = s95.copy()
    turned[:, :2] = -s95[:, :2]
    dist = {}
    for rule in ("skew", "pca"):
        m = M2DP({"sign_rule": rule})
        f = m.describe(MapBatch.from_scans(s94, s95, turned, s198))
        dist[rule] = m.distance(f[:1], f[1:])[0]  # to 95, turned 95, 198
    assert dist["skew"][1] == pytest.approx(dist["skew"][0], abs=1e-4) and dist["skew"][1] < dist["skew"][2]
    assert dist["pca"][0] < dist["pca"][2] < dist["pca"][1]


def test_pca_sign_rule_is_matlabs_convention() -> None:
    """Each principal axis' largest coefficient (in absolute value) is positive."""
    p = scene(4).astype(np.float64)
    c = p - p.mean(0)
    data = _principal_frame(p, "pca")
    axes = np.linalg.lstsq(c, data, rcond=None)[0]  # data = c @ axes
    big = np.abs(axes).argmax(axis=0)
    assert (axes[big, np.arange(3)] > 0).all()
    np.testing.assert_allclose(np.abs(axes.T @ axes), np.eye(3), atol=1e-8)
