"""The committed report regenerates from the committed compact runs (docs/report.md): run from
the repository root, REPORT_COMMAND reproduces reports/sim/README.md and its tables byte for
byte, without simulating or loading weights. Skipped until reports/sim/runs is committed.

The fast test compares every table page with its CSV and LaTeX, and page one up to its
appendix links, from a report made without figures; the slow one (`-m slow`) draws the figures too and
compares every file the report writes."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from lcdbench.reporting import make_report
from lcdbench.reporting.compact import MARKER_FILE, recorded_samples

ROOT = Path(__file__).resolve().parent.parent
REPORT = ROOT / "reports" / "sim"
RUNS = REPORT / "runs"
NOTES = REPORT / "discussion.md"
#: The command that makes the committed report, from the repository root (its header names it).
REPORT_COMMAND = "lcdbench report reports/sim/runs -o reports/sim/README.md --notes reports/sim/discussion.md"
#: Appendix pages that embed figures (their links exist only when figures are drawn).
FIGURE_PAGES = ("figures.md",)

pytestmark = pytest.mark.skipif(not (RUNS / MARKER_FILE).is_file(), reason="no committed compact runs (reports/sim/runs)")


def _regenerate(out: Path, figures: bool) -> Path:
    out.mkdir(parents=True)
    for _, name in recorded_samples([RUNS]):  # committed sample figures are reused, never redrawn
        shutil.copy(REPORT / name, out / name)
    return make_report([RUNS], out / "README.md", figures=figures, notes=NOTES.read_text() if NOTES.is_file() else None,
                       notes_name="reports/sim/discussion.md", command=REPORT_COMMAND)


def _before_figures(text: str) -> str:
    """Page one up to its appendix links (the figures page is linked only when figures are drawn)."""
    return text.split("\n## Appendix\n")[0]


def test_committed_tables_regenerate_byte_for_byte(tmp_path: Path) -> None:
    out = _regenerate(tmp_path / "r", figures=False)
    assert _before_figures(out.read_text()) == _before_figures((REPORT / "README.md").read_text())
    made = sorted(p.name for p in (tmp_path / "r" / "tables").iterdir())
    committed = sorted(p.name for p in (REPORT / "tables").iterdir())
    assert set(made) <= set(committed)
    for name in made:
        if name in FIGURE_PAGES or (name.endswith(".md") and "sweep" in name):
            continue
        assert (tmp_path / "r" / "tables" / name).read_bytes() == (REPORT / "tables" / name).read_bytes(), name


@pytest.mark.slow
def test_committed_report_regenerates_byte_for_byte(tmp_path: Path) -> None:
    _regenerate(tmp_path / "r", figures=True)
    made = {str(p.relative_to(tmp_path / "r")): p for p in (tmp_path / "r").rglob("*") if p.is_file()}
    for rel, p in sorted(made.items()):
        assert p.read_bytes() == (REPORT / rel).read_bytes(), rel
