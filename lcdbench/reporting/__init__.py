"""`lcdbench report`: tables and figures from saved runs, in markdown, CSV or JSON."""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

from ..storage import atomic_write_bytes
from .collect import ORACLE_LABEL, aggregate, by_dataset, check_poolable, load_runs, long_table

log = logging.getLogger(__name__)

#: Extra figure makers (sample maps, reconstructions): (out_dir, runs) -> [(caption, file)].
SampleFigure = Callable[[Path, list], list[tuple[str, str]]]


def make_report(paths: list[str | Path], output: str | Path, fmt: str = "md", figures: bool = True,
                sample_figures: list[SampleFigure] | None = None, notes: str | None = None,
                command: str | None = None) -> Path:
    """Write the report of every run under `paths` to `output`; figures go beside it.
    `notes` (markdown) is placed after the header as the author's discussion; `command` is the
    report command itself, listed with the commands that made the runs. Each dataset gets a
    part of its own (its figures in a subfolder named by its tag when there are several): runs
    of different datasets are never averaged or drawn together. The upper-bound rows are derived
    from the runs' saved viewpoints (reporting.ceiling); runs under the `oracle` matcher are left
    out, since those rows are the same computation."""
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
    per_dataset = by_dataset(runs)
    bounds = {d: oracle_runs(rs) for d, rs in per_dataset.items()}
    for b in bounds.values():
        check_poolable(b)
    long = long_table(runs + [b for bs in bounds.values() for b in bs])
    agg = aggregate(long)
    if fmt == "csv":
        atomic_write_bytes(output, agg.to_csv(index=False).encode())
        return output
    if fmt == "json":
        atomic_write_bytes(output, agg.to_json(orient="records", indent=2).encode())
        return output
    from ..runconfig import dataset_tag
    from .markdown import Part, render

    families = available_families()
    parts = []
    subs: dict[str, str] = {}
    for d in per_dataset if len(per_dataset) > 1 else ():
        tag = dataset_tag(d)
        subs[d] = tag if tag not in subs.values() else f"{tag}-{len(subs) + 1}"  # folder:/a/x beside folder:/b/x
    for d, rs in per_dataset.items():
        sub = subs.get(d, "")
        part = Part(d, rs, agg[agg["dataset"] == d].reset_index(drop=True),
                    long[long["dataset"] == d].reset_index(drop=True),
                    {r.info["protocol"]: run_protocol(r.info) for r in rs + bounds[d]})
        if figures:
            _part_figures(part, bounds[d], output.parent / sub, families)
            if sub:
                part.figures = [(c, f"{sub}/{f}") for c, f in part.figures]
                part.sweep_figs = {k: (c, f"{sub}/{f}") for k, (c, f) in part.sweep_figs.items()}
        part.seq_caps = _seq_caps(bounds[d])
        parts.append(part)
    made: list[tuple[str, str]] = []
    if figures:
        for fn in sample_figures or []:
            made += fn(output.parent, runs)
    text = render(runs, parts, made, notes=notes, report_command=command, families=families)
    atomic_write_bytes(output, text.encode())
    log.info("wrote %s with %d figures", output,
             len(made) + sum(len(p.figures) + len(p.sweep_figs) for p in parts))
    return output


def _part_figures(part, bounds: list, out_dir: Path, families: dict) -> None:
    """The PR curves, AUC bars and sweep figures of one dataset's runs, written to `out_dir`."""
    from .figures import auc_bars, pr_curves
    from .markdown import dataset_kind
    from .sections import layout
    from .sweeps import sweep_curves, sweep_figure

    out_dir.mkdir(parents=True, exist_ok=True)
    agg = part.agg
    lay = layout(agg, part.protocols, families)
    simulated = dataset_kind(part.runs) == "SIMULATED"
    part.figures += pr_curves(part.runs + bounds, out_dir, simulated, lay.main_protos + lay.revisit_protos)
    plain = agg[agg["descriptor"].isin(lay.plain) & agg["protocol"].isin(lay.main_protos + lay.revisit_protos)]
    if len(plain):
        part.figures += auc_bars(plain, out_dir, simulated)
    for s in lay.sweeps:
        part.sweep_figs[s.family.name] = sweep_figure(sweep_curves(agg, s), s, lay.labels + [ORACLE_LABEL],
                                                      out_dir, simulated)[0]


def _seq_caps(bounds: list) -> dict[str, list[float]]:
    """Where the single-frame bound is below CAP_SHOWN, the same geometric distances through
    SeqSLAM, per protocol and seed."""
    from .ceiling import through_matcher
    from .sections import CAP_SHOWN

    caps: dict[str, list[float]] = {}
    for b in bounds:
        n_true = b.metrics.get("n_true") or 0
        if n_true and b.metrics["n_correct"] / n_true < CAP_SHOWN:
            caps.setdefault(b.info["protocol"], []).append(through_matcher(b, "seqslam"))
    return caps
