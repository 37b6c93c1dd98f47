"""The matcher study's pieces that need no data: its variants (the reverse sweep), its tables in
both stored shapes of the metrics, and the provenance study.json records."""

from __future__ import annotations

import math

from lcdbench.protocol import load_protocol
from lcdbench.study import default_variants, study_markdown, study_provenance, value


def test_default_variants_sweep_the_sequence_length_both_ways() -> None:
    sweep = [v for v in default_variants() if v.reverse is not None]
    assert {(v.ds_m, v.reverse) for v in sweep} == {(d, r) for d in (10, 20, 40, 80) for r in (False, True)}
    for v in sweep:
        m = v.make()
        assert m.conf["reverse"] is v.reverse and m.conf["ds"] == f"{v.ds_m}m"
    labels = [v.label for v in default_variants()]
    assert len(labels) == len(set(labels))


def _row(metrics: dict) -> dict:
    return {"descriptor": "sad", "protocol": "revisit", "sequences": ["02"], "variant": "nearest", "metrics": metrics}


def test_tables_read_both_shapes_of_the_metrics() -> None:
    old = {"recall_at_100p": {"paper": 0.5, "strict": 0.25}, "max_f1": 0.9, "roc_auc": None}
    new = {"recall_at_100p": {"paper": 0.5, "strict": 0.25}, "max_f1": {"paper": 0.9, "strict": 0.7}, "roc_auc": 0.8}
    assert value(old, "max_f1") == 0.9 and math.isnan(value(old, "max_f1", "strict")) and math.isnan(value(old, "roc_auc"))
    assert value(new, "max_f1", "strict") == 0.7 and value(new, "recall_at_100p", "strict") == 0.25
    assert "| nearest | 50.0% | 25.0% | 0.900 | nan | nan |" in study_markdown([_row(old)], simulated=True)
    assert "| nearest | 50.0% | 25.0% | 0.900 | 0.700 | 0.800 |" in study_markdown([_row(new)], simulated=False)


def test_provenance_names_commit_seeds_sequences_and_weights() -> None:
    protos = [load_protocol("revisit"), load_protocol("T1_R1")]
    p = study_provenance(["sad"], protos, "sim", {"revisit": ("02", "08")})
    assert {"lcdbench_commit", "lcdbench_code"} <= set(p)
    assert p["protocols"]["revisit"] == {"seed": 0, "sequences": ["02", "08"]}
    assert p["protocols"]["T1_R1"]["sequences"] == list(load_protocol("T1_R1").test_sequences)
    assert set(p["sequence_identities"]) == {"02", "08"} | set(load_protocol("T1_R1").test_sequences)
    assert len(p["descriptors"]["sad"]) >= 8
