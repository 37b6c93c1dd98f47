"""The markdown report: page one (header, discussion, per dataset the paper's Table I and Table
III side by side with ours and the revisit summary, reporting.front; links to the appendix; the
main figures) and the appendix pages under `tables/` (APPENDIX: the paper grid, revisits, each
drawn sweep, per-sequence tables, the ceiling, timings, seeds per cell, every figure), built
from the sections of reporting.sections and reporting.timings. Runs of different datasets are
never in one table: each dataset has a part of its own and pages of its own."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .. import paper_reference
from ..protocol import PAPER_PROTOCOLS, Protocol, ProtocolFamily
from ..result import Result
from . import grid, sections
from .collect import ORACLE_LABEL, by_dataset
from .grid import order_protocols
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


def _commands(runs: list[Result], report_command: str | None) -> list[str]:
    """The distinct commands recorded by the runs, then the report's own."""
    commands = [c for c in _unique(runs, lambda r: r.info.get("command")) if c]
    return commands + ([report_command] if report_command else [])


def commands_section(runs: list[Result], report_command: str | None = None) -> list[str]:
    """Every command that produced the runs, and the report's (after the appendix links, so
    that a long grid does not push page one's tables down)."""
    commands = _commands(runs, report_command)
    return ["## Commands", "", "Commands that produced these runs:", "", "```", *commands, "```", ""] if commands else []


def header(runs: list[Result], report_command: str | None = None) -> list[str]:
    """Title, SIMULATED notice (every run simulated) or one line per dataset saying what it
    is, provenance table, a link to the commands (commands_section) and mixing warnings."""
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
        ["descriptors", ", ".join(lb.partition(" · ")[0] for lb in grid.order_rows([f"{r.info['descriptor']} · "
                                                                                     for r in runs]))],
        ["protocols", ", ".join(order_protocols([r.info["protocol"] for r in runs]))],
        ["matcher", ", ".join(map(str, _unique(runs, lambda r: r.info.get("matcher"))))],
        ["runs", str(len(runs))],
        ["lcdbench", ", ".join(sorted({str(v.get("lcdbench")) for v in versions}))],
        ["commit", ", ".join(str(c) for c in commits)],
        ["machine", "; ".join(machines)],
        ["created (UTC)", f"{created[0]} to {created[-1]}" if created else "?"],
    ]
    out += [grid.md_table(["", ""], rows), ""]
    if _commands(runs, report_command):
        out += ["The commands that produced these runs: [below the appendix](#commands).", ""]
    warnings = []
    if len(datasets) > 1:
        warnings.append(f"results mix datasets: {', '.join(datasets)}; each has a part of its own below and runs of "
                        "different datasets are never averaged together")
    if len(machines) > 1:
        warnings.append(f"results mix machines: {'; '.join(machines)} (timings are not comparable)")
    mixed = library_versions_mixed(versions)
    if mixed:  # a library only some runs use (map-closures: MapClosures' runs) is no mix
        warnings.append("results mix library versions: " + "; ".join(
            f"{lib} {', '.join(vs)}" for lib, vs in mixed.items()))
    if len(commits) > 1:
        warnings.append(f"results mix lcdbench commits: {', '.join(map(str, commits))}")
    for w in warnings:
        out += [f"> **Warning:** {w}.", ""]
    return out


def library_versions_mixed(versions: list[dict[str, Any]]) -> dict[str, list[str]]:
    """The libraries recorded at more than one version across the runs' `versions`, each with
    its versions in order."""
    seen: dict[str, list[str]] = {}
    for d in versions:
        for lib, v in d.items():
            seen.setdefault(lib, [])
            if str(v) not in seen[lib]:
                seen[lib].append(str(v))
    return {lib: sorted(vs) for lib, vs in sorted(seen.items()) if len(vs) > 1}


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
    seq_agg: Any = None
    sub: str = ""


@dataclass
class Page:
    """One page of the report: its file stem (under `tables/`), title, lines and the tables
    rendered into them (reporting.pages)."""

    stem: str
    title: str
    summary: str
    lines: list[str]
    tables: list = field(default_factory=list)


#: Appendix pages in link order: stem, title, what it holds.
APPENDIX = (
    ("paper", "Paper grid", "every metric of the paper's protocols and any other viewpoint protocol, the rotation "
     "search and map frames beside the plain rows, the paper's Table I"),
    ("revisit", "Revisits", "every row under every revisit protocol, in both conventions and the field's metrics"),
    ("per_sequence", "Per sequence", "strict recall at 100% precision and maximum F1 of every row per sequence"),
    ("ceiling", "Protocol ceiling", "the upper bound from true poses per protocol, and through SeqSLAM"),
    ("timings", "Timings", "every stage per network and setting (Table III), matching time, the cost of each K"),
    ("seeds", "Seeds per cell", "the number of noise seeds behind every cell"),
    ("figures", "Figures", "every figure: PR curves in both conventions, heatmaps, Recall@N, trajectories, sweeps"),
)


def _seeds_note(agg) -> str:
    counts = sorted({int(n) for n in agg["n_seeds"]}) if len(agg) else [0]
    return (f"mean ± std over {counts[0]} noise seeds per cell" if len(counts) == 1 and counts[0] > 1
            else "one noise seed per cell" if counts == [1]
            else f"mean ± std over the noise seeds of each cell (n = {', '.join(map(str, counts))}; "
                 "the page 'Seeds per cell' gives each cell's n; protocols without noise have one)")


def _ours(part: Part) -> str:
    return "ours (SIMULATED)" if dataset_kind(part.runs) == "SIMULATED" else "ours"


def appendix_pages(part: Part, families: dict[str, ProtocolFamily], prefix: str = "",
                   figure_prefix: str = "../") -> list[Page]:
    """The appendix pages of one dataset's Part (module docstring of reporting.pages), file stems
    prefixed by `prefix`; figure paths are relative to the report and get `figure_prefix`."""
    from .pages import collecting

    agg, protocols, long = part.agg, part.protocols, part.long
    lay = sections.layout(agg, protocols, families)
    seeds_note = _seeds_note(agg)
    ours = _ours(part)
    main_rows = lay.plain + ([ORACLE_LABEL] if (agg["descriptor"] == ORACLE_LABEL).any() else [])
    where = f" — dataset `{part.dataset}` ({dataset_kind(part.runs)})"

    def section(title: str, metric: str, scale: float, digits: int, note: str, rows: list[str] = main_rows,
                protos: list[str] = lay.main_protos) -> list[str]:
        if f"{metric}_mean" not in agg or not agg[f"{metric}_mean"].notna().any():
            return []
        rows = [r for r in rows if sections.has_cells(agg, r, protos)]
        if not rows or not protos:
            return []
        h, body = grid.pivot(agg, metric, scale, digits, rows=rows, protos=protos)
        return [f"## {title}", "", f"{note} — {ours}, {seeds_note}.", "", grid.md_table(h, body), ""]

    def page(stem: str, title: str, summary: str, build) -> Page | None:
        with collecting() as tables:
            lines = build()
        if not lines:
            return None
        return Page(prefix + stem, title, summary, [f"# {title}{where}", "", *lines], tables)

    def paper_page() -> list[str]:
        out = section("Recall at 100% precision, paper convention (Table I)", "recall_paper", 100, 1,
                      "Percent; a false negative is a correct match rejected by the threshold")
        paper = _paper_table(paper_reference.RECALL_AT_100P, lay.plain, 100, 1)
        if paper and lay.main_protos:
            out += ["### The paper's Table I", "", f"For comparison ({paper_reference.SOURCE}), percent:", "", paper, ""]
        out += section("Recall at 100% precision, strict convention", "recall_strict", 100, 1,
                       "Percent; a false negative is any query with a true match not accepted correctly")
        out += section("ROC AUC (the paper's Fig. 7 as a table)", "roc_auc", 1, 3, "Area under the ROC curve")
        out += section("Maximum F1", "max_f1", 1, 3, "Best F1 over thresholds, paper convention")
        out += section("Maximum F1, strict convention", "max_f1_strict", 1, 3,
                       "Best F1 over thresholds, strict convention (KITTI loop closure: a query with a true match "
                       "not accepted correctly is a false negative)")
        out += section("Average precision", "average_precision", 1, 3,
                       "scikit-learn average precision, paper convention")
        out += section("Average precision, strict convention", "average_precision_strict", 1, 3,
                       "Average precision, strict convention")
        out += section("Extended precision, strict convention", "extended_precision_strict", 1, 3,
                       "EP (Ferrarini et al. 2020): the mean of the precision at minimum recall and the recall at "
                       "100% precision, strict convention")
        out += section("Recall@1", "recall_at_1", 100, 1,
                       "Percent of the queries with a true match whose best reference lies within d_thresh")
        return out + sections.variant_sections(agg, lay, ours, seeds_note)

    def per_sequence_page() -> list[str]:
        sa = part.seq_agg
        if sa is None or not len(sa):
            return []
        out = ["Each run's metrics per sequence (`per_sequence` of its result), mean ± std over the noise seeds; "
               f"one table per protocol and metric, a row per report row, a column per sequence — {ours}.", ""]
        for p in order_protocols(list(sa["protocol"])):
            sub = sa[sa["protocol"] == p]
            seqs = sorted(dict.fromkeys(sub["sequence"]))
            rows_ = [lb for lb in lay.labels + [ORACLE_LABEL] if (sub["descriptor"] == lb).any()]
            out += [f"## `{p}`", ""]
            for metric, title, scale, digits in (("recall_strict", "Recall at 100% precision, strict, percent", 100, 1),
                                                 ("max_f1_strict", "Maximum F1, strict", 1, 3),
                                                 ("max_f1", "Maximum F1, paper convention", 1, 3)):
                if not sub[f"{metric}_mean"].notna().any():
                    continue
                view = sub.assign(protocol=sub["sequence"])
                h, body = grid.pivot(view, metric, scale, digits, rows=rows_, protos=seqs,
                                     headers=[f"seq {x}" for x in seqs])
                out += [f"### `{p}`: {title}", "", grid.md_table(h, body), ""]
        return out

    def revisit_page() -> list[str]:
        return sections.revisit_section(agg, lay, protocols, ours, seeds_note)

    def ceiling_page() -> list[str]:
        return sections.ceiling_section(agg, protocols, ours, part.seq_caps)

    def timings_page() -> list[str]:
        out = timing_section(part.runs, ours)
        paper = _paper_table(paper_reference.INFERENCE_MS, lay.plain, 1, 1)
        if paper:
            out += ["### The paper's Table III", "", f"For comparison ({paper_reference.SOURCE}), ms per frame:", "",
                    paper, ""]
        out += section("Matching time, ms per run", "matching_ms_total", 1, 0,
                       "Distance matrix plus matcher, all sequences of a run, on the CPUs of the timing table",
                       lay.plain, lay.main_protos + lay.revisit_protos)
        if long is not None:
            out += sections.cost_section(long, lay)
        return out

    def seeds_page() -> list[str]:
        h, rows = grid.pivot(agg.assign(n_mean=agg["n_seeds"], n_std=float("nan")), "n", 1, 0, rows=lay.labels)
        return ["## Seeds per cell", "", "Number of noise seeds averaged in each cell.", "", grid.md_table(h, rows), ""]

    def figures_page() -> list[str]:
        return _figure_lines([(c, figure_prefix + f) for c, f in part.figures])

    builders = {"paper": paper_page, "revisit": revisit_page, "per_sequence": per_sequence_page,
                "ceiling": ceiling_page, "timings": timings_page, "seeds": seeds_page, "figures": figures_page}
    pages = []
    for stem, title, summary in APPENDIX:
        if stem == "figures":
            for s in lay.sweeps:
                one = sections.Layout(lay.labels, lay.plain, lay.main_protos, lay.revisit_protos, [s])
                figs = {k: (c, figure_prefix + f) for k, (c, f) in part.sweep_figs.items()}
                pg = page(s.family.name, f"Sweep `{s.family.name}`",
                          f"robustness curves and tables of `{s.family.name}` ({s.fixed_text()})",
                          lambda one=one, figs=figs: sections.robustness_section(agg, one, figs, ours, seeds_note))
                if pg:
                    pages.append(pg)
        pg = page(stem, title, summary, builders[stem])
        if pg:
            pages.append(pg)
    return pages


def front_part(part: Part, families: dict[str, ProtocolFamily]) -> list[str]:
    """Page one's tables of one dataset (reporting.front) and the protocols' caps."""
    from . import front

    lay = sections.layout(part.agg, part.protocols, families)
    ours = _ours(part)
    return (front.table1_side_by_side(part.agg, lay.plain, lay.main_protos, ours)
            + front.table3_side_by_side(part.runs, ours)
            + front.revisit_summary(part.agg, lay.plain, lay.revisit_protos, ours, part.protocols, part.runs)
            + sections.ceiling_section(part.agg, part.protocols, ours, part.seq_caps, summary=True))


#: Page one's figures (by file-name prefix), in this order; every figure is on the figures page.
FRONT_FIGURES = ("heatmap_", "trajectory_", "robustness_")


def render(runs: list[Result], parts: list[Part], figures: list[tuple[str, str]] | None = None,
           notes: str | None = None, report_command: str | None = None,
           families: dict[str, ProtocolFamily] | None = None) -> tuple[list[str], list, list[Page]]:
    """Page one (the header over every run, the author's `notes` as the discussion, per dataset
    Table I and Table III side by side and the revisit summary, the appendix links and the main
    figures) as (lines, tables), and the appendix pages of every dataset (under `tables/`).
    `figures` (caption, relative path) belong to no one dataset and go on page one."""
    from .pages import collecting

    families = families or {}
    pages: list[Page] = []
    out = header(runs, report_command)
    with collecting() as tables:
        if notes:
            out += ["## Discussion", "", notes.strip(), ""]
        out += ["Rows are a descriptor under one matcher (`seqslam` with this version's defaults, `nearest` = "
                "single-frame nearest neighbour, ...); `(untrained)` rows are the same networks at their seeded "
                "random initialisation. Runs are averaged only over noise seeds, never across matchers, parameters "
                "or datasets.", ""]
        for part in parts:
            body = front_part(part, families)
            if len(parts) > 1:
                out += [f"## Dataset `{part.dataset}` ({dataset_kind(part.runs)})", ""]
                body = [f"#{line}" if line.startswith("#") else line for line in body]
            out += body
    out += ["## Appendix", ""]
    for part in parts:
        mine = appendix_pages(part, families, f"{part.sub}-" if part.sub else "")
        pages += mine
        if len(parts) > 1:
            out += [f"Dataset `{part.dataset}`:", ""]
        out += [f"- [{pg.title}](tables/{pg.stem}.md): {pg.summary}" for pg in mine] + [""]
    out += commands_section(runs, report_command)
    front_figs = [f for prefix in FRONT_FIGURES for p in parts for f in p.figures + [*p.sweep_figs.values()]
                  if f[1].rsplit("/", 1)[-1].startswith(prefix)]
    out += _figure_lines(front_figs + list(figures or []))
    return out, tables, pages


def _figure_lines(figures: list[tuple[str, str]]) -> list[str]:
    out = ["## Figures", ""] if figures else []
    for caption, path in figures:
        out += [f"![{caption}]({path})", "", f"*{caption}*", ""]
    return out
