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

