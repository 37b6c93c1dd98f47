"""The upper bound (lcdbench.matchers.oracle): analytic ceilings on straight tracks, revisits,
the matcher plugin, and the report's derived rows equal to a run under the oracle matcher."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from lcdbench import registry
from lcdbench.cli import cli
from lcdbench.errors import ConfigError, LcdError
from lcdbench.matcher import MatchGeometry
from lcdbench.matchers.oracle import oracle_matches
from lcdbench.metrics import lcd_metrics
from lcdbench.protocol import load_protocol


STEP = 0.999  # just under 1 m, so that 5 frames are within 5 m despite rounding


def _track(n: int, heading: float, step: float = STEP) -> np.ndarray:
    """n poses (x, y, yaw) `step` metres apart on a straight line at `heading`."""
    s = step * np.arange(n, dtype=np.float64)
    return np.stack([s * np.cos(heading), s * np.sin(heading), np.full(n, heading)], axis=1)


@pytest.mark.parametrize(
    "protocol, heading, expected",
    [
        # along the x axis the along-track error is dx ~ U(-t, t); the pick (frames STEP apart)
        # is correct iff |round(dx / STEP)| <= 5, i.e. |dx| < a = 5.5 STEP: P = a / t at T10
        ("T10_R0", 0.0, 5.5 * STEP / 10),
        ("T5_R1", 0.0, 1.0),
        # on the diagonal the along-track error is (dx + dy) / sqrt 2, dx + dy triangular on
        # [-2t, 2t]: P(|dx + dy| < a sqrt 2) = 1 - (2t - a sqrt 2)^2 / (2t)^2
        ("T5_R0.1", np.pi / 4, 1 - (10 - 5.5 * STEP * np.sqrt(2)) ** 2 / 100),
        ("T10_R0.1", np.pi / 4, 1 - (20 - 5.5 * STEP * np.sqrt(2)) ** 2 / 400),
    ],
)
def test_oracle_reaches_the_analytic_ceiling(protocol: str, heading: float, expected: float) -> None:
    p = load_protocol(protocol)
    n = 4000
    true = _track(n, heading)
    vp = p.query_viewpoints(true, "00")
    m = registry.create("matcher", "oracle").match(np.zeros((n, n), np.float32), None,
                                                   MatchGeometry(true[:, :2], vp[:, :2], p.d_thresh_m))
    correct = p.is_correct(true, m.pred_ref)
    inner = slice(20, n - 20)  # the ends clip the pick towards the truth
    along = (vp[:, :2] - true[:, :2]) @ np.array([np.cos(heading), np.sin(heading)])
    # frame by frame: the pick is the frame nearest the along-track position
    assert np.array_equal(m.pred_ref[inner], np.arange(n)[inner] + np.round(along[inner] / STEP).astype(int))
    frac = correct[inner].mean()
    sigma = np.sqrt(expected * (1 - expected) / (n - 40))
    assert abs(frac - expected) <= 4 * sigma + 1e-12, (frac, expected)
    # the default score is a perfect confidence: strict recall at 100% precision = the cap
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "every match is correct" at T5 along an axis
        metrics = lcd_metrics(m.score, correct, np.ones(n, bool))
    assert metrics["recall_at_100p"]["strict"] == pytest.approx(correct.mean())
    if not correct.all():
        ap = metrics["average_precision"]
        ap = ap["paper"] if isinstance(ap, dict) else ap  # the paper's convention (rejections cost nothing)
        assert metrics["roc_auc"] == 1.0 and ap == pytest.approx(1.0)


def test_oracle_on_a_revisit_finds_every_loop() -> None:
    """Out along x and back: every return frame has a loop, and the oracle finds all of them."""
    out = _track(100, 0.0)
    back = out[::-1].copy()
    back[:, 2] = np.pi
    true = np.concatenate([out, back])
    p = load_protocol("revisit")
    m = oracle_matches(true[:, :2], true[:, :2], p.candidates(len(true)), true[:, :2])
    has = p.true_matches(true)
    correct = p.is_correct(true, m.pred_ref)
    assert has[150:].all() and not has[:100].any()
    assert np.array_equal(correct, has)
    assert (m.pred_ref[:51] == -1).all() and np.isneginf(m.score[:51]).all()


def test_oracle_scores_and_errors() -> None:
    true = _track(50, 0.0)
    vp = true.copy()
    vp[:, 1] += 3.0  # 3 m beside the track: the pick is the frame itself, 3 m from the viewpoint
    geo = MatchGeometry(true[:, :2], vp[:, :2], 5.0)
    dist = np.zeros((50, 50))
    err = registry.create("matcher", "oracle").match(dist, None, geo)
    far = registry.create("matcher", "oracle", {"score": "distance"}).match(dist, None, geo)
    assert np.array_equal(err.pred_ref, np.arange(50)) and np.array_equal(far.pred_ref, np.arange(50))
    assert np.allclose(err.score, 0.0) and np.allclose(far.score, -3.0)
    with pytest.raises(ConfigError, match="score"):
        registry.create("matcher", "oracle", {"score": "cheat"})
    with pytest.raises(LcdError, match="MatchGeometry"):
        registry.create("matcher", "oracle").match(dist)


def test_report_bound_equals_a_run_under_the_oracle_matcher(tmp_path: Path) -> None:
    """The report derives its upper-bound rows from any run's saved viewpoints; they equal a real
    run under the oracle matcher, and oracle runs do not become rows of their own."""
    from lcdbench.reporting import make_report
    from lcdbench.reporting.ceiling import oracle_runs
    from lcdbench.reporting.collect import ORACLE_LABEL, load_runs
    from lcdbench.result import Result

    args = ["run", "-d", "sad", "-p", "T10_R0.1", "-s", "09", "-n", "60"]
    for m in ("nearest", "oracle"):
        res = CliRunner().invoke(cli, [*args, "-m", m, "-o", str(tmp_path / "runs" / m)])
        assert res.exit_code == 0, res.output
    real = Result.load(tmp_path / "runs" / "oracle")
    assert real.info["matcher_resolved"]["09"] == {"upper_bound": True}
    (derived,) = oracle_runs(load_runs([tmp_path / "runs" / "nearest"]))
    for k in ("pred_ref", "score", "correct", "has_true_match"):
        assert np.array_equal(derived.arrays[k], real.arrays[k]), k
    # Recall@N needs the ranked references, which the report's derivation does not keep yet
    # (reporting/ceiling.oracle_arrays drops oracle_matches' top_refs)
    assert derived.metrics == real.metrics  # Recall@N included: the derived bound keeps the oracle's ranking
    assert derived.metrics["recall_at_n"]["1"] == derived.metrics["recall_at_n"]["1"]  # defined, not NaN
    assert 0.3 < real.metrics["recall_at_100p"]["strict"] < 1.0  # T10 caps it well below 1

    out = make_report([tmp_path / "runs"], tmp_path / "r.json", fmt="json")
    rows = json.loads(out.read_text())
    assert sorted(r["descriptor"] for r in rows) == sorted([ORACLE_LABEL, "sad · nearest"])
    bound = next(r for r in rows if r["descriptor"] == ORACLE_LABEL)
    assert bound["top1_correct_mean"] == pytest.approx(real.metrics["n_correct"] / real.metrics["n_true"])
    text = make_report([tmp_path / "runs"], tmp_path / "r.md", figures=False).read_text()
    assert "## Protocol ceiling (upper bound)" in text and f"**{ORACLE_LABEL}**" in text
    cap = f"`T10_R0.1` {100 * bound['top1_correct_mean']:.1f}%"
    assert cap in text


def test_sequence_matching_is_not_capped_alike() -> None:
    """The oracle's geometric distances through `nearest` reproduce the single-frame cap exactly;
    through `seqslam` the independent per-frame noise averages out and the cap is gone."""
    from lcdbench.reporting.ceiling import oracle_arrays, through_matcher
    from lcdbench.result import Result

    p = load_protocol("T10_R0")
    true = _track(400, 0.3)
    arrays = {"sequence": np.array(["00"] * 400), "query_index": np.arange(400), "true_xy_yaw": true,
              "query_viewpoint": p.query_viewpoints(true, "00")}
    bound = Result({"protocol": p.name, "config": {"protocol": p.to_dict()}}, {}, {}, {}, oracle_arrays(p, arrays))
    frame_cap = bound.arrays["correct"].mean()
    assert 0.45 < frame_cap < 0.65
    assert through_matcher(bound, "nearest") == frame_cap
    assert through_matcher(bound, "seqslam") > 0.95
