"""Protocols: name parsing, TOML loading and errors, viewpoint noise, revisit ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lcdbench.errors import ConfigError
from lcdbench.protocol import (
    PAPER_PROTOCOLS,
    Protocol,
    available_protocols,
    expand_protocols,
    load_protocol,
    load_protocol_file,
    parse_protocol_name,
)

KITTI = Path(__file__).resolve().parents[1].parent / "shared" / "kitti"


# -- names ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "name, canonical, t, r",
    [
        ("T10_R1.5", "T10_R1.5", 10.0, 1.5),
        ("T1_R1", "T1_R1", 1.0, 1.0),
        ("T0_R0", "T0_R0", 0.0, 0.0),
        ("T10.0_R1.50", "T10_R1.5", 10.0, 1.5),
        ("T0.25_R0.125", "T0.25_R0.125", 0.25, 0.125),
        ("T2.123456789_R3", "T2.123456789_R3", 2.123456789, 3.0),
    ],
)
def test_viewpoint_name_round_trip(name: str, canonical: str, t: float, r: float) -> None:
    p = parse_protocol_name(name)
    assert p is not None
    assert str(p) == canonical
    assert (p.mode, p.translation_m, p.heading_rad) == ("viewpoint", t, r)
    again = parse_protocol_name(str(p))
    assert again == p


def test_revisit_name() -> None:
    p = parse_protocol_name("revisit_d3")
    assert p is not None and str(p) == "revisit_d3"
    assert (p.mode, p.d_thresh_m, p.exclusion_frames) == ("revisit", 3.0, 50)
    assert load_protocol("revisit_d4").d_thresh_m == 4.0


@pytest.mark.parametrize(
    "name", ["T1_R1\n", "xT1_R1", "T1_R1x", "T-1_R1", "T1R1", "T1_R", "T1e3_R1", "t1_r1", "revisit_d", "T.5_R1"]
)
def test_bad_names_do_not_parse(name: str) -> None:
    assert parse_protocol_name(name) is None


def test_revisit_d0_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="d_thresh_m"):
        parse_protocol_name("revisit_d0")


# -- the shipped files -----------------------------------------------------------------------
def test_shipped_protocols_load() -> None:
    files = available_protocols()
    assert set(PAPER_PROTOCOLS) | {"T0_R0", "revisit"} <= set(files)
    for name in files:
        p = load_protocol(name)
        assert str(p) == name
    # The files agree with what their names parse to.
    for name in PAPER_PROTOCOLS:
        p = load_protocol(name)
        q = parse_protocol_name(name)
        assert (p.mode, p.translation_m, p.heading_rad, p.d_thresh_m) == (
            q.mode,
            q.translation_m,
            q.heading_rad,
            q.d_thresh_m,
        )
        assert p.noise == "uniform" and p.test_sequences == ("00", "09", "10")
    rv = load_protocol("revisit")
    assert (rv.mode, rv.d_thresh_m, rv.exclusion_frames) == ("revisit", 5.0, 50)
    assert not load_protocol("T0_R0").is_noisy
    assert [str(p) for p in expand_protocols("paper")] == list(PAPER_PROTOCOLS)


def test_toml_file_by_path(tmp_path: Path) -> None:
    f = tmp_path / "mine.toml"
    f.write_text('mode = "viewpoint"\ntranslation_m = 2\nheading_rad = 0.5\nnoise = "gaussian"\nseed = 3\n'
                 'test_sequences = ["05"]\n')
    p = load_protocol(str(f))
    assert (p.name, p.translation_m, p.heading_rad, p.noise, p.seed, p.test_sequences) == (
        "mine", 2.0, 0.5, "gaussian", 3, ("05",)
    )
    assert isinstance(p.translation_m, float)
    # Found by name through an extra folder too.
    assert load_protocol("mine", extra=(tmp_path,)) == p


def test_protocol_path_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "envproto.toml").write_text('mode = "revisit"\nd_thresh_m = 4\n')
    monkeypatch.setenv("LCDBENCH_PROTOCOL_PATH", str(tmp_path))
    assert load_protocol("envproto").mode == "revisit"


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("mode = ", "invalid TOML"),
        ('mode = "sideways"', "mode"),
        ('noise = "laplace"', "noise"),
        ("translation_m = -1", "translation_m"),
        ('translation_m = "far"', "translation_m"),
        ("heading_rad = nan", "heading_rad"),
        ("d_thresh_m = 0", "d_thresh_m"),
        ("seed = -1", "seed"),
        ("seed = 1.5", "seed"),
        ("exclusion_frames = true", "exclusion_frames"),
        ("test_sequences = []", "test_sequences"),
        ("test_sequences = [0, 9]", "test_sequences"),
        ('test_sequences = "00"', "test_sequences"),
        ("colour = 3", "unknown protocol field"),
        ('name = "other"', "differs from the file name"),
        ("description = 3", "description"),
    ],
)
def test_bad_toml_is_one_line_config_error_naming_the_file(tmp_path: Path, text: str, fragment: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text + "\n")
    with pytest.raises(ConfigError) as e:
        load_protocol_file(f)
    msg = str(e.value)
    assert str(f) in msg and fragment in msg
    assert "\n" not in msg


def test_toml_values_must_agree_with_a_parseable_name(tmp_path: Path) -> None:
    f = tmp_path / "T1_R1.toml"
    f.write_text("translation_m = 2.0\nheading_rad = 1.0\n")
    with pytest.raises(ConfigError, match="contradict the name"):
        load_protocol_file(f)


def test_invalid_utf8_and_missing_file(tmp_path: Path) -> None:
    f = tmp_path / "bin.toml"
    f.write_bytes(b"\xff\xfe\x00mode")
    with pytest.raises(ConfigError, match="bin.toml"):
        load_protocol_file(f)
    with pytest.raises(ConfigError, match="not found"):
        load_protocol(str(tmp_path / "absent.toml"))
    d = tmp_path / "dir.toml"
    d.mkdir()
    with pytest.raises(ConfigError, match="dir.toml"):
        load_protocol_file(d)


def test_unknown_name_lists_known_and_closest() -> None:
    with pytest.raises(ConfigError) as e:
        load_protocol("revisti")
    msg = str(e.value)
    assert "did you mean 'revisit'" in msg
    for name in PAPER_PROTOCOLS:
        assert name in msg
    with pytest.raises(ConfigError, match="did you mean 'T10_R1.5'"):
        load_protocol("T10_R1.5x")


# -- viewpoint noise -------------------------------------------------------------------------
def _track(n: int) -> np.ndarray:
    s = np.linspace(0, 50, n)
    return np.stack([s, np.sin(s / 10) * 20, np.full(n, 3.0)], axis=1)  # yaw near pi wraps


def test_viewpoints_deterministic_and_bounded() -> None:
    xy_yaw = _track(500)
    p = parse_protocol_name("T5_R1.5")
    a = p.query_viewpoints(xy_yaw, "00")
    b = p.query_viewpoints(xy_yaw, "00")
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, p.query_viewpoints(xy_yaw, "09"))  # per sequence stream
    assert not np.array_equal(a, p.with_seed(1).query_viewpoints(xy_yaw, "00"))
    d = a[:, :2] - xy_yaw[:, :2]
    assert np.abs(d).max() <= 5.0 and np.abs(d).max() > 4.5  # uses the whole range
    dth = np.angle(np.exp(1j * (a[:, 2] - xy_yaw[:, 2])))
    assert np.abs(dth).max() <= 1.5 + 1e-12 and np.abs(dth).max() > 1.4
    assert np.all(np.abs(a[:, 2]) <= np.pi)
    # A prefix of the sequence sees the same noise (per frame, in order).
    np.testing.assert_array_equal(p.query_viewpoints(xy_yaw[:100], "00"), a[:100])


def test_gaussian_noise_and_no_noise() -> None:
    xy_yaw = _track(2000)
    g = Protocol(name="g", translation_m=2.0, heading_rad=0.1, noise="gaussian")
    d = g.query_viewpoints(xy_yaw, "00")[:, :2] - xy_yaw[:, :2]
    assert 1.8 < d.std() < 2.2
    p0 = load_protocol("T0_R0")
    np.testing.assert_allclose(p0.query_viewpoints(xy_yaw, "00"), xy_yaw)


# -- ground truth ----------------------------------------------------------------------------
def test_viewpoint_ground_truth_and_correctness() -> None:
    p = load_protocol("T1_R1")
    xy = np.array([[0.0, 0.0], [3.0, 0.0], [10.0, 0.0]])
    assert p.candidates(3) is None
    assert p.true_matches(xy).all()
    np.testing.assert_array_equal(p.is_correct(xy, np.array([1, -1, 1])), [True, False, False])


def _brute_force_revisits(xy: np.ndarray, d: float, excl: int) -> np.ndarray:
    n = len(xy)
    out = np.zeros(n, dtype=bool)
    for q in range(n):
        ref = xy[: max(q - excl, 0)]
        if len(ref):
            out[q] = bool((np.hypot(*(ref - xy[q]).T) <= d).any())
    return out


def test_revisit_candidates_and_true_matches_small() -> None:
    p = Protocol(name="r", mode="revisit", d_thresh_m=1.5, exclusion_frames=2)
    cand = p.candidates(6)
    assert cand[3].tolist() == [True, False, False, False, False, False]
    assert not cand[:3].any()
    # A loop: frame 5 comes back near frame 0; frame 2 is near frame 1 but inside the window.
    xy = np.array([[0, 0], [5, 0], [5.5, 0], [10, 0], [10, 5], [0.5, 1]], dtype=float)
    np.testing.assert_array_equal(p.true_matches(xy), [0, 0, 0, 0, 0, 1])
    np.testing.assert_array_equal(p.true_matches(xy), _brute_force_revisits(xy, 1.5, 2))


def test_revisit_true_matches_on_kitti_00() -> None:
    poses = KITTI / "poses" / "00.txt"
    if not poses.is_file():
        pytest.skip(f"real KITTI poses absent ({poses})")
    raw = np.loadtxt(poses)
    xy = raw[:, [3, 11]]  # camera x and z: the ground plane
    assert len(xy) == 4541
    p = load_protocol("revisit")
    has = p.true_matches(xy)
    brute = _brute_force_revisits(xy, 5.0, 50)
    np.testing.assert_array_equal(has, brute)
    assert 750 <= has.sum() <= 850  # the data README: about 800
    # Consistent with the candidate mask: a true match exists among the candidates.
    cand = p.candidates(len(xy))
    q = np.nonzero(has)[0][::37]
    for i in q:
        assert (np.hypot(*(xy[cand[i]] - xy[i]).T) <= 5.0).any()
    d3 = load_protocol("revisit_d3").true_matches(xy)
    assert d3.sum() < has.sum() and not (d3 & ~has).any()
