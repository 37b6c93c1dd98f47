"""`lcdbench report`: tables and figures from saved runs (or their compact export), in markdown with
appendix pages, CSV, LaTeX or JSON."""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

from ..storage import atomic_write_bytes
from ..result import Result
from .collect import (ORACLE_LABEL, aggregate, by_dataset, check_poolable, dataset_of, find_runs, load_runs,
                      long_table, per_sequence_table, pool_key)

log = logging.getLogger(__name__)

#: Extra figure makers (sample maps, reconstructions): (out_dir, runs) -> [(caption, file)].
SampleFigure = Callable[[Path, list], list[tuple[str, str]]]


def _bound_key(bound: Result) -> tuple[str, str, int]:
    """What identifies an upper-bound run: dataset, protocol, noise seed."""
    return dataset_of(bound.info), bound.info["protocol"], int(bound.info.get("seed", 0))


def gather(paths: list[str | Path]) -> tuple[list[Result], list[Result]]:
    """The runs under `paths` and their upper-bound runs, each with its curves
    (reporting.compact): full run folders are loaded with their arrays, the bounds derived
    from them (reporting.ceiling); compact run folders are read as they are, bounds included.
    Runs under the `oracle` matcher are left out (the bounds are the same computation). A bound
    a compact folder holds is kept, and none is derived again for its (dataset, protocol, seed):
    runs added beside a compact folder (a new descriptor's) then share its bounds."""
    from .ceiling import oracle_runs
    from .compact import attach_curves, is_compact_run, load_compact, normalise
    from .sections import CAP_SHOWN

    folders = find_runs(paths)
    compact = [load_compact(f) for f in folders if is_compact_run(f)]
    full = load_runs([f for f in folders if not is_compact_run(f)]) if any(not is_compact_run(f)
                                                                           for f in folders) else []
    loaded = full + [r for r in compact if not r.info.get("upper_bound")]
    runs = [r for r in loaded if r.info.get("matcher") != "oracle"]
    if len(runs) < len(loaded):
        log.info("left out %d run(s) under the oracle matcher: the upper-bound rows are derived from every run",
                 len(loaded) - len(runs))
    if not runs:
        runs = loaded
    runs = sorted(runs, key=lambda r: (*pool_key(r.info), r.info.get("seed", 0)))
    check_poolable(runs)
    per_dataset = by_dataset([r for r in runs if r.arrays])
    kept = [r for r in compact if r.info.get("upper_bound")]
    have = {_bound_key(b) for b in kept}
    bounds = [normalise(b) for rs in per_dataset.values() for b in oracle_runs(rs) if _bound_key(b) not in have]
    bounds += kept
    attach_curves(runs, bounds, CAP_SHOWN)
    bounds = sorted(bounds, key=_bound_key)
    check_poolable(bounds)
    return runs, bounds


def make_report(paths: list[str | Path], output: str | Path, fmt: str = "md", figures: bool = True,
                sample_figures: list[SampleFigure] | None = None, notes: str | None = None,
                command: str | None = None, export: str | Path | None = None,
                notes_name: str = "notes") -> Path:
    """Write the report of every run under `paths` (run folders, or compact folders written by
    `export`) to `output`: page one there, the appendix pages and every table as CSV and LaTeX
    under `tables/` beside it, figures beside it. `fmt` `csv` / `json` write the aggregated
    table instead, `latex` every table of the report as booktabs floats in one file. `notes`
    (markdown, read from `notes_name`) is the author's discussion, its placeholders resolved
    (reporting.notes); `command` is the report command itself, listed with the commands that
    made the runs. `export` also writes the runs read, bounds included, in compact form
    (reporting.compact): a report of that folder is the same bytes. Each dataset gets a part of
    its own (its figures in a subfolder named by its tag when there are several): runs of
    different datasets are never averaged or drawn together."""
    from ..protocol import available_families

    output = Path(output)
    runs, bound_runs = gather(paths)
    per_dataset = by_dataset(runs)
    bounds = {d: [b for b in bound_runs if dataset_of(b.info) == d] for d in per_dataset}
    long = long_table(runs + bound_runs)
    agg = aggregate(long)
    if fmt == "csv":
        atomic_write_bytes(output, agg.to_csv(index=False).encode())
        return output
    if fmt == "json":
        atomic_write_bytes(output, agg.to_json(orient="records", indent=2).encode())
        return output
    from ..runconfig import dataset_tag
    from .ceiling import run_protocol
    from .markdown import Part, render
    from .notes import Notes
    from .pages import latex_document, write_tables

    families = available_families()
    seq_long = per_sequence_table(runs + bound_runs)
    seq_agg = aggregate(seq_long) if len(seq_long) else None
    if notes:
        notes = Notes(agg, seq_agg, {k: list(f.members) for k, f in families.items()}, len(runs),
                      notes_name).resolve(notes)
    parts = []
    subs: dict[str, str] = {}
    for d in per_dataset if len(per_dataset) > 1 else ():
        tag = dataset_tag(d)
        subs[d] = tag if tag not in subs.values() else f"{tag}-{len(subs) + 1}"  # folder:/a/x beside folder:/b/x
    draw = figures and fmt == "md"
    for d, rs in per_dataset.items():
        sub = subs.get(d, "")
        part = Part(d, rs, agg[agg["dataset"] == d].reset_index(drop=True),
                    long[long["dataset"] == d].reset_index(drop=True),
                    {r.info["protocol"]: run_protocol(r.info) for r in rs + bounds[d]},
                    seq_agg=None if seq_agg is None else seq_agg[seq_agg["dataset"] == d].reset_index(drop=True),
                    sub=sub)
        if draw:
            _part_figures(part, bounds[d], output.parent / sub, families)
            if sub:
                part.figures = [(c, f"{sub}/{f}") for c, f in part.figures]
                part.sweep_figs = {k: (c, f"{sub}/{f}") for k, (c, f) in part.sweep_figs.items()}
        part.seq_caps = _seq_caps(bounds[d])
        parts.append(part)
    made: list[tuple[str, str]] = []
    if draw:
        made = _sample_figures(paths, runs, output.parent, sample_figures or [])
    if export is not None:
        from .compact import export_compact

        export_compact(runs + bound_runs, export, made)
    lines, front_tables, pages = render(runs, parts, made, notes=notes, report_command=command, families=families)
    if fmt == "latex":
        atomic_write_bytes(output, latex_document([("page-one", lines, front_tables)]
                                                  + [(p.stem, p.lines, p.tables) for p in pages]).encode())
        return output
    tables_dir = output.parent / "tables"
    tables_dir.mkdir(parents=True, exist_ok=True)
    for p in pages:
        text = "\n".join(write_tables(p.lines, p.tables, tables_dir, p.stem)).rstrip() + "\n"
        atomic_write_bytes(tables_dir / f"{p.stem}.md", text.encode())
    lines = write_tables(lines, front_tables, tables_dir, "page-one", "tables/")
    first_link = next((i for i, ln in enumerate(lines) if "](tables/" in ln and ln.startswith("- [")), len(lines))
    if first_link > PAGE_ONE_LINES:
        log.warning("%s: %d lines before the first appendix link (at most %d read at a glance); shorten the notes",
                    output, first_link, PAGE_ONE_LINES)
    atomic_write_bytes(output, ("\n".join(lines).rstrip() + "\n").encode())
    log.info("wrote %s, %d appendix pages, %d figures", output, len(pages),
             len(made) + sum(len(p.figures) + len(p.sweep_figs) for p in parts))
    return output


def _sample_figures(paths: list, runs: list[Result], out_dir: Path, makers: list[SampleFigure]) -> list[tuple[str, str]]:
    """The sample figures: made by `makers` from runs with arrays (they need the dataset or the
    weights); for compact runs only, the ones their export recorded (reporting.compact), reused
    from `out_dir` where the files are, never redrawn."""
    from .compact import recorded_samples

    if any(r.arrays for r in runs):
        return [f for fn in makers for f in fn(out_dir, runs)]
    made = []
    for caption, name in recorded_samples(paths):
        if (out_dir / name).is_file():
            made.append((caption, name))
        else:
            log.warning("sample figure %s recorded by the compact runs is not in %s: left out", name, out_dir)
    return made


#: Page one's length before the first appendix link, at most.
PAGE_ONE_LINES = 150


def _part_figures(part, bounds: list, out_dir: Path, families: dict) -> None:
    """The figures of one dataset's runs (reporting.figures, reporting.sweeps), written to
    `out_dir`, drawn from the runs' curves and the aggregated table only."""
    from .figures import heatmaps, pr_figures, recall_at_n_figures, trajectory_figures
    from .markdown import dataset_kind
    from .sections import layout
    from .sweeps import sweep_curves, sweep_figure

    out_dir.mkdir(parents=True, exist_ok=True)
    agg = part.agg
    lay = layout(agg, part.protocols, families)
    simulated = dataset_kind(part.runs) == "SIMULATED"
    protos = lay.main_protos + lay.revisit_protos
    part.figures += heatmaps(agg, lay.labels + [ORACLE_LABEL], protos, out_dir, simulated)
    part.figures += trajectory_figures(part.runs, out_dir, simulated, lay.revisit_protos)
    part.figures += pr_figures(part.runs + bounds, out_dir, simulated, protos)
    part.figures += recall_at_n_figures(agg, protos, out_dir, simulated)
    for s in lay.sweeps:
        part.sweep_figs[s.family.name] = sweep_figure(sweep_curves(agg, s), s, lay.labels + [ORACLE_LABEL],
                                                      out_dir, simulated)[0]


def _seq_caps(bounds: list) -> dict[str, list[float]]:
    """Where the single-frame bound is below CAP_SHOWN, the same geometric distances through
    SeqSLAM, per protocol and seed (computed with the bounds' curves, reporting.compact)."""
    from .compact import curves_of

    caps: dict[str, list[float]] = {}
    for b in bounds:
        v = curves_of(b).get("through_seqslam")
        if v is not None:
            caps.setdefault(b.info["protocol"], []).append(float(v))
    return caps
