"""Result envelopes round-trip; broken run folders give one-line errors naming the file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lcdbench.errors import DataError
from lcdbench.result import ARRAYS_FILE, RESULT_FILE, SCHEMA_VERSION, Result


def _result() -> Result:
    info = Result.make_info(descriptor="sad", protocol="T1_R1", dataset="sim", simulated=True)
    arrays = {
        "sequence": np.array(["00", "00", "09"]),
        "query_index": np.arange(3),
        "pred_ref": np.array([0, 5, -1]),
        "score": np.array([2.0, 1.5, -np.inf]),
        "correct": np.array([True, False, False]),
        "has_true_match": np.array([True, True, True]),
    }
    return Result(info, {"roc_auc": 1.0}, {"00": {"roc_auc": 1.0}}, {"matching_ms_total": 3.0}, arrays)


def test_round_trip(tmp_path: Path) -> None:
    r = _result()
    r.save(tmp_path / "run")
    back = Result.load(tmp_path / "run")
    assert back.info["schema_version"] == SCHEMA_VERSION
    assert back.info["descriptor"] == "sad" and back.info["simulated"] is True
    assert back.metrics == r.metrics and back.per_sequence == r.per_sequence and back.timings == r.timings
    for k, v in r.arrays.items():
        np.testing.assert_array_equal(back.arrays[k], v)
    assert {"machine", "versions", "created_utc", "git_commit", "lcdbench_version"} <= set(back.info)


def test_missing_and_corrupt(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="result.json"):
        Result.load(tmp_path)
    r = _result()
    r.save(tmp_path / "run")
    (tmp_path / "run" / ARRAYS_FILE).write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(DataError, match="arrays.npz"):
        Result.load(tmp_path / "run")
    (tmp_path / "run" / RESULT_FILE).write_text("{ not json")
    with pytest.raises(DataError, match="corrupt result file"):
        Result.load(tmp_path / "run")


def test_no_temp_files_left(tmp_path: Path) -> None:
    _result().save(tmp_path / "run")
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == [ARRAYS_FILE, RESULT_FILE]


def test_nan_metrics_are_standard_json(tmp_path: Path) -> None:
    import json

    r = _result()
    r.metrics = {"roc_auc": float("nan"), "recall_at_100p": {"paper": np.float64("nan"), "strict": 0.5}}
    r.save(tmp_path / "run")
    data = json.loads((tmp_path / "run" / RESULT_FILE).read_text(), parse_constant=lambda c: pytest.fail(c))
    assert data["metrics"] == {"roc_auc": None, "recall_at_100p": {"paper": None, "strict": 0.5}}



def _schema1_run(folder: Path) -> dict:
    """A run folder as lcdbench wrote it before schema 2: paper-only max F1 and AP floats, no
    Recall@N or EP, arrays without has_candidate or a ranking."""
    import json

    score = np.array([0.9, 0.8, 0.7, 0.6, -np.inf])
    correct = np.array([True, True, False, True, False])
    metrics = {"recall_at_100p": {"paper": 2 / 3, "strict": 0.5}, "roc_auc": 1.0, "max_f1": 6 / 7,
               "average_precision": 0.9166666666666666, "n_queries": 4, "n_correct": 3, "n_true": 4,
               "n_no_candidate": 1}
    folder.mkdir(parents=True)
    np.savez(folder / ARRAYS_FILE, sequence=np.array(["00"] * 5), query_index=np.arange(5),
             pred_ref=np.array([0, 1, 2, 3, -1]), score=score, correct=correct,
             has_true_match=np.array([True, True, True, True, False]))
    data = {"schema_version": 1, "lcdbench_version": "0.1.0", "descriptor": "sad", "protocol": "revisit",
            "matcher": "nearest", "dataset": "sim", "simulated": True, "d_thresh_m": 5.0, "metrics": metrics,
            "per_sequence": {"00": metrics}, "timings": {"matching_ms_total": 1.0}}
    (folder / RESULT_FILE).write_text(json.dumps(data))
    return metrics


def test_schema_1_results_still_load_and_print(tmp_path: Path) -> None:
    from lcdbench.metrics import from_arrays, metric_value
    from lcdbench.tables import run_summary

    stored = _schema1_run(tmp_path / "old")
    old = Result.load(tmp_path / "old")
    assert old.info["schema_version"] == 1 and old.metrics == stored  # read as stored, not rewritten
    assert metric_value(old.metrics, "max_f1") == stored["max_f1"]
    with pytest.warns(UserWarning):
        again = from_arrays(old.arrays)  # has_candidate taken as pred_ref >= 0, as schema 1 counted it
    assert again["n_no_candidate"] == 1 and again["recall_at_100p"] == stored["recall_at_100p"]
    assert again["max_f1"]["paper"] == pytest.approx(stored["max_f1"])
    assert again["average_precision"]["paper"] == pytest.approx(stored["average_precision"])
    table = run_summary(old)
    row = next(line for line in table.splitlines() if "| all " in line)
    cells = [c.strip() for c in row.strip("|").split("|")]
    # R@100P paper, strict, max F1 strict, EP strict, R@1, max F1 paper, AP, ROC AUC
    assert cells[7:] == ["66.7%", "50.0%", "n/a", "n/a", "n/a", "0.857", "0.917", "1.000"]


def test_unknown_schema_is_refused(tmp_path: Path) -> None:
    import json

    _schema1_run(tmp_path / "run")
    data = json.loads((tmp_path / "run" / RESULT_FILE).read_text())
    data["schema_version"] = SCHEMA_VERSION + 1
    (tmp_path / "run" / RESULT_FILE).write_text(json.dumps(data))
    with pytest.raises(DataError, match=f"schema_version {SCHEMA_VERSION + 1}, expected one of 1, 2"):
        Result.load(tmp_path / "run")


def test_run_summary_shows_the_fields_metrics() -> None:
    from lcdbench.tables import RECALL_NOTE, run_summary

    r = _result()
    m = {"recall_at_100p": {"paper": 0.9, "strict": 0.6}, "roc_auc": 0.95, "max_f1": {"paper": 0.93, "strict": 0.71},
         "average_precision": {"paper": 0.97, "strict": 0.65}, "extended_precision": {"paper": 0.95, "strict": 0.8},
         "recall_at_n": {"1": 0.66, "5": 0.8, "10": 0.9, "25": 1.0}, "n_queries": 3}
    r.metrics, r.per_sequence = m, {"00": m}
    table = run_summary(r)
    header = next(line for line in table.splitlines() if "R@100P paper" in line)
    assert [c.strip() for c in header.strip("|").split("|")][7:] == [
        "R@100P paper", "R@100P strict", "max F1 strict", "EP strict", "R@1", "max F1 paper", "AP", "ROC AUC"]
    row = next(line for line in table.splitlines() if "| all " in line)
    assert [c.strip() for c in row.strip("|").split("|")][7:] == [
        "90.0%", "60.0%", "0.710", "0.800", "66.0%", "0.930", "0.970", "0.950"]
    assert RECALL_NOTE in table and "EP: extended precision" in table and "R@1: Recall@1" in table
