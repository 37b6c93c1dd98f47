"""The markdown report: header, the paper grid with the paper's tables side by side with ours,
the sections of reporting.sections, timings, figure links."""

from __future__ import annotations

from typing import Any

from .. import paper_reference
from ..protocol import PAPER_PROTOCOLS, Protocol, ProtocolFamily
from ..result import Result
from . import grid, sections
from .collect import ORACLE_LABEL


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


def header(runs: list[Result], report_command: str | None = None) -> list[str]:
    """Title, SIMULATED notice, provenance table, commands and mixing warnings."""
    infos = [r.info for r in runs]
    simulated = any(i.get("simulated") for i in infos)
    datasets = _unique(runs, lambda r: r.info.get("dataset"))
    machines = _unique(runs, lambda r: _machine(r.info))
    versions = _unique(runs, lambda r: r.info.get("versions", {"lcdbench": r.info.get("lcdbench_version")}))
    commits = _unique(runs, lambda r: r.info.get("git_commit"))
    seqs = _unique(runs, lambda r: ", ".join(r.info.get("sequences", [])))
    frames = _unique(runs, lambda r: r.info.get("n_frames"))
    created = sorted(i.get("created_utc", "") for i in infos)
    out = ["# lcdbench report", ""]
    if simulated:
        out += ["> **SIMULATED DATA.** Every number below comes from lcdbench's embedded LiDAR simulator",
                "> (a procedural city scanned by a simulated HDL-64E), not from KITTI. The paper's numbers",
                "> are KITTI on a Titan X and are shown only for orientation.", ""]
    odometry = sorted({f"{i.get('dataset')} {s}" for i in infos for s, n in (i.get("dataset_notes") or {}).items()
                       if n.get("ground_truth")})
    if odometry:
        out += [f"> **POSES FROM ODOMETRY, NOT GROUND TRUTH** ({', '.join(odometry)}): LiDAR odometry drifts,",
                "> so which frames revisit a place (has_true_match, correct) is only as good as the odometry.", ""]
    rows = [
        ["dataset", ", ".join(f"{d} (SIMULATED)" if simulated and str(d).startswith("sim") else str(d) for d in datasets)],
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
        warnings.append(f"results mix datasets: {', '.join(map(str, datasets))}")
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


def render(runs: list[Result], agg, figures: list[tuple[str, str]], notes: str | None = None,
           report_command: str | None = None, protocols: dict[str, Protocol] | None = None,
           families: dict[str, ProtocolFamily] | None = None, sweep_figs: dict[str, tuple[str, str]] | None = None,
           long=None, seq_caps: dict[str, list[float]] | None = None) -> str:
    """The whole markdown report; `figures` are (caption, relative path) pairs, `notes` the
    author's discussion placed after the header. `runs` are the runs the report was made from
    (the upper-bound rows of `agg` are derived from them, reporting.ceiling); `protocols` maps
    protocol names to the runs' protocols, `families` gives the sweeps, `sweep_figs` their
    figures by family name, `long` the per-run table (for the cost of rotation search) and
    `seq_caps` the upper bound through SeqSLAM per protocol and seed (reporting.ceiling)."""
    protocols = protocols or {}
    lay = sections.layout(agg, protocols, families or {})
    descs = lay.plain
    counts = sorted({int(n) for n in agg["n_seeds"]}) if len(agg) else [0]
    seeds_note = (f"mean ± std over {counts[0]} noise seeds per cell" if len(counts) == 1 and counts[0] > 1
                  else "one noise seed per cell" if counts == [1]
                  else f"mean ± std over the noise seeds of each cell (n = {', '.join(map(str, counts))}; "
                       "the table 'Seeds per cell' gives each cell's n; protocols without noise have one)")
    out = header(runs, report_command)
    if notes:
        out += ["## Discussion", "", notes.strip(), ""]
    sim = any(r.info.get("simulated") for r in runs)
    ours = "ours (SIMULATED)" if sim else "ours"
    main_rows = lay.plain + ([ORACLE_LABEL] if (agg["descriptor"] == ORACLE_LABEL).any() else [])

    def section(title: str, metric: str, scale: float, digits: int, note: str, rows: list[str] = main_rows,
                protos: list[str] = lay.main_protos) -> list[str]:
        rows = [r for r in rows if sections.has_cells(agg, r, protos)]
        if not rows or not protos:
            return []
        h, body = grid.pivot(agg, metric, scale, digits, rows=rows, protos=protos)
        return [f"## {title}", "", f"{note} — {ours}, {seeds_note}.", "", grid.md_table(h, body), ""]

    out += ["Rows are a descriptor under one matcher (`seqslam` with this version's defaults, `nearest` = "
            "single-frame nearest neighbour, ...); `(untrained)` rows are the same networks at their seeded random "
            "initialisation. Runs are averaged only over noise seeds, never across matchers or parameters.", ""]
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
    out += sections.robustness_section(agg, lay, sweep_figs or {}, ours, seeds_note)
    if long is not None and lay.sweeps:
        out += sections.cost_section(long, lay, "###")
    out += sections.ceiling_section(agg, protocols, ours, seq_caps or {})
    timed = lay.main_protos + lay.revisit_protos
    out += section("Feature inference time, ms per frame (Table III)", "descriptor_ms_per_frame", 1, 2,
                   "Batched, wall clock, on the machine above", lay.plain, timed)
    paper = _paper_table(paper_reference.INFERENCE_MS, descs, 1, 1)
    if paper:
        out += [f"The paper's Table III, for comparison ({paper_reference.SOURCE}), ms per frame:", "", paper, ""]
    out += section("Mapping time, ms per frame", "mapping_ms_per_frame", 1, 2,
                   "Local map update plus viewpoint extraction, scan simulation or reading excluded, as recorded by "
                   "the pass that built the maps (a bench builds every viewpoint set of a sequence in one pass)",
                   lay.plain, timed)
    out += section("Matching time, ms per run", "matching_ms_total", 1, 0,
                   "Distance matrix plus matcher, all sequences of a run", lay.plain, timed)
    if long is not None and not lay.sweeps:
        out += sections.cost_section(long, lay)
    h, rows = grid.pivot(agg.assign(n_mean=agg["n_seeds"], n_std=float("nan")), "n", 1, 0, rows=lay.labels)
    out += ["## Seeds per cell", "", "Number of noise seeds averaged in each cell above.", "", grid.md_table(h, rows), ""]
    if figures:
        out += ["## Figures", ""]
        for caption, path in figures:
            out += [f"![{caption}]({path})", "", f"*{caption}*", ""]
    return "\n".join(out).rstrip() + "\n"
