"""Discussion placeholders (reporting.notes, docs/report.md): values and counts from the runs,
and a placeholder that resolves to nothing fails the report with an error naming it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from fake_runs import save_run

from lcdbench.cli import cli
from lcdbench.errors import DataError
from lcdbench.reporting import make_report

PROTOS = ("T1_R1", "T10_R1.5", "T5_R1")


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("notes_runs")
    for d in ("sad", "mix"):
        for p in PROTOS:
            for seed in (0, 1):
                save_run(root, d, p, seed, "nearest", sequences=("00",))
    return root


def _metric(runs: Path, d: str, p: str, get) -> list[float]:
    return [get(json.loads(f.read_text())) for f in sorted(runs.glob(f"{d}__{p}__nearest__seed*/result.json"))]


def _discussion(runs: Path, tmp_path: Path, notes: str) -> str:
    text = make_report([runs], tmp_path / "r.md", figures=False, notes=notes, notes_name="disc.md").read_text()
    return text.split("## Discussion\n\n")[1].split("\n\n")[0]


def test_values_come_from_the_runs(runs: Path, tmp_path: Path) -> None:
    notes = ("A {{ recall_strict | mix · nearest | T10_R1.5 }} B {{ max_f1_strict | sad · nearest | T1_R1 }} "
             "C {{ roc_auc | mix · nearest | T1_R1 | pm }} D {{ seeds | sad · nearest | T5_R1 }} E {{ runs }} "
             "F {{ recall_paper | mix · nearest | T1_R1 | seq=00 | digits=2 }}")
    got = _discussion(runs, tmp_path, notes).split()
    rs = _metric(runs, "mix", "T10_R1.5", lambda d: d["metrics"]["recall_at_100p"]["strict"])
    f1 = _metric(runs, "sad", "T1_R1", lambda d: d["metrics"]["max_f1"]["strict"])
    auc = _metric(runs, "mix", "T1_R1", lambda d: d["metrics"]["roc_auc"])
    seq = _metric(runs, "mix", "T1_R1", lambda d: d["per_sequence"]["00"]["recall_at_100p"]["paper"])
    assert got[got.index("A") + 1] == f"{100 * np.mean(rs):.1f}"
    assert got[got.index("B") + 1] == f"{np.mean(f1):.3f}"
    assert " ".join(got[got.index("C") + 1:got.index("D")]) == f"{np.mean(auc):.3f} ± {np.std(auc, ddof=1):.3f}"
    assert got[got.index("D") + 1] == "2" and got[got.index("E") + 1] == "12"
    assert got[got.index("F") + 1] == f"{100 * np.mean(seq):.2f}"


def test_count_of_protocols_where_one_row_beats_another(runs: Path, tmp_path: Path) -> None:
    def mean_auc(d: str, p: str) -> float:
        return float(np.mean(_metric(runs, d, p, lambda x: x["metrics"]["roc_auc"])))

    wins = sum(mean_auc("mix", p) > mean_auc("sad", p) for p in PROTOS)
    got = _discussion(runs, tmp_path, "{{ count roc_auc | mix · nearest > sad · nearest | paper }} and "
                                      "{{ count roc_auc | mix · nearest <= sad · nearest | T1_R1, T5_R1 }}")
    # the family `paper` has six members; three of them were run
    first, second = got.split(" and ")
    assert first == f"{wins} of 3"
    assert second == f"{sum(mean_auc('mix', p) <= mean_auc('sad', p) for p in ('T1_R1', 'T5_R1'))} of 2"


@pytest.mark.parametrize("placeholder, why", [
    ("{{ recall_strict | nope · nearest | T1_R1 }}", "no row 'nope · nearest'"),
    ("{{ recall_strict | mix · nearest | T10_R1 }}", "has no run under protocol 'T10_R1'"),
    ("{{ recal_strict | mix · nearest | T1_R1 }}", "unknown metric 'recal_strict'"),
    ("{{ recall_strict | mix · nearest | T1_R1 | seq=09 }}", "no sequence '09'"),
    ("{{ recall_at_1 | mix · nearest | T1_R1 | colour=red }}", "unknown option"),
    ("{{ count roc_auc | mix · nearest > sad · nearest | T10_R1 }}", "no protocol of 'T10_R1' has both rows"),
    ("{{ count roc_auc | mix · nearest | paper }}", "expected ROW_A > ROW_B"),
    ("{{ recall_strict | mix · nearest }}", "expected {{ METRIC | ROW | PROTOCOL }}"),
])
def test_a_placeholder_that_resolves_to_nothing_is_an_error(runs: Path, tmp_path: Path, placeholder: str,
                                                          why: str) -> None:
    with pytest.raises(DataError, match=r"disc\.md, line 2: placeholder .* resolves to nothing: ") as e:
        make_report([runs], tmp_path / "r.md", figures=False, notes=f"first line\nsee {placeholder}\n",
                    notes_name="disc.md")
    assert why in str(e.value)
    assert not (tmp_path / "r.md").exists()


def test_an_undefined_value_is_an_error_not_a_nan(tmp_path: Path) -> None:
    save_run(tmp_path / "runs", "sad", "T1_R1", 0, "nearest", sequences=("00",), old=True)
    with pytest.raises(DataError, match="max_f1_strict is not recorded"):
        make_report([tmp_path / "runs"], tmp_path / "r.md", figures=False,
                    notes="{{ max_f1_strict | sad · nearest | T1_R1 }}")


def test_cli_names_the_placeholder_in_one_line(runs: Path, tmp_path: Path) -> None:
    notes = tmp_path / "discussion.md"
    notes.write_text("Mix reaches {{ recall_strict | mix · seqslam | T1_R1 }}.\n")
    res = CliRunner().invoke(cli, ["report", str(runs), "-o", str(tmp_path / "r.md"), "--no-figures",
                                   "--notes", str(notes)])
    assert res.exit_code == 2
    (line,) = res.output.strip().splitlines()
    assert str(notes) in line and "{{ recall_strict | mix · seqslam | T1_R1 }}" in line and "no row" in line
    notes.write_text("Mix reaches {{ recall_strict | mix · nearest | T1_R1 }}; unclosed {{ here.\n")
    res = CliRunner().invoke(cli, ["report", str(runs), "-o", str(tmp_path / "r.md"), "--no-figures",
                                   "--notes", str(notes)])
    assert res.exit_code == 2 and "unclosed placeholder" in res.output
