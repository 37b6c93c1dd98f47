"""LiDAR-Iris: iris image, log-Gabor signature, shift-aligned Hamming distance, checked against
the authors' C++ algorithm (LidarIris.cpp) written out loop by loop on real KITTI scans."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lcdbench import registry
from lcdbench.descriptors.lidar_iris import LidarIris, iris_image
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

#: Hamming distances by the loop reference below (GetIris, LogGaborFilter with an explicit DFT,
#: phase-correlation shift, GetHammingDistance over s0 - 2 .. s0 + 2): (query, ref) -> (s0, d).
REFERENCE = {(94, 95): (1, 0.14368764169835122), (94, 198): (9, 0.5334490710063876),
             ("r", 95): (258, 0.0015945591176185568)}


# ---- the authors' algorithm, loop by loop (independent of the plugin) --------------------
def iris(p):
    img = np.zeros((80, 360), np.uint8)
    for x, y, z in p[:, :3].astype(np.float32):
        dis = np.sqrt(x*x + y*y); yaw = np.degrees(np.arctan2(y, x)) + 180
        qd = min(max(int(np.floor(dis)), 0), 79); qa = min(max(int(np.ceil(z + 5)), 0), 7)
        qy = min(max(int(np.floor(yaw + 0.5)), 0), 359)
        img[qd, qy] |= 1 << qa
    return img

def iris_code(img, nscale=4, minw=18, mult=1.6, sig=0.75):
    n = 360
    radius = np.array([1.0] + [i / n for i in range(1, n // 2 + 1)])
    T, M = [None] * (2 * nscale), [None] * (2 * nscale)
    w = minw
    for s in range(nscale):
        fo = 1.0 / w
        lg = np.zeros(n); lg[: n // 2 + 1] = np.exp(-np.log(radius / fo) ** 2 / (2 * np.log(sig) ** 2)); lg[0] = 0
        k = np.arange(n)
        dft = np.exp(-2j * np.pi * np.outer(k, k) / n)
        eo = np.array([np.conj(dft) @ ((dft @ row) * lg) for row in img.astype(float)])  # unscaled inverse
        T[s], T[s + nscale] = eo.real > 0, eo.imag > 0
        M[s] = M[s + nscale] = np.abs(eo) < 1e-4
        w *= mult
    return np.vstack(T), np.vstack(M)

def phase_shift(img_q, img_r):
    """Column shift s with roll(query, s) ~ ref: peak of the 2D phase correlation at row shift 0."""
    fq, fr = np.fft.fft2(img_q.astype(float)), np.fft.fft2(img_r.astype(float))
    c = fr * np.conj(fq)
    mag = np.abs(c)
    r = np.fft.ifft2(np.where(mag > 0, c / np.where(mag > 0, mag, 1), 0)).real
    return int(np.argmax(r[0]))

def hamming_near(t1, m1, t2, m2, s0):
    best = np.inf
    for s in range(s0 - 2, s0 + 3):
        a, b = np.roll(t1, s, axis=1), np.roll(m1, s, axis=1)
        mask = b | m2
        d = ((a ^ t2) & ~mask).sum() / (mask.size - mask.sum())
        best = min(best, d)
    return best


def test_registered_flags_and_docs() -> None:
    d = registry.create("descriptor", "lidar-iris")
    assert isinstance(d, LidarIris) and d.rotation_invariant and d.inputs == ("scan",)
    assert set(d.param_docs) == set(d.default_conf)


def test_kitti_matches_the_reference_numbers(kitti_root: Path) -> None:
    s = kitti_scans(kitti_root)
    li = LidarIris()
    keys = [94, 95, 198, "r"]
    f = dict(zip(keys, li.describe(MapBatch.from_scans(*(s[k] for k in keys)))))
    for (a, b), (s0, want) in REFERENCE.items():
        assert li.initial_shifts(li.images(f[a][None]), li.images(f[b][None]))[0, 0] == s0
        # a few bits of responses within rounding of zero differ between the DFTs
        assert li.distance(f[a][None], f[b][None])[0, 0] == pytest.approx(want, abs=2e-5)
    assert REFERENCE[(94, 95)][1] < 0.5 * REFERENCE[(94, 198)][1]


@pytest.mark.slow
def test_reference_numbers_from_the_loops(kitti_root: Path) -> None:
    """The pinned numbers, recomputed by the loop reference (about 30 s)."""
    s = kitti_scans(kitti_root)
    img = {k: iris(v) for k, v in s.items()}
    code = {k: iris_code(v) for k, v in img.items()}
    for (a, b), (s0, want) in REFERENCE.items():
        assert phase_shift(img[a], img[b]) == s0
        assert hamming_near(*code[a], *code[b], s0) == pytest.approx(want, abs=1e-12)
    assert (iris_image(s[95]) == img[95]).mean() > 0.999


def test_iris_bits() -> None:
    """Range 12.4 m -> row 12; azimuth 0 (yaw 180) -> column 180; z = -2.5 -> bit ceil(2.5) = 3;
    far and high points clamp to the last row and bit."""
    img = iris_image(np.array([[12.4, 0.0, -2.5], [12.4, 0.001, -2.2], [0.0, -150.0, 9.0]]))
    assert img[12, 180] == 1 << 3
    assert img[79, 90] == 1 << 7
    assert np.count_nonzero(img) == 2


def test_rotation_invariance() -> None:
    li = LidarIris()
    cloud = street_cloud(4)
    f = li.describe(MapBatch.from_scans(cloud, rot_z(cloud, np.deg2rad(40.0)), street_cloud(9)))
    d, shift = li.align(f[1:2], f[[0, 2]])
    assert shift[0, 0] == 320  # turned 40 degrees counter-clockwise: 40 columns back
    assert d[0, 0] < 0.05 and d[0, 0] < 0.2 * d[0, 1]


def test_features_round_trip_and_empty_frames() -> None:
    li = LidarIris()
    f = li.describe(MapBatch.from_scans(street_cloud(1), np.zeros((0, 3), np.float32)))
    assert f.shape == (2, 14400) and (li.images(f[:1])[0] == iris_image(street_cloud(1))).all()
    assert li.distance(f[1:], f)[0] == pytest.approx([1.0, 1.0])  # nothing unmasked in common


@pytest.mark.parametrize("conf", [{"nscale": 0}, {"mult": "x"}, {"sigma_onf": 1.0}, {"shift_window": -1}, {"input": "scan"}])
def test_bad_conf(conf: dict) -> None:
    with pytest.raises(ConfigError):
        LidarIris(conf)


def test_filters() -> None:
    """One-sided log-Gabor: no DC, nothing above 180 columns^-1, 1 at the centre frequency
    (360 / 18 = 20 for the first scale)."""
    f = LidarIris().filters
    assert f.shape == (4, 360) and (f[:, 0] == 0).all() and (f[:, 181:] == 0).all()
    assert f[0, 20] == 1.0 and f[0].argmax() == 20


def test_hamming_search_window_edges() -> None:
    """The reference is the query turned by s0 + 2 (found, distance 0) or s0 + 3 (outside the
    window); masked bits never count."""
    from lcdbench.descriptors.iris_hamming import hamming_search, pack_columns

    rng = np.random.default_rng(3)
    t = rng.random((1, 70, 360)) < 0.5
    m = np.zeros_like(t)
    m[0, :5] = True
    packed = [pack_columns(x) for x in (t, m)]
    for turn, found in ((12, True), (13, False), (6, True), (5, False)):
        ref = np.roll(t, turn, axis=2)
        ref[0, :5] = ~ref[0, :5]  # differences under the mask only
        d, s = hamming_search(*packed, pack_columns(ref), pack_columns(np.roll(m, turn, axis=2)),
                              np.array([[10 if turn > 8 else 8]]), 2, 70)
        assert (d[0, 0] == 0.0) == found and (s[0, 0] == turn) == found, (turn, d, s)


def test_row_distances_equal_the_matrix() -> None:
    """The streaming path's blocks give the full distance entry for entry."""
    li = LidarIris()
    f = li.describe(MapBatch.from_scans(*[street_cloud(i) for i in range(6)]))
    full = li.distance(f, f)
    rows = li.row_distances(f)
    np.testing.assert_array_equal(rows(f[2:5], 4), full[2:5, :4])
    np.testing.assert_array_equal(rows(f[:1], 6), full[:1])
