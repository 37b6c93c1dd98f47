"""The candidate prefilter (lcdbench.matchers.prefilter): exact top-k, the exact path again when
every reference is a candidate, accuracy on a synthetic route, and its one-line errors."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("faiss")

import lcdbench.matchers.prefilter as prefilter  # noqa: E402
from lcdbench.errors import ConfigError  # noqa: E402
from lcdbench.matcher import MatchGeometry  # noqa: E402
from lcdbench.matchers.nearest import Nearest  # noqa: E402
from lcdbench.matchers.prefilter import prefilter_match, topk_references  # noqa: E402
from lcdbench.matchers.seqslam import SeqSLAM  # noqa: E402
from lcdbench.score import ExternalFeatures  # noqa: E402


def _brute_topk(q: np.ndarray, r: np.ndarray, k: int, exclusion: int | None) -> list[set[int]]:
    d = ((q[:, None, :].astype(np.float64) - r[None, :, :]) ** 2).sum(-1)
    if exclusion is not None:
        d[np.arange(len(r))[None, :] >= (np.arange(len(q)) - exclusion)[:, None]] = np.inf
    out = []
    for row in d:
        order = np.argsort(row, kind="stable")[:k]
        out.append({int(i) for i in order if np.isfinite(row[i])})
    return out


@pytest.mark.parametrize("exclusion", [None, 0, 7])
def test_topk_is_the_exact_k_nearest_candidates(exclusion, monkeypatch: pytest.MonkeyPatch) -> None:
    """Blocks of 16 queries (so the grown index and the in-block references both serve)."""
    monkeypatch.setattr(prefilter, "SEARCH_BLOCK", 16)
    rng = np.random.default_rng(0)
    f = rng.standard_normal((90, 8)).astype(np.float32)
    got = topk_references(f, f, 5, exclusion)
    want = _brute_topk(f, f, 5, exclusion)
    for q in range(len(f)):
        assert {int(i) for i in got[q] if i >= 0} == want[q], q
        assert (got[q] >= 0).sum() == len(want[q])
        if exclusion is not None:
            assert (got[q][got[q] >= 0] < q - exclusion).all()


def _route(n: int, rng: np.random.Generator) -> tuple[np.ndarray, MatchGeometry]:
    xy = np.cumsum(rng.uniform(0.8, 1.2, (n, 1)) * np.array([[1.0, 0.2]]), axis=0)
    h = n // 2
    xy[h:] = xy[: n - h] + rng.normal(0, 0.3, (n - h, 2))  # the second half revisits the first
    base = rng.standard_normal((n, 16)).cumsum(0) * 0.3
    f = base.copy()
    f[h:] = base[: n - h] + 0.2 * rng.standard_normal((n - h, 16))
    return f.astype(np.float32), MatchGeometry(xy, xy, 3.0)


@pytest.mark.parametrize("conf", [{}, {"ds": 6, "rwindow": 4, "score": "ratio"}, {"ds": 5, "score": "cost", "causal": True},
                                  {"reverse": True}])
def test_every_reference_a_candidate_gives_the_exact_matches(conf) -> None:
    """k = n and a band over the whole sequence: every anchor is scored, so the matches are the
    full path's (scores to rounding: the pads' row means are summed in another order)."""
    rng = np.random.default_rng(1)
    f, geo = _route(120, rng)
    exclusion = 10
    allowed = np.arange(120)[None, :] < np.arange(120)[:, None] - exclusion
    d = ExternalFeatures().distance(f, f)
    want = SeqSLAM(conf).match(d, allowed, geo)
    got = prefilter_match(SeqSLAM(conf), ExternalFeatures(), f, f, exclusion, geo, k=120, band=120)
    np.testing.assert_array_equal(got.pred_ref, want.pred_ref)
    np.testing.assert_allclose(got.score, want.score, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(got.top_refs, want.top_refs)


def test_small_k_finds_the_revisits() -> None:
    rng = np.random.default_rng(2)
    f, geo = _route(400, rng)
    exclusion = 20
    allowed = np.arange(400)[None, :] < np.arange(400)[:, None] - exclusion
    want = SeqSLAM().match(ExternalFeatures().distance(f, f), allowed, geo)
    got = prefilter_match(SeqSLAM(), ExternalFeatures(), f, f, exclusion, geo, k=5)
    revisits = np.arange(400) >= 200 + 10  # away from the start of the second pass
    agree = (got.pred_ref == want.pred_ref)[revisits].mean()
    assert agree > 0.9, agree


def test_errors() -> None:
    rng = np.random.default_rng(3)
    f, geo = _route(40, rng)
    with pytest.raises(ConfigError, match="bounds SeqSLAM's trajectory search"):
        prefilter_match(Nearest(), ExternalFeatures(), f, f, None, geo, k=3)
    with pytest.raises(ConfigError, match="contrast_window 0"):
        prefilter_match(SeqSLAM({"contrast_window": 5}), ExternalFeatures(), f, f, None, geo, k=3)
    with pytest.raises(ConfigError, match="k must be >= 1"):
        topk_references(f, f, 0)


def test_cli_score_with_prefilter(tmp_path) -> None:
    """`lcdbench score --prefilter K` records k and band; it refuses --streaming off in one line."""
    import json

    from click.testing import CliRunner
    from synthetic_route import route

    from lcdbench.cli import cli
    from lcdbench.datasets.poses import write_tum

    feats, poses = route(600, dim=32, seed=1, segment=60)
    np.save(tmp_path / "f.npy", feats)
    write_tum(tmp_path / "p.txt", np.arange(600) / 10.0, poses)
    args = ["score", "-f", str(tmp_path / "f.npy"), "-P", str(tmp_path / "p.txt")]
    res = CliRunner().invoke(cli, args + ["--prefilter", "10", "--out", str(tmp_path / "pf")])
    assert res.exit_code == 0, res.output
    info = json.loads((tmp_path / "pf" / "result.json").read_text())
    assert info["external"]["prefilter"] == {"k": 10, "band": None}
    exact = CliRunner().invoke(cli, args + ["--out", str(tmp_path / "exact")])
    assert exact.exit_code == 0, exact.output
    a = json.loads((tmp_path / "exact" / "result.json").read_text())["metrics"]
    b = json.loads((tmp_path / "pf" / "result.json").read_text())["metrics"]
    f1 = [m["max_f1"]["paper"] if isinstance(m["max_f1"], dict) else m["max_f1"] for m in (a, b)]
    assert abs(f1[0] - f1[1]) < 0.05
    bad = CliRunner().invoke(cli, args + ["--prefilter", "10", "--streaming", "off"])
    assert bad.exit_code == 2 and len(bad.output.strip().splitlines()) == 1, bad.output
