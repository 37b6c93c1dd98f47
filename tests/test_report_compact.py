"""The report machinery of page one, the appendix, the figures and the compact runs, on small
fake runs (tests/fake_runs.py): a report regenerated from the compact export of the runs is the
same bytes; page one's cells come from the runs they name; curves and trajectory codes agree
with brute-force recomputations."""

from __future__ import annotations

import csv
import io
import json
import struct
from pathlib import Path

import numpy as np
import pytest
from fake_runs import make_grid

from lcdbench.reporting import make_report
from lcdbench.reporting.compact import (RECALL_LEVELS, max_f1_threshold, outcome_codes, run_curves,
                                        sampled_precision)
from lcdbench.result import Result

DESCRIPTORS = ("sad", "2d", "mix")
PROTOCOLS = ("T1_R1", "T10_R1.5", "revisit")


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Fake runs (2d in the old float shape), their report with a compact export, and the
    report of that export."""
    root = tmp_path_factory.mktemp("compact")
    runs = make_grid(root / "runs", DESCRIPTORS, PROTOCOLS, seeds=2, old=("2d",))
    make_report([runs], root / "a" / "README.md", export=root / "compact")
    make_report([root / "compact"], root / "b" / "README.md")
    return {"root": root, "runs": runs, "a": root / "a", "b": root / "b", "compact": root / "compact"}


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_report_from_the_compact_export_is_the_same_bytes(report: dict[str, Path]) -> None:
    a, b = _files(report["a"]), _files(report["b"])
    assert sorted(a) == sorted(b)
    assert {k for k in a if k.endswith(".png")} >= {"heatmap_auc_ap.png", "pr_revisit.png",
                                                    "trajectory_bigan.png", "recall_at_n_revisit.png"}
    for name in a:
        assert a[name] == b[name], name


def test_the_compact_folder_holds_no_arrays(report: dict[str, Path]) -> None:
    files = [p for p in report["compact"].rglob("*") if p.is_file()]
    assert not [p for p in files if p.suffix == ".npz"]
    assert json.loads((report["compact"] / "compact.json").read_text())["format"] == "lcdbench-compact-runs"
    bounds = [p for p in files if p.name == "result.json" and p.parent.name.startswith("oracle__")]
    assert len(bounds) == 2 + 2 + 1  # the noisy protocols' seeds and the noise-free revisit
    for p in files:
        if p.name == "result.json":
            assert "run_dir" not in json.loads(p.read_text())


def _png_size(path: Path) -> tuple[int, int]:
    w, h = struct.unpack(">II", path.read_bytes()[16:24])
    return w, h


def test_every_figure_is_at_most_2000_px_wide(report: dict[str, Path]) -> None:
    pngs = sorted(report["a"].glob("*.png"))
    assert len(pngs) >= 8
    for p in pngs:
        assert 300 < _png_size(p)[0] <= 2000, p.name


def test_page_one_is_short_and_links_the_appendix(report: dict[str, Path]) -> None:
    lines = (report["a"] / "README.md").read_text().splitlines()
    first = next(i for i, ln in enumerate(lines) if ln.startswith("- [") and "](tables/" in ln)
    assert first <= 150
    links = [ln.split("](")[1].split(")")[0] for ln in lines if ln.startswith("- [")]
    for link in links:
        assert (report["a"] / link).is_file(), link
    assert {"tables/paper.md", "tables/revisit.md", "tables/per_sequence.md", "tables/ceiling.md",
            "tables/timings.md", "tables/seeds.md", "tables/figures.md"} <= set(links)


def _table(text: str, heading: str) -> tuple[list[str], list[list[str]]]:
    part = text.split(f"{heading}\n", 1)[1]
    rows = [ln for ln in part.splitlines() if ln.startswith("|")]
    end = next((i for i, ln in enumerate(part.splitlines()) if ln and not ln.startswith("|")
                and i > part.splitlines().index(rows[0])), None)
    lines = part.splitlines()[part.splitlines().index(rows[0]):end]
    split = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in lines if ln.startswith("|")]
    return split[0], split[2:]


def _stored(runs: Path) -> dict[tuple[str, str, str], list[dict]]:
    out: dict[tuple[str, str, str], list[dict]] = {}
    for f in sorted(runs.glob("*/result.json")):
        d = json.loads(f.read_text())
        out.setdefault((d["descriptor"], d["matcher"], d["protocol"]), []).append(d["metrics"])
    return out


def test_table_one_cells_come_from_the_runs_they_name(report: dict[str, Path]) -> None:
    from lcdbench import paper_reference

    stored = _stored(report["runs"])
    header, rows = _table((report["a"] / "README.md").read_text(), "## Table I side by side")
    assert header == ["descriptor", "T1_R1: paper / seqslam / nearest", "T10_R1.5: paper / seqslam / nearest"]
    assert [r[0] for r in rows] == list(DESCRIPTORS)
    for row in rows:
        for proto, c in zip(("T1_R1", "T10_R1.5"), row[1:]):
            paper, ours_s, ours_n = c.split(" / ")
            assert ours_s.startswith("**") and ours_s.endswith("**")  # like for like (the paper has a value): bold
            ours_s = ours_s.strip("*")
            assert paper == f"{100 * paper_reference.RECALL_AT_100P[row[0]][proto]:.1f}"
            for m, text in (("seqslam", ours_s), ("nearest", ours_n)):
                vals = [x["recall_at_100p"]["paper"] for x in stored[(row[0], m, proto)]]
                assert len(vals) == 2
                assert text == f"{100 * np.mean(vals):.1f}", (row[0], m, proto)


def test_revisit_summary_reads_both_metric_shapes(report: dict[str, Path]) -> None:
    stored = _stored(report["runs"])
    header, rows = _table((report["a"] / "README.md").read_text(), "## Revisits (`revisit`)")
    assert header[1:] == ["R@100P strict, %", "max F1 strict", "Recall@1, %", "EP strict"]
    cells = {r[0]: r[1:] for r in rows}
    for d in DESCRIPTORS:
        for m in ("seqslam", "nearest"):
            (x,) = stored[(d, m, "revisit")]
            got = cells[f"{d} · {m}"]
            assert got[0] == f"{100 * x['recall_at_100p']['strict']:.1f}"
            if d == "2d":  # the old float shape: no strict max F1, no Recall@N, no EP
                assert got[1:] == ["n/a", "n/a", "n/a"]
            else:
                assert got[1:] == [f"{x['max_f1']['strict']:.3f}", f"{100 * x['recall_at_n']['1']:.1f}",
                                   f"{x['extended_precision']['strict']:.3f}"]
    assert "**ORACLE: upper bound from true poses**" in cells


def test_every_appendix_table_has_its_csv_and_latex(report: dict[str, Path]) -> None:
    tables = report["a"] / "tables"
    paper = (tables / "paper.md").read_text()
    assert "[CSV](paper-recall-at-100pct-precision-strict-convention.csv)" in paper
    header, rows = _table(paper, "## Recall at 100% precision, strict convention")
    with open(tables / "paper-recall-at-100pct-precision-strict-convention.csv") as f:
        got = list(csv.reader(io.StringIO(f.read())))
    assert got == [header, *[[c.replace("**", "") for c in r] for r in rows]]
    tex = (tables / "paper-recall-at-100pct-precision-strict-convention.tex").read_text()
    assert tex.count("\\toprule") == tex.count("\\midrule") == tex.count("\\bottomrule") == 1
    assert "mix $\\cdot$ seqslam" in tex and "$\\pm$" in tex and "_" not in tex.replace("\\_", "")
    for md in tables.glob("*.md"):
        n_tables = sum(1 for ln in md.read_text().splitlines() if ln.startswith("|--") or ln.startswith("|:-"))
        n_links = md.read_text().count("[CSV](")
        assert n_tables == n_links, md.name


def test_per_sequence_tables_hold_each_sequence(report: dict[str, Path]) -> None:
    text = (report["a"] / "tables" / "per_sequence.md").read_text()
    header, rows = _table(text, "### `revisit`: Recall at 100% precision, strict, percent")
    assert header[1:] == ["seq 00", "seq 10"]
    stored = {}
    for f in sorted(report["runs"].glob("mix__revisit__nearest__*/result.json")):
        stored = json.loads(f.read_text())["per_sequence"]
    row = next(r for r in rows if r[0] == "mix · nearest")
    assert row[1:] == [f"{100 * stored[s]['recall_at_100p']['strict']:.1f}" for s in ("00", "10")]


# -- curves against brute force ----------------------------------------------------------------
def _brute_pr(score: np.ndarray, correct: np.ndarray, has_true: np.ndarray, convention: str):
    """(precision, recall, threshold) at every distinct score, by counting."""
    n_pos = correct.sum() if convention == "paper" else (has_true | correct).sum()
    out = []
    for t in sorted(set(score.tolist())):
        acc = score >= t
        tp = int((acc & correct).sum())
        out.append((tp / acc.sum(), tp / n_pos, t))
    return out


@pytest.mark.parametrize("seed", range(6))
def test_sampled_precision_and_max_f1_threshold_by_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 40
    score = rng.integers(0, 8, n).astype(float)  # many ties
    has_true = rng.random(n) < 0.8
    correct = has_true & (rng.random(n) < 0.6)
    for conv in ("paper", "strict"):
        pts = _brute_pr(score, correct, has_true, conv)
        want = []
        for level in RECALL_LEVELS:
            ps = [p for p, r, _ in pts if r >= level - 1e-12]
            want.append(round(max(ps), 5) if ps else None)
        assert sampled_precision(score, correct, has_true, conv) == want, conv
    pts = _brute_pr(score, correct, has_true, "strict")
    f1 = [2 * p * r / (p + r) if p + r else 0.0 for p, r, _ in pts]
    best = max(f1)
    thr = max_f1_threshold(score, correct, has_true)
    assert 2 * [p for p, _, t in pts if t == thr][0] * [r for _, r, t in pts if t == thr][0] / (
        [p for p, _, t in pts if t == thr][0] + [r for _, r, t in pts if t == thr][0]) == pytest.approx(best)
    code = outcome_codes(score, correct, has_true, thr)
    for i, c in enumerate(code):
        acc = score[i] >= thr
        assert c == ("T" if acc and correct[i] else "F" if acc else "M" if has_true[i] else "n")


def test_no_correct_match_accepts_nothing() -> None:
    score = np.array([0.3, 0.2, 0.9])
    correct = np.zeros(3, bool)
    has_true = np.array([True, False, True])
    thr = max_f1_threshold(score, correct, has_true)
    assert outcome_codes(score, correct, has_true, thr) == "MnM"


def test_trajectory_codes_leave_out_queries_without_candidates(report: dict[str, Path]) -> None:
    run = Result.load(report["runs"] / "mix__revisit__seqslam__seed0")
    traj = run_curves(run, "revisit")["trajectory"]
    no_cand = np.asarray(run.arrays["pred_ref"]) < 0
    for s, t in traj.items():
        k = np.asarray(run.arrays["sequence"]) == s
        assert len(t["code"]) == k.sum() == len(t["x"])
        assert all(c == "n" for c, skip in zip(t["code"], no_cand[k]) if skip)
        assert t["x"] == np.round(run.arrays["true_xy_yaw"][k][:, 0] * 10).astype(int).tolist()


def test_sample_figures_are_reused_from_beside_the_report_never_drawn(tmp_path: Path) -> None:
    def maker(out_dir: Path, runs: list) -> list[tuple[str, str]]:
        (out_dir / "maps.png").write_bytes(b"not really a png")
        return [("Sample local maps", "maps.png")]

    def must_not_run(out_dir: Path, runs: list) -> list[tuple[str, str]]:
        raise AssertionError("a report of compact runs drew a sample figure")

    runs = tmp_path / "runs"
    make_grid(runs, ("sad",), ("T1_R1",), seeds=1, matchers=("nearest",))
    a = make_report([runs], tmp_path / "a" / "README.md", sample_figures=[maker], export=tmp_path / "c")
    assert "](maps.png)" in a.read_text()
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "maps.png").write_bytes((tmp_path / "a" / "maps.png").read_bytes())
    b = make_report([tmp_path / "c"], tmp_path / "b" / "README.md", sample_figures=[must_not_run])
    assert b.read_bytes() == a.read_bytes()
    # without the committed file the figure is left out (with a warning), not redrawn
    c = make_report([tmp_path / "c"], tmp_path / "d" / "README.md", figures=True, sample_figures=[must_not_run])
    assert "maps.png" not in c.read_text()


def test_an_export_replaces_the_previous_one_and_never_writes_into_other_folders(tmp_path: Path) -> None:
    from lcdbench.errors import DataError

    runs = make_grid(tmp_path / "runs", ("sad", "mix"), ("T1_R1",), seeds=1, matchers=("nearest",))
    make_report([runs], tmp_path / "a" / "r.md", figures=False, export=tmp_path / "c")
    assert len(list((tmp_path / "c").rglob("result.json"))) == 3  # two runs and the bound
    make_report([runs / "sad__T1_R1__nearest__seed0"], tmp_path / "a" / "r.md", figures=False, export=tmp_path / "c")
    assert len(list((tmp_path / "c").rglob("result.json"))) == 2
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(DataError, match="not a compact runs folder"):
        make_report([runs], tmp_path / "a" / "r.md", figures=False, export=tmp_path / "other")
    assert (tmp_path / "other" / "notes.txt").read_text() == "mine"


def test_trajectory_positions_are_kept_once_per_sequence(report: dict[str, Path], tmp_path: Path) -> None:
    """Every revisit run of a sequence has the same true positions: the export writes them once
    (the marker's tracks), the runs name them, and reading puts the same lists back."""
    from lcdbench.errors import DataError
    from lcdbench.reporting.compact import load_compact

    compact = report["compact"]
    marker = json.loads((compact / "compact.json").read_text())
    revisit = [p.parent for p in compact.rglob("curves.json") if "trajectory" in json.loads(p.read_text())]
    assert len(revisit) > 2
    seqs = {s for f in revisit for s in json.loads((f / "curves.json").read_text())["trajectory"]}
    assert len(marker["tracks"]) == len(seqs)  # one per sequence, however many runs
    full = {Path(r.parent.name).name: r.parent for r in report["runs"].rglob("result.json")}
    for f in revisit:
        stored = json.loads((f / "curves.json").read_text())["trajectory"]
        assert all(set(t) == {"track", "code"} for t in stored.values())
        got = load_compact(f).curves["trajectory"]
        if f.name in full:
            from lcdbench.reporting.compact import run_curves

            want = run_curves(Result.load(full[f.name]), "revisit")["trajectory"]
            assert got == want
    # a run naming a track its marker does not hold is refused, naming the file
    broken = tmp_path / "c"
    import shutil

    shutil.copytree(compact, broken)
    (broken / "compact.json").write_text(json.dumps({**marker, "tracks": {}}))
    one = broken / revisit[0].relative_to(compact)
    with pytest.raises(DataError, match="curves.json.*track"):
        load_compact(one)


def test_runs_added_beside_a_compact_folder_share_its_bounds(report: dict[str, Path], tmp_path: Path) -> None:
    """A new descriptor's runs reported beside a compact folder, made on another machine (other
    sequence identities), reuse the folder's upper bounds instead of deriving clashing ones."""
    more = make_grid(tmp_path / "more", ("3d",), PROTOCOLS, seeds=2)
    for f in more.rglob("result.json"):
        d = json.loads(f.read_text())
        d["fingerprint_fields"]["sequence_identities"] = {"00": "sim-elsewhere"}
        f.write_text(json.dumps(d))
    make_report([report["compact"], more], tmp_path / "c" / "README.md", figures=False, export=tmp_path / "c2")

    def bounds(folder: Path) -> list[str]:
        return sorted(p.parent.name for p in folder.rglob("result.json") if p.parent.name.startswith("oracle__"))

    assert bounds(tmp_path / "c2") == bounds(report["compact"]) and len(bounds(report["compact"])) == 5
    assert "| 3d " in (tmp_path / "c" / "README.md").read_text()
