"""`lcdbench report`: tables and figures from saved runs, in markdown, CSV or JSON."""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

from ..storage import atomic_write_bytes
from .collect import aggregate, load_runs, long_table

log = logging.getLogger(__name__)

#: Extra figure makers (sample maps, reconstructions): (out_dir, runs) -> [(caption, file)].
SampleFigure = Callable[[Path, list], list[tuple[str, str]]]


def make_report(paths: list[str | Path], output: str | Path, fmt: str = "md", figures: bool = True,
                sample_figures: list[SampleFigure] | None = None, notes: str | None = None,
                command: str | None = None) -> Path:
    """Write the report of every run under `paths` to `output`; figures go beside it.
    `notes` (markdown) is placed after the header as the author's discussion; `command` is the
    report command itself, listed with the commands that made the runs."""
    output = Path(output)
    runs = load_runs(paths)
    agg = aggregate(long_table(runs))
    if fmt == "csv":
        atomic_write_bytes(output, agg.to_csv(index=False).encode())
        return output
    if fmt == "json":
        atomic_write_bytes(output, agg.to_json(orient="records", indent=2).encode())
        return output
    from .figures import auc_bars, pr_curves
    from .markdown import render

    made: list[tuple[str, str]] = []
    if figures:
        output.parent.mkdir(parents=True, exist_ok=True)
        simulated = any(r.info.get("simulated") for r in runs)
        made += pr_curves(runs, output.parent, simulated)
        made += auc_bars(agg, output.parent, simulated)
        for fn in sample_figures or []:
            made += fn(output.parent, runs)
    atomic_write_bytes(output, render(runs, agg, made, notes=notes, report_command=command).encode())
    log.info("wrote %s with %d figures", output, len(made))
    return output
