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


def run_summary(result: Result, tablefmt: str = "github") -> str:
    """The table `lcdbench run` prints: one row pooled, one per sequence."""
    from tabulate import tabulate

    headers = ["descriptor", "protocol", "dataset", "sequence", "R@100P paper", "R@100P strict",
               "ROC AUC", "max F1", "AP"]
    rows = []
    info = result.info
    blocks = [("all", result.metrics)] + list(result.per_sequence.items())
    for seq, m in blocks:
        r = m.get("recall_at_100p", {})
        rows.append([info["descriptor"], info["protocol"], dataset_label(info), seq, pct(r.get("paper")),
                     pct(r.get("strict")), num(m.get("roc_auc")), num(m.get("max_f1")), num(m.get("average_precision"))])
    t = result.timings
    timing = tabulate(
        [[num(t.get("scan_ms_per_frame"), ".2f"), num(t.get("mapping_ms_per_frame"), ".2f"), num(t.get("descriptor_ms_per_frame"), ".2f"),
          num(t.get("matching_ms_total"), ".0f"), "yes" if t.get("maps_from_cache") else "no"]],
        headers=["scan read/sim ms/frame", "mapping ms/frame", "descriptor ms/frame", "matching ms total", "maps from cache"],
        tablefmt=tablefmt,
    )
    return tabulate(rows, headers=headers, tablefmt=tablefmt) + "\n\n" + timing
