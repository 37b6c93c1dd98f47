"""The markdown report: header, the paper's tables side by side with ours, figure links."""

from __future__ import annotations

import math
from typing import Any

from .. import paper_reference
from ..protocol import PAPER_PROTOCOLS
from ..result import Result

#: Descriptors in the order of the paper's tables; others follow alphabetically.
DESCRIPTOR_ORDER = ("sad", "2d", "3d", "mix", "mix-async", "scancontext", "m2dp")
_PROTOCOL_ORDER = (*PAPER_PROTOCOLS, "T0_R0", "revisit")


def _sort_key(name: str) -> tuple:
    from ..protocol import parse_protocol_name

    p = parse_protocol_name(name)
    # other T{t}_R{r} protocols by heading noise, then translation; everything else by name
    return (0, p.heading_rad, p.translation_m, name) if p is not None and p.mode == "viewpoint" else (1, 0, 0, name)


def _row_key(label: str) -> tuple:
    """Rows `descriptor[ (untrained)][ [params]] · matcher[ [params]]`: paper order of the
    descriptor, trained before untrained, then the matcher order."""
    from .collect import MATCHER_ORDER

    desc, _, matcher = label.partition(" · ")
    base = desc.split(" ")[0]
    m = matcher.split(" ")[0]
    di = DESCRIPTOR_ORDER.index(base) if base in DESCRIPTOR_ORDER else len(DESCRIPTOR_ORDER)
    mi = MATCHER_ORDER.index(m) if m in MATCHER_ORDER else len(MATCHER_ORDER)
    return (di, base, "(untrained)" in desc, desc, mi, matcher)


def _order(values: list[str], preferred: tuple[str, ...]) -> list[str]:
    if preferred is DESCRIPTOR_ORDER:
        return sorted(values, key=_row_key)
    first = [v for v in preferred if v in values]
    return first + sorted((v for v in values if v not in preferred), key=_sort_key)


def _cell(mean: float, std: float, n: int, scale: float, digits: int) -> str:
    if mean is None or (isinstance(mean, float) and math.isnan(mean)):
        return "n/a"
    s = f"{scale * mean:.{digits}f}"
    if n > 1 and not math.isnan(std):
        s += f" ± {scale * std:.{digits}f}"
    return s


def pivot(agg, metric: str, scale: float = 1.0, digits: int = 3) -> tuple[list[str], list[list[str]]]:
    """Descriptor x protocol table of `metric` as 'mean ± std' strings."""
    descs = _order(list(dict.fromkeys(agg["descriptor"])), DESCRIPTOR_ORDER)
    protos = _order(list(dict.fromkeys(agg["protocol"])), _PROTOCOL_ORDER)
    idx = {(r.descriptor, r.protocol): r for r in agg.itertuples()}
    rows = []
    for d in descs:
        row = [d]
        for p in protos:
            r = idx.get((d, p))
            row.append("—" if r is None else _cell(getattr(r, f"{metric}_mean"), getattr(r, f"{metric}_std"),
                                                   r.n_seeds, scale, digits))
        rows.append(row)
    return ["descriptor · matcher", *protos], rows


def _md_table(headers: list[str], rows: list[list[str]]) -> str:
    from tabulate import tabulate

    return tabulate(rows, headers=headers, tablefmt="github", disable_numparse=True)


def _paper_table(table: dict[str, dict[str, float]], descs: list[str], scale: float, digits: int) -> str | None:
    descs = list(dict.fromkeys(d.split(" ")[0] for d in descs))
    rows = [[d, *(f"{scale * table[d][p]:.{digits}f}" for p in PAPER_PROTOCOLS)] for d in descs if d in table]
    return _md_table(["descriptor", *PAPER_PROTOCOLS], rows) if rows else None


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
    out += [_md_table(["", ""], rows), ""]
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
           report_command: str | None = None) -> str:
    """The whole markdown report; `figures` are (caption, relative path) pairs, `notes` the
    author's discussion placed after the header."""
    descs = _order(list(dict.fromkeys(agg["descriptor"])), DESCRIPTOR_ORDER)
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

    def section(title: str, metric: str, scale: float, digits: int, note: str) -> list[str]:
        h, rows = pivot(agg, metric, scale, digits)
        return [f"## {title}", "", f"{note} — {ours}, {seeds_note}.", "", _md_table(h, rows), ""]

    out += ["Rows are a descriptor under one matcher (`seqslam` with this version's defaults, `nearest` = "
            "single-frame nearest neighbour, ...); `(untrained)` rows are the same networks at their seeded random "
            "initialisation. Runs are averaged only over noise seeds, never across matchers or parameters.", ""]
    out += section("Recall at 100% precision, paper convention (Table I)", "recall_paper", 100, 1,
                   "Percent; a false negative is a correct match rejected by the threshold")
    paper = _paper_table(paper_reference.RECALL_AT_100P, descs, 100, 1)
    if paper:
        out += [f"The paper's Table I, for comparison ({paper_reference.SOURCE}), percent:", "", paper, ""]
    out += section("Recall at 100% precision, strict convention", "recall_strict", 100, 1,
                   "Percent; a false negative is any query with a true match not accepted correctly")
    out += section("ROC AUC (the paper's Fig. 7 as a table)", "roc_auc", 1, 3, "Area under the ROC curve")
    out += section("Maximum F1", "max_f1", 1, 3, "Best F1 over thresholds, paper convention")
    out += section("Average precision", "average_precision", 1, 3, "scikit-learn average precision, paper convention")
    out += section("Feature inference time, ms per frame (Table III)", "descriptor_ms_per_frame", 1, 2,
                   "Batched, wall clock, on the machine above")
    paper = _paper_table(paper_reference.INFERENCE_MS, descs, 1, 1)
    if paper:
        out += [f"The paper's Table III, for comparison ({paper_reference.SOURCE}), ms per frame:", "", paper, ""]
    out += section("Mapping time, ms per frame", "mapping_ms_per_frame", 1, 2,
                   "Local map update plus viewpoint extraction, scan simulation or reading excluded, as recorded by "
                   "the pass that built the maps (a bench builds every viewpoint set of a sequence in one pass)")
    out += section("Matching time, ms per run", "matching_ms_total", 1, 0,
                   "Distance matrix plus matcher, all sequences of a run")
    h, rows = pivot(agg.assign(n_mean=agg["n_seeds"], n_std=float("nan")), "n", 1, 0)
    out += ["## Seeds per cell", "", "Number of noise seeds averaged in each cell above.", "", _md_table(h, rows), ""]
    if figures:
        out += ["## Figures", ""]
        for caption, path in figures:
            out += [f"![{caption}]({path})", "", f"*{caption}*", ""]
    return "\n".join(out).rstrip() + "\n"
