"""Reports: golden markdown from golden run folders, seed aggregation, mixing warnings."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from lcdbench.cli import cli
from lcdbench.reporting import make_report
from lcdbench.reporting.collect import aggregate, load_runs

DATA = Path(__file__).resolve().parent / "data"
GOLDEN_RUNS = DATA / "golden_runs"
GOLDEN_MD = DATA / "golden_report.md"
#: The golden report's appendix pages (tables/*.md; their CSV and LaTeX are checked elsewhere).
GOLDEN_PAGES = DATA / "golden_report_tables"


def test_golden_markdown(tmp_path: Path) -> None:
    out = make_report([GOLDEN_RUNS], tmp_path / "report.md")
    text = out.read_text()
    pages = {p.name: p.read_text() for p in sorted((tmp_path / "tables").glob("*.md"))}
    if os.environ.get("LCDBENCH_UPDATE_GOLDEN") == "1":
        GOLDEN_MD.write_text(text)
        shutil.rmtree(GOLDEN_PAGES, ignore_errors=True)
        GOLDEN_PAGES.mkdir()
        for name, page in pages.items():
            (GOLDEN_PAGES / name).write_text(page)
    assert text == GOLDEN_MD.read_text()
    assert pages == {p.name: p.read_text() for p in sorted(GOLDEN_PAGES.glob("*.md"))}
    for png in ("pr_T1_R1.png", "pr_T10_R1.5.png", "heatmap_auc_ap.png"):
        assert (tmp_path / png).stat().st_size > 1000
        assert f"]({png})" in text or f"](../{png})" in pages["figures.md"]
    assert "](heatmap_auc_ap.png)" in text


def test_golden_content_is_labelled() -> None:
    text = GOLDEN_MD.read_text()
    assert "SIMULATED" in text
    assert "## Table I side by side" in text and "## Table III side by side" in text
    assert "The paper's Table I" in (GOLDEN_PAGES / "paper.md").read_text()
    assert "The paper's Table III" in (GOLDEN_PAGES / "timings.md").read_text()
    assert "Warning" not in text


def test_seed_aggregation() -> None:
    df = pd.DataFrame({
        "descriptor": ["a", "a", "a", "b"], "protocol": ["P", "P", "P", "P"],
        "recall_paper": [0.1, 0.2, 0.6, 0.5],
    })
    for col in ("recall_strict", "roc_auc", "max_f1", "average_precision", "descriptor_ms_per_frame",
                "mapping_ms_per_frame", "matching_ms_total"):
        df[col] = 1.0
    agg = aggregate(df).set_index("descriptor")
    assert agg.loc["a", "recall_paper_mean"] == pytest.approx(0.3)
    assert agg.loc["a", "recall_paper_std"] == pytest.approx(np.std([0.1, 0.2, 0.6], ddof=1))
    assert agg.loc["a", "n_seeds"] == 3
    assert np.isnan(agg.loc["b", "recall_paper_std"]) and agg.loc["b", "n_seeds"] == 1


def test_mixed_machines_warn(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    shutil.copytree(GOLDEN_RUNS, runs)
    one = next(runs.iterdir()) / "result.json"
    data = json.loads(one.read_text())
    data["machine"]["node"] = "other-host"
    data["dataset"] = "kitti:/data/kitti"
    one.write_text(json.dumps(data))
    text = make_report([runs], tmp_path / "r.md", figures=False).read_text()
    assert "results mix machines" in text and "results mix datasets" in text


def test_cli_formats(tmp_path: Path) -> None:
    for fmt in ("md", "csv", "json", "latex"):
        out = tmp_path / f"r.{fmt}"
        res = CliRunner().invoke(cli, ["report", str(GOLDEN_RUNS), "-o", str(out), "--format", fmt, "--no-figures"])
        assert res.exit_code == 0, res.output
    rows = json.loads((tmp_path / "r.json").read_text())
    assert len(rows) == 4 and {"descriptor", "protocol", "recall_paper_mean", "n_seeds"} <= set(rows[0])
    assert "recall_paper_mean" in (tmp_path / "r.csv").read_text().splitlines()[0]
    tex = (tmp_path / "r.latex").read_text()
    assert tex.count("\\begin{table}") == tex.count("\\toprule") == tex.count("\\bottomrule") > 5
    assert "% paper-recall-at-100pct-precision-paper-convention-table-i" in tex


def test_no_results_is_one_line_error(tmp_path: Path) -> None:
    res = CliRunner().invoke(cli, ["report", str(tmp_path), "-o", str(tmp_path / "r.md")])
    assert res.exit_code == 2 and "no result.json found" in res.output


def test_loads_every_golden_run() -> None:
    assert len(load_runs([GOLDEN_RUNS])) == 8


def test_notes_and_command_are_included(tmp_path: Path) -> None:
    text = make_report([GOLDEN_RUNS], tmp_path / "r.md", figures=False, notes="Mix wins here.\n",
                       command="lcdbench report x -o r.md").read_text()
    assert "## Discussion\n\nMix wins here." in text
    assert "lcdbench report x -o r.md" in text


def _copy_run(src: Path, dst: Path, edit) -> None:
    shutil.copytree(src, dst)
    p = dst / "result.json"
    d = json.loads(p.read_text())
    edit(d)
    p.write_text(json.dumps(d))


def test_other_matchers_and_controls_are_rows_never_seeds(tmp_path: Path) -> None:
    """A nearest run beside seqslam runs of the same cell is its own row, not a third seed."""
    runs = tmp_path / "runs"
    shutil.copytree(GOLDEN_RUNS, runs)
    src = next(p for p in sorted(runs.iterdir()) if p.name.startswith("sad__T1_R1__"))

    def to_nearest(d):
        d["matcher"] = "nearest"

    def to_untrained(d):
        d["config"] = {"descriptor_conf": {"weights": "untrained"}}

    _copy_run(src, runs / "copy_nearest", to_nearest)
    _copy_run(src, runs / "copy_untrained", to_untrained)
    from lcdbench.reporting.collect import long_table

    agg = aggregate(long_table(load_runs([runs])))
    cell = agg[agg.protocol == "T1_R1"].set_index("descriptor")["n_seeds"].to_dict()
    assert cell["sad · seqslam"] == 2
    assert cell["sad · nearest"] == 1
    assert cell["sad (untrained) · seqslam"] == 1


def test_runs_that_differ_beyond_the_seed_are_refused(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    shutil.copytree(GOLDEN_RUNS, runs)
    src = next(p for p in sorted(runs.iterdir()) if p.name.startswith("sad__T1_R1__"))

    def other_frames(d):
        d["config"] = {"frames": 999}
        d["seed"] = 7

    _copy_run(src, runs / "copy_frames", other_frames)
    from lcdbench.errors import DataError

    with pytest.raises(DataError, match=r"differ in config\.frames"):
        load_runs([runs])


def test_golden_numbers_are_independently_right() -> None:
    """The golden report is checked against numbers computed here from the golden runs'
    per-query arrays by independent code (tests/independent.py), not by the code under test."""
    from independent import mean_std_text, recall_at_full_precision, roc_auc

    text = (GOLDEN_PAGES / "paper.md").read_text()
    per_cell: dict[tuple[str, str], dict[str, list[float]]] = {}
    for folder in sorted(GOLDEN_RUNS.iterdir()):
        d, p = folder.name.split("__")[:2]
        with np.load(folder / "arrays.npz", allow_pickle=False) as z:
            score, correct = z["score"], z["correct"]
        stored = json.loads((folder / "result.json").read_text())["metrics"]
        r, a = recall_at_full_precision(score, correct), roc_auc(score, correct)
        assert stored["recall_at_100p"]["paper"] == pytest.approx(r)
        assert stored["roc_auc"] == pytest.approx(a)
        cell = per_cell.setdefault((d, p), {"recall": [], "auc": []})
        cell["recall"].append(r)
        cell["auc"].append(a)
    sections = text.split("## ")
    table1 = next(s for s in sections if s.startswith("Recall at 100% precision, paper convention"))
    auc = next(s for s in sections if s.startswith("ROC AUC"))
    for (d, p), cell in per_cell.items():
        row1 = next(line for line in table1.splitlines() if line.startswith(f"| {d} · seqslam"))
        row2 = next(line for line in auc.splitlines() if line.startswith(f"| {d} · seqslam"))
        assert mean_std_text(cell["recall"], 100, 1) in row1, (d, p, row1)
        assert mean_std_text(cell["auc"], 1, 3) in row2, (d, p, row2)
