"""The markdown report: header, then per dataset the paper grid with the paper's tables side by
side with ours, the sections of reporting.sections, timings (reporting.timings), figure links.
Runs of different datasets are never in one table: each dataset has a part of its own."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .. import paper_reference
from ..protocol import PAPER_PROTOCOLS, Protocol, ProtocolFamily
from ..result import Result
from . import grid, sections
from .collect import ORACLE_LABEL, by_dataset
from .timings import timing_section


def _paper_table(table: dict[str, dict[str, float]], descs: list[str], scale: float, digits: int) -> str | None:
    descs = list(dict.fromkeys(d.split(" ")[0] for d in descs))
    rows = [[d, *(f"{scale * table[d][p]:.{digits}f}" for p in PAPER_PROTOCOLS)] for d in descs if d in table]
    return grid.md_table(["descriptor", *PAPER_PROTOCOLS], rows) if rows else None


def _unique(runs: list[Result], key) -> list[Any]:
    seen: dict[str, Any] = {}
    for r in runs:
        v = key(r)
        seen.setdefault(repr(v), v)
    return list(seen.values())


def _machine(info: dict[str, Any]) -> str:
    m = info.get("machine", {})
    return f"{m.get('node', '?')} ({m.get('machine', '?')}, {m.get('cpu_count', '?')} CPUs, Python {m.get('python', '?')})"


def dataset_kind(runs: list[Result]) -> str:
    """What the runs' dataset is: `SIMULATED` where every run says so (`info.simulated`),
    `real` where every run says it is not, else `not recorded whether simulated`."""
    flags = {r.info.get("simulated") for r in runs}
    if flags == {True}:
        return "SIMULATED"
    return "real" if flags == {False} else "not recorded whether simulated"


_KIND_TEXT = {
    "SIMULATED": "**SIMULATED**: lcdbench's embedded LiDAR simulator (a procedural city scanned by a simulated HDL-64E)",
    "real": "**real data**: recorded scans read by lcdbench",
}


def header(runs: list[Result], report_command: str | None = None) -> list[str]:
    """Title, SIMULATED notice (every run simulated) or one line per dataset saying what it
    is, provenance table, commands and mixing warnings."""
    infos = [r.info for r in runs]
    parts = by_dataset(runs)
    kinds = {d: dataset_kind(rs) for d, rs in parts.items()}
    datasets = list(parts)
    machines = _unique(runs, lambda r: _machine(r.info))
    versions = _unique(runs, lambda r: r.info.get("versions", {"lcdbench": r.info.get("lcdbench_version")}))
    commits = _unique(runs, lambda r: r.info.get("git_commit"))
    seqs = _unique(runs, lambda r: ", ".join(r.info.get("sequences", [])))
    frames = _unique(runs, lambda r: r.info.get("n_frames"))
    created = sorted(i.get("created_utc", "") for i in infos)
    out = ["# lcdbench report", ""]
    if set(kinds.values()) == {"SIMULATED"}:
        out += ["> **SIMULATED DATA.** Every number below comes from lcdbench's embedded LiDAR simulator",
                "> (a procedural city scanned by a simulated HDL-64E), not from KITTI. The paper's numbers",
                "> are KITTI on a Titan X and are shown only for orientation.", ""]
    else:
        for d, k in kinds.items():
            out += [f"> **Dataset `{d}`** ({len(parts[d])} runs): {_KIND_TEXT.get(k, k)}.", ">"]
        out += ["> The paper's numbers are KITTI on a Titan X and are shown only for orientation.", ""]
    odometry = sorted({f"{i.get('dataset')} {s}" for i in infos for s, n in (i.get("dataset_notes") or {}).items()
                       if n.get("ground_truth")})
    if odometry:
        out += [f"> **POSES FROM ODOMETRY, NOT GROUND TRUTH** ({', '.join(odometry)}): LiDAR odometry drifts,",
                "> so which frames revisit a place (has_true_match, correct) is only as good as the odometry.", ""]
    rows = [
        ["dataset", ", ".join(f"{d} ({k})" for d, k in kinds.items())],
        ["sequences", " / ".join(seqs)],
        ["frames per sequence", " / ".join(", ".join(f"{k}: {v}" for k, v in (f or {}).items()) for f in frames)],
        ["matcher", ", ".join(map(str, _unique(runs, lambda r: r.info.get("matcher"))))],
        ["runs", str(len(runs))],
        ["lcdbench", ", ".join(sorted({str(v.get("lcdbench")) for v in versions}))],
        ["commit", ", ".join(str(c) for c in commits)],
        ["machine", "; ".join(machines)],
        ["created (UTC)", f"{created[0]} to {created[-1]}" if created else "?"],
    ]
    out += [grid.md_table(["", ""], rows), ""]
    commands = [c for c in _unique(runs, lambda r: r.info.get("command")) if c]
    if report_command:
        commands.append(report_command)
    if commands:
        out += ["Commands that produced these runs:", "", "```", *commands, "```", ""]
    warnings = []
    if len(datasets) > 1:
        warnings.append(f"results mix datasets: {', '.join(datasets)}; each has a part of its own below and runs of "
                        "different datasets are never averaged together")
    if len(machines) > 1:
        warnings.append(f"results mix machines: {'; '.join(machines)} (timings are not comparable)")
    if len(versions) > 1:
        warnings.append("results mix library versions: " + "; ".join(
            ", ".join(f"{k} {v}" for k, v in sorted(d.items())) for d in versions))
    if len(commits) > 1:
        warnings.append(f"results mix lcdbench commits: {', '.join(map(str, commits))}")
    for w in warnings:
        out += [f"> **Warning:** {w}.", ""]
    return out


@dataclass
class Part:
    """The runs of one dataset and what the report derived from them: the aggregated table
    `agg` (upper-bound rows included), the per-run table `long`, the runs' protocols by name,
    figures as (caption, relative path) pairs, sweep figures by family name and the upper bound
    through SeqSLAM per protocol (reporting.ceiling)."""

    dataset: str
    runs: list[Result]
    agg: Any
    long: Any = None
    protocols: dict[str, Protocol] = field(default_factory=dict)
    figures: list[tuple[str, str]] = field(default_factory=list)
    sweep_figs: dict[str, tuple[str, str]] = field(default_factory=dict)
    seq_caps: dict[str, list[float]] = field(default_factory=dict)


def render(runs: list[Result], parts: list[Part], figures: list[tuple[str, str]] | None = None,
           notes: str | None = None, report_command: str | None = None,
           families: dict[str, ProtocolFamily] | None = None) -> str:
    """The whole markdown report: the header over every run, the author's `notes` as the
    discussion, then the tables of each dataset's Part (under a heading of its own when there
    are several) and `figures` (caption, relative path) that belong to no one dataset. `runs`
    are the runs the report was made from (the upper-bound rows are derived from them)."""
    out = header(runs, report_command)
    if notes:
        out += ["## Discussion", "", notes.strip(), ""]
    out += ["Rows are a descriptor under one matcher (`seqslam` with this version's defaults, `nearest` = "
            "single-frame nearest neighbour, ...); `(untrained)` rows are the same networks at their seeded random "
            "initialisation. Runs are averaged only over noise seeds, never across matchers, parameters or "
            "datasets.", ""]
    figures = list(figures or [])
    if len(parts) == 1:
        out += part_body(parts[0], families or {}, extra_figures=figures)
        return "\n".join(out).rstrip() + "\n"
    for part in parts:
        kind = dataset_kind(part.runs)
        out += [f"## Dataset `{part.dataset}` ({kind})", ""]
        out += [f"#{line}" if line.startswith("#") else line for line in part_body(part, families or {})]
    out += _figure_lines(figures)
    return "\n".join(out).rstrip() + "\n"


def _figure_lines(figures: list[tuple[str, str]]) -> list[str]:
    out = ["## Figures", ""] if figures else []
    for caption, path in figures:
        out += [f"![{caption}]({path})", "", f"*{caption}*", ""]
    return out


def part_body(part: Part, families: dict[str, ProtocolFamily],
              extra_figures: list[tuple[str, str]] | None = None) -> list[str]:
    """Every table and figure of one dataset's runs (headings from `##`)."""
    agg, protocols, long = part.agg, part.protocols, part.long
    lay = sections.layout(agg, protocols, families)
    descs = lay.plain
    counts = sorted({int(n) for n in agg["n_seeds"]}) if len(agg) else [0]
    seeds_note = (f"mean ± std over {counts[0]} noise seeds per cell" if len(counts) == 1 and counts[0] > 1
                  else "one noise seed per cell" if counts == [1]
                  else f"mean ± std over the noise seeds of each cell (n = {', '.join(map(str, counts))}; "
                       "the table 'Seeds per cell' gives each cell's n; protocols without noise have one)")
    sim = dataset_kind(part.runs) == "SIMULATED"
    ours = "ours (SIMULATED)" if sim else "ours"
    main_rows = lay.plain + ([ORACLE_LABEL] if (agg["descriptor"] == ORACLE_LABEL).any() else [])

    def section(title: str, metric: str, scale: float, digits: int, note: str, rows: list[str] = main_rows,
                protos: list[str] = lay.main_protos) -> list[str]:
        rows = [r for r in rows if sections.has_cells(agg, r, protos)]
        if not rows or not protos:
            return []
        h, body = grid.pivot(agg, metric, scale, digits, rows=rows, protos=protos)
        return [f"## {title}", "", f"{note} — {ours}, {seeds_note}.", "", grid.md_table(h, body), ""]

    out: list[str] = []
    out += section("Recall at 100% precision, paper convention (Table I)", "recall_paper", 100, 1,
                   "Percent; a false negative is a correct match rejected by the threshold")
    paper = _paper_table(paper_reference.RECALL_AT_100P, descs, 100, 1)
    if paper and lay.main_protos:
        out += [f"The paper's Table I, for comparison ({paper_reference.SOURCE}), percent:", "", paper, ""]
    out += section("Recall at 100% precision, strict convention", "recall_strict", 100, 1,
                   "Percent; a false negative is any query with a true match not accepted correctly")
    out += section("ROC AUC (the paper's Fig. 7 as a table)", "roc_auc", 1, 3, "Area under the ROC curve")
    out += section("Maximum F1", "max_f1", 1, 3, "Best F1 over thresholds, paper convention")
    out += section("Average precision", "average_precision", 1, 3, "scikit-learn average precision, paper convention")
    out += sections.variant_sections(agg, lay, ours, seeds_note)
    out += sections.revisit_section(agg, lay, protocols, ours, seeds_note)
    out += sections.robustness_section(agg, lay, part.sweep_figs, ours, seeds_note)
    if long is not None and lay.sweeps:
        out += sections.cost_section(long, lay, "###")
    out += sections.ceiling_section(agg, protocols, ours, part.seq_caps)
    out += timing_section(part.runs, ours)
    paper = _paper_table(paper_reference.INFERENCE_MS, descs, 1, 1)
    if paper:
        out += [f"The paper's Table III, for comparison ({paper_reference.SOURCE}), ms per frame:", "", paper, ""]
    out += section("Matching time, ms per run", "matching_ms_total", 1, 0,
                   "Distance matrix plus matcher, all sequences of a run, on the CPUs of the timing table",
                   lay.plain, lay.main_protos + lay.revisit_protos)
    if long is not None and not lay.sweeps:
        out += sections.cost_section(long, lay)
    h, rows = grid.pivot(agg.assign(n_mean=agg["n_seeds"], n_std=float("nan")), "n", 1, 0, rows=lay.labels)
    out += ["## Seeds per cell", "", "Number of noise seeds averaged in each cell above.", "", grid.md_table(h, rows), ""]
    out += _figure_lines(part.figures + list(extra_figures or []))
    return out
