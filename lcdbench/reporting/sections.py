"""The report's sections beyond the paper grid: rotation search and map frames beside the plain
rows, the revisit grid, the robustness sweeps, the protocol ceiling and the cost of each K.

`layout()` decides which rows and protocols go where: the paper grid (markdown.render) holds the
plain rows (K = 1, heading-aligned maps) and the upper bound under every viewpoint protocol that
is a paper protocol or not part of a drawn sweep; the variants (K > 1, other map frames) sit
beside their plain row in sections of their own; revisit protocols and sweep members have
sections of their own with every row. Every run is in at least one table.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..protocol import PAPER_PROTOCOLS, Protocol, ProtocolFamily
from .collect import ORACLE_LABEL
from .grid import cell, label_parts, md_table, order_protocols, order_rows, pivot
from .sweeps import Sweep, drawn_sweeps

#: Protocols whose single-frame upper bound is below this fraction have their cap stated.
CAP_SHOWN = 0.995
#: The metric tables of the variant, revisit and sweep sections: column, title, scale, digits.
COMPACT_METRICS = (
    ("recall_paper", "Recall at 100% precision, paper convention, percent", 100, 1),
    ("recall_strict", "Recall at 100% precision, strict convention, percent", 100, 1),
    ("roc_auc", "ROC AUC", 1, 3),
    ("average_precision", "Average precision", 1, 3),
)
#: The metrics of the field beside them in the revisit grid (n/a where runs do not record them).
FIELD_METRICS = (
    ("max_f1_strict", "Maximum F1, strict convention", 1, 3),
    ("average_precision_strict", "Average precision, strict convention", 1, 3),
    ("extended_precision_strict", "Extended precision, strict convention", 1, 3),
    ("recall_at_1", "Recall@1, percent", 100, 1),
    ("recall_at_5", "Recall@5, percent", 100, 1),
)


@dataclass
class Layout:
    """Where each row and protocol of a report goes (module docstring)."""

    labels: list[str]
    plain: list[str]
    main_protos: list[str]
    revisit_protos: list[str]
    sweeps: list[Sweep]
    k_groups: list[list[str]] = field(default_factory=list)
    frame_groups: list[list[str]] = field(default_factory=list)


def _groups(labels: list[str], vary: str, k_first: bool) -> list[list[str]]:
    """Labels that differ only in `vary` ('k' or 'frame'), for groups with a non-default value."""
    by: dict[tuple, list[str]] = {}
    for lb in labels:
        p = label_parts(lb)
        key = (p["base"], p["untrained"], p["rest"], p["matcher"], p["frame"] if vary == "k" else p["k"])
        by.setdefault(key, []).append(lb)
    default = 1 if vary == "k" else ""
    groups = [order_rows(g, k_first) for g in by.values() if any(label_parts(x)[vary] != default for x in g)]
    return sorted(groups, key=lambda g: order_rows(labels, k_first).index(g[0]))


def layout(agg, protocols: dict[str, Protocol], families: dict[str, ProtocolFamily]) -> Layout:
    """The Layout of the aggregated table `agg`; `protocols` maps each protocol name to the
    protocol the runs used (its mode), `families` are the known protocol families."""
    labels = [lb for lb in order_rows(list(agg["descriptor"])) if lb != ORACLE_LABEL]
    protos = order_protocols(list(agg["protocol"]))
    revisit = [p for p in protos if p in protocols and protocols[p].mode == "revisit"]
    sweeps = drawn_sweeps(protos, families)
    swept = {m for s in sweeps for m in s.amplitudes} - set(PAPER_PROTOCOLS)
    main = [p for p in protos if p not in revisit and p not in swept]
    plain = [lb for lb in labels if label_parts(lb)["k"] == 1 and not label_parts(lb)["frame"]]
    return Layout(labels, plain, main, revisit, sweeps, _groups(labels, "k", False), _groups(labels, "frame", True))


def has_cells(agg, label: str, protos: list[str]) -> bool:
    """Whether row `label` has a run under any of `protos`."""
    return bool(((agg["descriptor"] == label) & agg["protocol"].isin(protos)).any())


def metric_tables(agg, rows: list[str], protos: list[str], ours: str, seeds_note: str,
                  headers: list[str] | None = None, level: str = "###",
                  metrics: tuple = COMPACT_METRICS) -> list[str]:
    """The `metrics` tables (COMPACT_METRICS) of `rows` x `protos` (rows without a run there
    left out)."""
    rows = [r for r in rows if has_cells(agg, r, protos)]
    if not rows or not protos:
        return []
    out = []
    for metric, title, scale, digits in metrics:
        if f"{metric}_mean" not in agg:
            continue
        h, body = pivot(agg, metric, scale, digits, rows=rows, protos=protos, headers=headers)
        out += [f"{level} {title}", "", f"{ours}, {seeds_note}.", "", md_table(h, body), ""]
    return out


def variant_sections(agg, lay: Layout, ours: str, seeds_note: str) -> list[str]:
    """The paper grid with rotation search beside the plain rows, and both map frames."""
    out: list[str] = []
    protos = lay.main_protos
    if lay.k_groups:
        rows = [lb for g in lay.k_groups for lb in g]
        out += ["## Paper grid with rotation search", "",
                "Each row with `K=k` matched every query at k headings (the perturbed one + 2πj/k) and kept the "
                "least distance; it sits beside the same descriptor and matcher without the search. Descriptors "
                "that are rotation invariant by construction skip the search (the result records the effective K).",
                "", *metric_tables(agg, rows, protos, ours, seeds_note)]
    if lay.frame_groups:
        rows = [lb for g in lay.frame_groups for lb in g]
        out += ["## Map frames", "",
                "Rows without a frame cut heading-aligned maps (x forward); `(world)` rows cut maps whose axes "
                "are the world's, centred on the viewpoint (north-up), so heading noise does not rotate them.",
                "", *metric_tables(agg, rows, protos, ours, seeds_note)]
    return out


def revisit_section(agg, lay: Layout, protocols: dict[str, Protocol], ours: str, seeds_note: str) -> list[str]:
    """Every row under the revisit protocols, the upper bound last."""
    if not lay.revisit_protos:
        return []
    desc = "; ".join(f"`{p}`: " + (f"queries seen from viewpoints perturbed by up to {protocols[p].translation_m:g} m "
                                   f"and {protocols[p].heading_rad:g} rad" if protocols[p].is_noisy else "as recorded")
                     for p in lay.revisit_protos)
    rows = lay.labels + [ORACLE_LABEL]
    return ["## Revisit grid", "",
            "Queries are matched to earlier frames outside the exclusion window; a query has a true loop when an "
            f"earlier frame lies within d_thresh of it ({desc}).", "",
            *metric_tables(agg, rows, lay.revisit_protos, ours, seeds_note,
                           metrics=COMPACT_METRICS + FIELD_METRICS)]


def robustness_section(agg, lay: Layout, sweep_figs: dict[str, tuple[str, str]], ours: str,
                       seeds_note: str) -> list[str]:
    """Per drawn sweep: its figure and tables with the amplitudes as columns."""
    if not lay.sweeps:
        return []
    out = ["## Robustness to viewpoint noise", "",
           "Each sweep varies one noise amplitude and holds the other fixed; every descriptor, map frame, K and "
           "matcher is one line. The tables give the numbers behind the curves.", ""]
    for s in lay.sweeps:
        protos = sorted(s.amplitudes, key=s.amplitudes.get)
        headers = [f"{s.amplitudes[p]:g} {s.family.unit}" for p in protos]
        out += [f"### `{s.family.name}`: {s.fixed_text()}", "", f"{s.family.description}; protocols "
                + ", ".join(f"`{p}`" for p in protos) + ".", ""]
        if s.family.name in sweep_figs:
            caption, path = sweep_figs[s.family.name]
            out += [f"![{caption}]({path})", "", f"*{caption}*", ""]
        out += metric_tables(agg, lay.labels + [ORACLE_LABEL], protos, ours, seeds_note, headers, level="####")
    return out


def ceiling_section(agg, protocols: dict[str, Protocol], ours: str,
                    seq_caps: dict[str, list[float]] | None = None, summary: bool = False) -> list[str]:
    """The upper bound per protocol: its fraction of correct picks, the cap on the strict recall
    of a single-frame matcher, beside the best row's strict recall at 100% precision and, where
    the cap is below 100%, the same geometric distances through SeqSLAM (`seq_caps`, per seed);
    with `summary`, only the caps in a paragraph (page one)."""
    ora = agg[agg["descriptor"] == ORACLE_LABEL]
    if ora.empty:
        return []
    seq_caps = seq_caps or {}
    rows, capped, through = [], [], []
    for p in order_protocols(list(ora["protocol"])):
        r = next(ora[ora["protocol"] == p].itertuples())
        proto = protocols.get(p)
        fields = [proto.mode, f"{proto.translation_m:g}", f"{proto.heading_rad:g}", f"{proto.d_thresh_m:g}"] \
            if proto else ["?"] * 4
        others = agg[(agg["protocol"] == p) & (agg["descriptor"] != ORACLE_LABEL)].dropna(subset=["recall_strict_mean"])
        others = others.set_index("descriptor").loc[order_rows(list(others["descriptor"]))].reset_index()
        best = others.loc[others["recall_strict_mean"].idxmax()] if len(others) else None  # ties: table order
        best_text = "—" if best is None else (f"{cell(best.recall_strict_mean, best.recall_strict_std, best.n_seeds, 100, 1)}"
                                               f" ({best.descriptor})")
        seq = seq_caps.get(p)
        seq_text = "—" if not seq else cell(float(np.mean(seq)), float(np.std(seq, ddof=1)) if len(seq) > 1
                                             else float("nan"), len(seq), 100, 1)
        rows.append([p, *fields, cell(r.top1_correct_mean, r.top1_correct_std, r.n_seeds, 100, 1), seq_text,
                     best_text, str(r.n_seeds)])
        if np.isfinite(r.top1_correct_mean) and r.top1_correct_mean < CAP_SHOWN:
            capped.append(f"`{p}` {100 * r.top1_correct_mean:.1f}%")
            if seq:
                through.append(f"`{p}` {100 * float(np.mean(seq)):.1f}%")
    cap = ("The strict recall of a single-frame matcher is capped by the protocol, not the descriptor, under "
           + ", ".join(capped) + "." if capped else "No protocol here caps the strict recall below 99.5%.")
    if through:
        cap += (" A sequence matcher is not capped alike: the same geometric distances (query viewpoint to true "
                "reference position) through `seqslam` at its defaults pick a correct reference for "
                + ", ".join(through) + " of the queries, because the noise is drawn independently per frame.")
    if summary:
        return ["## Protocol ceiling (upper bound)", "",
                f"The **{ORACLE_LABEL}** row is not a method: it picks, frame by frame, the reference nearest "
                "the viewpoint each query map was cut at (true poses), so its strict recall at 100% precision is the "
                "most a single-frame matcher can reach under the protocol. " + cap + " Every protocol, the "
                "definition and the best row beside it: appendix, protocol ceiling.", ""]
    return ["## Protocol ceiling (upper bound)", "",
            f"The **{ORACLE_LABEL}** row in every table is not a method: for each query it picks the candidate "
            "reference whose true position is nearest the viewpoint the query map was cut at, what a descriptor "
            "recognising the place of the view perfectly would pick frame by frame, and scores it with a perfect "
            "confidence (minus the pick's true error; `lcdbench.matchers.oracle`, recomputed from each run's "
            "saved viewpoints). Under translation noise that reference is often farther than d_thresh from the "
            "query's true position, so even the oracle is counted wrong: its fraction of correct picks, which is "
            "its strict recall at 100% precision, is the most a single-frame matcher of the view can reach under "
            "the protocol (a descriptor that recognises the query's own scan rather than the place of the view, "
            "as a raw-scan descriptor exactly invariant to rigid motion does, is not bound by it). " + cap, "",
            f"{ours}, mean ± std over the noise seeds:", "",
            md_table(["protocol", "mode", "T (m)", "R (rad)", "d_thresh (m)", "cap: oracle correct, %",
                      "oracle distances through seqslam: correct, %", "best row: strict recall at 100% precision, %",
                      "seeds"], rows), ""]


def cost_section(df, lay: Layout, level: str = "##") -> list[str]:
    """Per-frame cost of each K from the runs' timings, beside K = 1 (mean over every run of the
    row, all protocols and seeds, of the figures measured in the run; `cached` where every run
    of the row took the stage from a cache), under a heading of `level`."""
    if not lay.k_groups:
        return []

    def mean(sub, col: str) -> float:
        return float(np.nanmean(sub[col])) if col in sub and sub[col].notna().any() else np.nan

    def cached(sub, stage: str) -> bool:
        return "stages_cached" in sub and all(stage in str(s).split(",") for s in sub["stages_cached"])

    rows = []
    for g in lay.k_groups:
        base = None
        for lb in g:
            sub = df[df["descriptor"] == lb]
            if sub.empty:
                continue
            mapping, cut, match = (mean(sub, c) for c in ("mapping_ms_per_frame", "cut_ms_per_frame",
                                                           "matching_ms_per_frame"))
            describe = mean(sub, "query_describe_ms_per_frame")
            if not np.isfinite(describe):  # runs from before the rotation search: per map described
                describe = mean(sub, "descriptor_ms_per_frame")
            stages = {"mapping": mapping, "cut": cut, "describe": describe}
            texts = {s: f"{v:.2f}" if np.isfinite(v) else "cached" if cached(sub, s) else "n/a"
                     for s, v in stages.items()}
            if any(texts[s] == "cached" for s in ("mapping", "describe")):
                total_text, ratio = "n/a (cached stages)", "—"
            else:
                total = float(np.nansum([mapping, describe, match]))
                base = total if label_parts(lb)["k"] == 1 else base
                total_text, ratio = f"{total:.2f}", f"{total / base:.2f}×" if base else "—"
            rows.append([lb, str(label_parts(lb)["k"]), texts["mapping"], texts["cut"], texts["describe"],
                         f"{match:.2f}" if np.isfinite(match) else "n/a", total_text, ratio, str(len(sub))])
    return [f"{level} Cost of rotation search", "",
            "Milliseconds per query frame on the machine above, mean over every run of the row (all protocols and "
            "seeds), from the runs' timings: `mapping` = local map update plus cutting every viewpoint set, as "
            "recorded by the pass that built the maps (a bench pass cuts the sets of every protocol at once), of "
            "which `cuts` = the time spent cutting the viewpoint sets (all K headings) from the local map; `describing "
            "queries` = features of the query maps at all K headings; `matching` = distances (the minimum over "
            "K) plus matcher.", "",
            md_table(["descriptor · matcher", "K", "mapping", "cuts", "describing queries", "matching", "total",
                      "vs K = 1", "runs"], rows), ""]
