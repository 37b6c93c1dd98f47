"""Protocol families and the robustness report: family expansion, curve data against an
independent recomputation on synthetic runs, rows that never pool across K or map frame."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from lcdbench.cli import cli
from lcdbench.errors import ConfigError, DataError
from lcdbench.metrics import lcd_metrics
from lcdbench.protocol import available_families, expand_protocols, load_protocol
from lcdbench.result import SCHEMA_VERSION, Result

HEADINGS = [0.0, 0.1, 0.25, 0.5, 0.75, 1.0, 1.5]
TRANSLATIONS = [0.0, 1.0, 2.0, 3.0, 5.0, 10.0]


# -- families ---------------------------------------------------------------------------------
def test_sweep_families_expand_to_exactly_the_listed_amplitudes() -> None:
    heading = expand_protocols("sweep-heading")
    assert [p.heading_rad for p in heading] == HEADINGS
    assert {p.translation_m for p in heading} == {1.0} and {p.mode for p in heading} == {"viewpoint"}
    assert [p.name for p in heading] == ["T1_R0", "T1_R0.1", "T1_R0.25", "T1_R0.5", "T1_R0.75", "T1_R1", "T1_R1.5"]
    trans = expand_protocols("sweep-translation")
    assert [p.translation_m for p in trans] == TRANSLATIONS
    assert {p.heading_rad for p in trans} == {0.1}
    fams = available_families()
    assert fams["sweep-heading"].amplitudes() == HEADINGS and fams["sweep-heading"].unit == "rad"
    assert fams["sweep-translation"].amplitudes() == TRANSLATIONS and fams["sweep-translation"].unit == "m"
    # every member is noisy, so a bench gives each of them every seed
    assert all(p.is_noisy for p in heading + trans)


def test_families_combine_with_names_each_protocol_once() -> None:
    names = [p.name for p in expand_protocols("paper, sweep-heading,T1_R1,revisit-grid")]
    assert names[:6] == ["T1_R1", "T5_R1", "T10_R1", "T1_R1.5", "T5_R1.5", "T10_R1.5"]
    assert names[6:] == ["T1_R0", "T1_R0.1", "T1_R0.25", "T1_R0.5", "T1_R0.75", "revisit", "revisit_T1_R0.1"]
    noisy = load_protocol("revisit_T1_R0.1")
    assert (noisy.mode, noisy.translation_m, noisy.heading_rad, noisy.d_thresh_m) == ("revisit", 1.0, 0.1, 5.0)
    assert noisy.is_noisy and load_protocol("revisit_d3_T2_R0.5").d_thresh_m == 3.0


def test_a_family_is_not_one_protocol() -> None:
    with pytest.raises(ConfigError, match="protocol family.*bench --protocols sweep-heading"):
        load_protocol("sweep-heading")


def test_bench_grid_of_a_family(tmp_path: Path) -> None:
    from lcdbench import bench

    cells = bench.grid(["sad"], expand_protocols("sweep-translation"), seeds=2, out=tmp_path, matcher="nearest")
    assert sorted({c.protocol.name for c in cells}) == sorted(f"T{t:g}_R0.1" for t in TRANSLATIONS)
    assert len(cells) == 2 * len(TRANSLATIONS)


def test_list_shows_the_families() -> None:
    res = CliRunner().invoke(cli, ["list"])
    assert res.exit_code == 0, res.output
    line = next(ln for ln in res.output.splitlines() if ln.startswith("| sweep-heading"))
    assert "heading_rad" in line and "T1_R0, T1_R0.1, T1_R0.25" in line
    assert "| sweep-translation" in res.output and "| paper " in res.output


@pytest.mark.parametrize("body, message", [
    ('axis = "heading_rad"\nmembers = ["T1_R0", "T5_R0.1"]', "in more than heading_rad"),
    ('axis = "heading_rad"\nmembers = ["T1_R0.1", "T1_R0.10"]', "repeat an amplitude"),
    ('axis = "seed"\nmembers = ["T1_R0", "T1_R1"]', "axis must be one of"),
    ('members = []', "non-empty list"),
    ('members = ["T1_R1"]\nwhat = 1', "unknown family field"),
    ('members = ["T1_R1", "nonsense"]', "unknown protocol 'nonsense'"),
])
def test_bad_family_files_are_config_errors(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, body: str,
                                            message: str) -> None:
    (tmp_path / "families").mkdir()
    (tmp_path / "families" / "mine.toml").write_text(body + "\n")
    monkeypatch.setenv("LCDBENCH_PROTOCOL_PATH", str(tmp_path))
    with pytest.raises(ConfigError, match=message):
        expand_protocols("mine")


# -- synthetic runs ---------------------------------------------------------------------------
N = 60


def _track(n: int) -> np.ndarray:
    s = 0.999 * np.arange(n, dtype=np.float64)
    return np.stack([s, np.zeros(n), np.zeros(n)], axis=1)


def _save(root: Path, descriptor: str, protocol: str, seed: int, quality: float, rotations: int = 1,
          frame: str | None = None, n: int = N) -> Path:
    """A run folder with synthetic scores (correct with probability `quality`) and the
    protocol's true viewpoints on a straight track of `n` frames."""
    p = load_protocol(protocol).with_seed(seed)
    rng = np.random.default_rng([seed, len(descriptor), rotations, int(100 * quality)])
    correct = rng.random(n) < quality
    true = _track(n)
    arrays = {
        "sequence": np.array(["00"] * n), "query_index": np.arange(n), "pred_ref": np.arange(n),
        "score": rng.normal(0, 1, n) + 1.2 * correct, "correct": correct, "has_true_match": np.ones(n, bool),
        "query_viewpoint": p.query_viewpoints(true, "00"), "true_xy_yaw": true,
    }
    m = lcd_metrics(arrays["score"], arrays["correct"], arrays["has_true_match"])
    config = {"descriptor": descriptor, "protocol": p.to_dict(), "dataset": "sim", "sequences": ["00"],
              "matcher": "seqslam", "descriptor_conf": {}, "matcher_conf": {},
              "mapper_conf": {"frame": frame} if frame else {}, "frames": n, "rotations": rotations}
    info = {"schema_version": SCHEMA_VERSION, "lcdbench_version": "0.1.0", "created_utc": "2026-01-01T00:00:00+00:00",
            "machine": {"node": "h", "machine": "x86_64", "cpu_count": 2, "python": "3.11"}, "git_commit": "0",
            "descriptor": descriptor, "protocol": protocol, "matcher": "seqslam", "dataset": "sim", "simulated": True,
            "sequences": ["00"], "n_frames": {"00": n}, "seed": seed, "config": config, "rotations": rotations,
            "map_frame": frame or "heading", "fingerprint_fields": {"config": config}}
    timings = {"mapping_ms_per_frame": 2.0 * rotations, "descriptor_ms_per_frame": 1.0 * rotations,
               "matching_ms_total": 60.0}
    folder = root / f"{descriptor}__{protocol}__seqslam__seed{seed}__K{rotations}{frame or ''}{'' if n == N else n}"
    Result(info, m, {"00": m}, timings, arrays).save(folder)
    return folder


def _quality(descriptor: str, amplitude: float) -> float:
    return {"sad": 0.9, "mix": 0.8}[descriptor] - 0.35 * amplitude


VARIANTS = [("sad", 1, None), ("mix", 1, None), ("mix", 48, None), ("mix", 1, "world")]


@pytest.fixture(scope="module")
def sweep_runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("sweep_runs")
    for p in expand_protocols("sweep-heading"):
        for d, k, frame in VARIANTS:
            for seed in range(3):
                _save(root, d, p.name, seed, _quality(d, p.heading_rad) + (0.1 if k > 1 else 0), k, frame)
    return root


def _label(d: str, k: int, frame: str | None) -> str:
    return d + (f" ({frame})" if frame else "") + (f" K={k}" if k > 1 else "") + " · seqslam"


def _average_precision(score: np.ndarray, correct: np.ndarray) -> float:
    """sum over thresholds (decreasing, ties together) of (R_n - R_{n-1}) P_n, by plain loops."""
    order = np.argsort(-score, kind="stable")
    total, tp, seen, last_r, ap = int(correct.sum()), 0, 0, 0.0, 0.0
    i = 0
    while i < len(order):
        j = i
        while j + 1 < len(order) and score[order[j + 1]] == score[order[i]]:
            j += 1
        for q in order[i : j + 1]:
            tp += int(correct[q])
            seen += 1
        r = tp / total
        ap += (r - last_r) * (tp / seen)
        last_r = r
        i = j + 1
    return ap


def test_curve_data_equals_an_independent_recomputation(sweep_runs: Path) -> None:
    from independent import recall_at_full_precision, roc_auc

    from lcdbench.reporting.collect import aggregate, load_runs, long_table
    from lcdbench.reporting.sweeps import drawn_sweeps, sweep_curves

    agg = aggregate(long_table(load_runs([sweep_runs])))
    (sweep,) = [s for s in drawn_sweeps(list(agg["protocol"]), available_families()) if s.family.name == "sweep-heading"]
    curves = sweep_curves(agg, sweep)
    amp = {p.name: p.heading_rad for p in expand_protocols("sweep-heading")}
    values: dict[tuple[str, float], dict[str, list[float]]] = {}
    for folder in sorted(sweep_runs.iterdir()):
        info = json.loads((folder / "result.json").read_text())
        with np.load(folder / "arrays.npz", allow_pickle=False) as z:
            score, correct = z["score"], z["correct"]
        frame = info["config"]["mapper_conf"].get("frame")
        cell = values.setdefault((_label(info["descriptor"], info["rotations"], frame), amp[info["protocol"]]),
                                 {"roc_auc": [], "average_precision": [], "recall_strict": []})
        cell["roc_auc"].append(roc_auc(score, correct))
        cell["average_precision"].append(_average_precision(score, correct))
        # strict = paper recall x n_correct / n_true; every query has a true match here
        cell["recall_strict"].append(recall_at_full_precision(score, correct) * correct.sum() / len(correct))
    assert len(curves) == len(values) == len(VARIANTS) * len(HEADINGS)
    for row in curves.itertuples():
        want = values[(row.descriptor, row.amplitude)]
        for metric, vals in want.items():
            assert getattr(row, f"{metric}_mean") == pytest.approx(np.mean(vals), abs=1e-12), (row.descriptor, metric)
            assert getattr(row, f"{metric}_std") == pytest.approx(np.std(vals, ddof=1), abs=1e-12)
        assert row.n_seeds == 3


def test_report_draws_the_sweep_with_its_tables(sweep_runs: Path, tmp_path: Path) -> None:
    from independent import mean_std_text, roc_auc

    from lcdbench.reporting import make_report
    from lcdbench.reporting.collect import ORACLE_LABEL

    front = make_report([sweep_runs], tmp_path / "README.md").read_text()
    for ext in ("png", "pdf"):
        assert (tmp_path / f"robustness_sweep-heading.{ext}").stat().st_size > 10_000
    assert "](robustness_sweep-heading.png)" in front and "SIMULATED" in front
    assert "](tables/sweep-heading.md)" in front
    text = (tmp_path / "tables" / "sweep-heading.md").read_text()
    assert "](../robustness_sweep-heading.png)" in text
    section = text.split("## Robustness to viewpoint noise")[1].split("\n## ")[0]
    auc = section.split("#### ROC AUC")[1].split("####")[0]
    header = next(ln for ln in auc.splitlines() if ln.startswith("| descriptor"))
    assert [h.strip() for h in header.strip("|").split("|")][1:] == [f"{a:g} rad" for a in HEADINGS]
    row = next(ln for ln in auc.splitlines() if ln.startswith("| mix K=48 · seqslam "))
    cells = [c.strip() for c in row.strip("|").split("|")][1:]
    for a, c in zip(HEADINGS, cells):
        vals = []
        for seed in range(3):
            with np.load(sweep_runs / f"mix__{'T1_R' + format(a, 'g')}__seqslam__seed{seed}__K48" / "arrays.npz") as z:
                vals.append(roc_auc(z["score"], z["correct"]))
        assert c == mean_std_text(vals, 1, 3)
    assert f"**{ORACLE_LABEL}**" in section
    # the variants sit beside their plain rows in sections of their own
    text = (tmp_path / "tables" / "paper.md").read_text()
    assert "## Paper grid with rotation search" in text and "## Map frames" in text
    grid = text.split("## Paper grid with rotation search")[1].split("\n## ")[0]
    rows = [ln.split("|")[1].strip() for ln in grid.splitlines() if ln.startswith("| mix")]
    assert rows[:2] == ["mix · seqslam", "mix K=48 · seqslam"]


# -- never pooled across K or map frame -------------------------------------------------------
def test_rows_never_pool_across_rotations_or_map_frame(tmp_path: Path) -> None:
    from lcdbench.reporting.collect import aggregate, check_poolable, load_runs, long_table

    for seed in (0, 1):
        _save(tmp_path, "sad", "T1_R1", seed, 0.7)
    k48 = _save(tmp_path, "sad", "T1_R1", 2, 0.9, rotations=48)
    world = _save(tmp_path, "sad", "T1_R1", 3, 0.5, frame="world")
    agg = aggregate(long_table(load_runs([tmp_path]))).set_index("descriptor")
    assert agg.loc["sad · seqslam", "n_seeds"] == 2
    assert agg.loc["sad K=48 · seqslam", "n_seeds"] == 1 and agg.loc["sad (world) · seqslam", "n_seeds"] == 1
    for folder, label in ((k48, "sad K=48 · seqslam"), (world, "sad (world) · seqslam")):
        stored = json.loads((folder / "result.json").read_text())["metrics"]
        assert agg.loc[label, "roc_auc_mean"] == stored["roc_auc"]

    # a run that looks like a plain one but whose fingerprint says K = 48 is refused, not pooled
    sneaky = tmp_path / "sneaky"
    shutil.copytree(k48, sneaky)
    d = json.loads((sneaky / "result.json").read_text())
    d["config"]["rotations"], d["rotations"], d["seed"] = 1, 1, 7
    (sneaky / "result.json").write_text(json.dumps(d))
    with pytest.raises(DataError, match=r"differ in config\.rotations"):
        load_runs([tmp_path])
    shutil.rmtree(sneaky)
    runs = load_runs([tmp_path])
    check_poolable(runs)


def test_upper_bound_uses_the_largest_frame_set(tmp_path: Path) -> None:
    """Quick runs on fewer frames beside full ones do not break the upper-bound row: it is
    computed from the full runs, one per seed."""
    from lcdbench.reporting.ceiling import oracle_runs
    from lcdbench.reporting.collect import load_runs

    for seed in (0, 1):
        _save(tmp_path, "sad", "T10_R0.1", seed, 0.7)
    _save(tmp_path, "mix", "T10_R0.1", 0, 0.7, n=30)
    _save(tmp_path, "mix", "T10_R0.1", 2, 0.7, n=30)
    bounds = oracle_runs(load_runs([tmp_path]))
    assert [(b.info["seed"], b.info["n_frames"]["00"]) for b in bounds] == [(0, N), (1, N)]
    rows = json.loads(_report_json(tmp_path).read_text())
    assert {r["descriptor"]: r["n_seeds"] for r in rows}["ORACLE: upper bound from true poses"] == 2


def _report_json(runs: Path) -> Path:
    from lcdbench.reporting import make_report

    return make_report([runs], runs.parent / f"{runs.name}.json", fmt="json")
