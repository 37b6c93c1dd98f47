"""Plain-text and markdown tables of results (tabulate)."""

from __future__ import annotations

import math
from typing import Any

from .result import Result


def pct(x: float | None) -> str:
    """A fraction as a percentage with one decimal, or 'n/a'."""
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f}%"


def num(x: float | None, fmt: str = ".3f") -> str:
    """A number formatted, or 'n/a'."""
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)


def dataset_label(info: dict[str, Any]) -> str:
    """The dataset spec, marked SIMULATED where it is."""
    return f"{info.get('dataset')} (SIMULATED)" if info.get("simulated") else str(info.get("dataset"))


def _ms(t: dict[str, Any], key: str, stage: str, fmt: str = ".2f") -> str:
    """A stage figure, or `cached` when the stage did not run in the run's process."""
    if stage in (t.get("stages_cached") or []):
        return "cached"
    return num(t.get(key), fmt)


#: What the metric columns of `run_summary` mean (printed under the table; lcdbench.metrics
#: derives each).
RECALL_NOTE = ("R@100P: recall at 100% precision. paper: of the queries whose best match is correct, the share "
               "accepted before the first wrong one (Yin et al.'s convention; max F1 paper, AP and ROC AUC use it "
               "too). strict: the same accepted matches over every query with a true match, so a loop not closed "
               "correctly is a miss (the positives of OverlapNet's and LoGG3D-Net's KITTI loop-closure F1; "
               "lcdbench.metrics says where their counting differs), as max F1 strict counts. EP: extended precision (Ferrarini et al. 2020), the mean of the precision of the "
               "most confident match and the strict R@100P. R@1: Recall@1, the share of the queries with a true "
               "match whose best-ranked reference lies within d_thresh, at no threshold (n/a: the matcher ranks "
               "no references).")


def run_summary(result: Result, tablefmt: str = "github") -> str:
    """The table `lcdbench run` prints: one row pooled, one per sequence, with the matcher, the
    number of queries and the match radius; the timing table below, stages whose input came
    from a cache shown as `cached`. Results of either schema (metrics.metric_value)."""
    from tabulate import tabulate

    from .metrics import metric_value

    headers = ["descriptor", "protocol", "matcher", "dataset", "sequence", "queries", "d_thresh m", "R@100P paper",
               "R@100P strict", "max F1 strict", "EP strict", "R@1", "max F1 paper", "AP", "ROC AUC"]
    rows = []
    info = result.info
    d_thresh = info.get("d_thresh_m", (info.get("config") or {}).get("protocol", {}).get("d_thresh_m"))
    blocks = [("all", result.metrics)] + list(result.per_sequence.items())
    for seq, m in blocks:
        r1 = (m.get("recall_at_n") or {}).get("1")
        rows.append([info["descriptor"], info["protocol"], info.get("matcher", "?"), dataset_label(info), seq,
                     m.get("n_queries", "?"), num(d_thresh, "g"), pct(metric_value(m, "recall_at_100p", "paper")),
                     pct(metric_value(m, "recall_at_100p", "strict")), num(metric_value(m, "max_f1", "strict")),
                     num(metric_value(m, "extended_precision", "strict")), pct(None if r1 is None else float(r1)),
                     num(metric_value(m, "max_f1")), num(metric_value(m, "average_precision")),
                     num(metric_value(m, "roc_auc"))])
    t = result.timings
    timing = tabulate(
        [[_ms(t, "scan_ms_per_frame", "scan"), _ms(t, "mapping_ms_per_frame", "mapping"),
          _ms(t, "descriptor_ms_per_frame", "describe"), num(t.get("matching_ms_total"), ".0f"),
          "yes" if t.get("maps_from_cache") else "no", "yes" if t.get("features_from_cache") else "no",
          num(sum((t.get("compile_ms") or {}).values()), ".0f") if "compile_ms" in t else "n/a"]],
        headers=["scan read/sim ms/frame", "mapping ms/frame", "descriptor ms/frame", "matching ms total",
                 "maps from cache", "features from cache", "warm-up ms"],
        tablefmt=tablefmt,
    )
    notes = [RECALL_NOTE]
    if t.get("stages_cached"):
        notes.append("cached: the stage's input came from the cache, so this run did not measure it.")
    notes.append("warm-up: first calls (JIT compilation, model set-up), outside every stage figure.")
    return (tabulate(rows, headers=headers, tablefmt=tablefmt, disable_numparse=True) + "\n\n" + timing + "\n\n"
            + "\n".join(notes))
