"""`lcdbench report`: tables and figures from saved runs, in markdown, CSV or JSON."""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

from ..storage import atomic_write_bytes
from .collect import ORACLE_LABEL, aggregate, check_poolable, load_runs, long_table

log = logging.getLogger(__name__)

#: Extra figure makers (sample maps, reconstructions): (out_dir, runs) -> [(caption, file)].
SampleFigure = Callable[[Path, list], list[tuple[str, str]]]


def make_report(paths: list[str | Path], output: str | Path, fmt: str = "md", figures: bool = True,
                sample_figures: list[SampleFigure] | None = None, notes: str | None = None,
                command: str | None = None) -> Path:
    """Write the report of every run under `paths` to `output`; figures go beside it.
    `notes` (markdown) is placed after the header as the author's discussion; `command` is the
    report command itself, listed with the commands that made the runs. The upper-bound rows
    are derived from the runs' saved viewpoints (reporting.ceiling); runs under the `oracle`
    matcher are left out, since those rows are the same computation."""
    from ..protocol import available_families
    from .ceiling import oracle_runs, run_protocol

    output = Path(output)
    loaded = load_runs(paths)
    runs = [r for r in loaded if r.info.get("matcher") != "oracle"]
    if len(runs) < len(loaded):
        log.info("left out %d run(s) under the oracle matcher: the upper-bound rows are derived from every run",
                 len(loaded) - len(runs))
    if not runs:
        runs = loaded
    bounds = oracle_runs(runs)
    check_poolable(bounds)
    everything = runs + bounds
    long = long_table(everything)
    agg = aggregate(long)
    if fmt == "csv":
        atomic_write_bytes(output, agg.to_csv(index=False).encode())
        return output
    if fmt == "json":
        atomic_write_bytes(output, agg.to_json(orient="records", indent=2).encode())
        return output
    from .figures import auc_bars, pr_curves
    from .markdown import render
    from .ceiling import through_matcher
    from .sections import CAP_SHOWN, layout
    from .sweeps import sweep_curves, sweep_figure

    protocols = {r.info["protocol"]: run_protocol(r.info) for r in everything}
    families = available_families()
    lay = layout(agg, protocols, families)
    made: list[tuple[str, str]] = []
    sweep_figs: dict[str, tuple[str, str]] = {}
    if figures:
        output.parent.mkdir(parents=True, exist_ok=True)
        simulated = any(r.info.get("simulated") for r in runs)
        made += pr_curves(everything, output.parent, simulated, lay.main_protos + lay.revisit_protos)
        plain = agg[agg["descriptor"].isin(lay.plain) & agg["protocol"].isin(lay.main_protos + lay.revisit_protos)]
        if len(plain):
            made += auc_bars(plain, output.parent, simulated)
        for s in lay.sweeps:
            sweep_figs[s.family.name] = sweep_figure(sweep_curves(agg, s), s, lay.labels + [ORACLE_LABEL],
                                                     output.parent, simulated)[0]
        for fn in sample_figures or []:
            made += fn(output.parent, runs)
    # where the single-frame bound is below 100%, the same geometric distances through SeqSLAM
    seq_caps: dict[str, list[float]] = {}
    for b in bounds:
        n_true = b.metrics.get("n_true") or 0
        if n_true and b.metrics["n_correct"] / n_true < CAP_SHOWN:
            seq_caps.setdefault(b.info["protocol"], []).append(through_matcher(b, "seqslam"))
    text = render(runs, agg, made, notes=notes, report_command=command, protocols=protocols, families=families,
                  sweep_figs=sweep_figs, long=long, seq_caps=seq_caps)
    atomic_write_bytes(output, text.encode())
    log.info("wrote %s with %d figures", output, len(made) + len(sweep_figs))
    return output
