"""Find saved runs and aggregate their metrics over noise seeds (pandas)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..result import RESULT_FILE, Result

log = logging.getLogger(__name__)

#: Scalar columns of the long table, from a Result.
METRIC_COLUMNS = (
    "recall_paper", "recall_strict", "roc_auc", "max_f1", "average_precision",
    "descriptor_ms_per_frame", "mapping_ms_per_frame", "matching_ms_total",
)


def find_runs(paths: list[str | Path]) -> list[Path]:
    """Run folders under the given paths (a run folder itself, or any folder holding some)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if (p / RESULT_FILE).exists():
            out.append(p)
        elif p.is_dir():
            out += sorted(r.parent for r in p.rglob(RESULT_FILE))
        else:
            raise DataError(f"{p}: not a run folder or a folder of runs")
    if not out:
        raise DataError(f"no result.json found under {', '.join(map(str, paths))}")
    return sorted(set(out))


def load_runs(paths: list[str | Path]) -> list[Result]:
    """Every run found, loaded with its arrays; sorted by descriptor, protocol, seed."""
    runs = [Result.load(p) for p in find_runs(paths)]
    return sorted(runs, key=lambda r: (r.info["descriptor"], r.info["protocol"], r.info.get("seed", 0)))


def _f(x: object) -> float:
    return np.nan if x is None else float(x)  # null in result.json is a NaN metric


def long_table(runs: list[Result]):
    """One row per run: descriptor, protocol, seed, dataset and the scalar metrics."""
    import pandas as pd

    rows = []
    for r in runs:
        m, t = r.metrics, r.timings
        rec = m.get("recall_at_100p", {})
        rows.append({
            "descriptor": r.info["descriptor"], "protocol": r.info["protocol"], "seed": r.info.get("seed", 0),
            "dataset": r.info.get("dataset"), "matcher": r.info.get("matcher"),
            "recall_paper": _f(rec.get("paper")), "recall_strict": _f(rec.get("strict")),
            "roc_auc": _f(m.get("roc_auc")), "max_f1": _f(m.get("max_f1")),
            "average_precision": _f(m.get("average_precision")),
            "descriptor_ms_per_frame": _f(t.get("descriptor_ms_per_frame")),
            "mapping_ms_per_frame": _f(t.get("mapping_ms_per_frame")),
            "matching_ms_total": _f(t.get("matching_ms_total")),
        })
    return pd.DataFrame(rows)


def aggregate(df):
    """Mean, sample std (ddof=1; NaN for one seed) and count over seeds per descriptor x protocol."""
    g = df.groupby(["descriptor", "protocol"], sort=False)[list(METRIC_COLUMNS)]
    mean = g.mean().add_suffix("_mean")
    std = g.std(ddof=1).add_suffix("_std")
    n = g.size().rename("n_seeds")
    return mean.join(std).join(n).reset_index()
