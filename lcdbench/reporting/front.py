"""Page one's tables: the paper's Table I and Table III side by side with ours, and the revisit
summary of every descriptor and peer. Every cell is the mean over the seeds of the runs it
names (row label and protocol); the appendix pages hold the spread and the seed counts."""

from __future__ import annotations

import math
import statistics

from .. import paper_reference
from ..protocol import PAPER_PROTOCOLS
from ..result import Result
from .collect import ORACLE_LABEL, OWN_MATCHING, descriptor_label
from .grid import cell, label_parts, md_table

#: The matchers of Table I side by side: the paper's (like for like) and single-frame nearest.
TABLE1_MATCHERS = ("seqslam", "nearest")
#: Marks Table I's figure of a descriptor that is its own matcher (a whole system: MapClosures).
OWN_MARK = "¶"
OWN_NOTE = (f"{OWN_MARK} A whole loop-closure system with its own matching (MapClosures: ORB features of density maps "
            "and RANSAC), not a feature vector with a distance: it runs under neither `seqslam` nor `nearest`, so its "
            "one figure stands in the `seqslam` place and the `nearest` place is `n/a`.")
#: The revisit summary's columns: aggregated column, title, scale, digits.
REVISIT_COLUMNS = (
    ("recall_strict", "R@100P strict, %", 100, 1),
    ("max_f1_strict", "max F1 strict", 1, 3),
    ("recall_at_1", "Recall@1, %", 100, 1),
    ("extended_precision_strict", "EP strict", 1, 3),
)


def _mean(agg_idx: dict, row: str, proto: str, col: str, scale: float, digits: int) -> str:
    r = agg_idx.get((row, proto))
    if r is None:
        return "—"
    v = getattr(r, f"{col}_mean", math.nan)
    return "n/a" if v is None or not math.isfinite(v) else f"{scale * v:.{digits}f}"


def plain_bases(labels: list[str]) -> list[str]:
    """Base descriptors with a plain row (trained, K = 1, heading frame, no parameters) under
    the paper's matcher or nearest, in table order."""
    out = []
    for lb in labels:
        p = label_parts(lb)
        if ((p["matcher"] in TABLE1_MATCHERS or p["matcher"] == OWN_MATCHING) and not p["untrained"]
                and p["k"] == 1 and not p["frame"] and p["rest"] == p["base"]):
            out.append(p["base"])
    return list(dict.fromkeys(out))


def table1_side_by_side(agg, labels: list[str], main_protos: list[str], ours: str) -> list[str]:
    """Table I: per descriptor and paper protocol, the paper's recall at 100% precision beside
    ours under `seqslam` (the paper's matcher) and under `nearest` (paper convention, percent)."""
    protos = [p for p in PAPER_PROTOCOLS if p in main_protos]
    bases = plain_bases(labels)
    if not protos or not bases:
        return []
    idx = {(r.descriptor, r.protocol): r for r in agg.itertuples()}
    rows = []
    own = set()
    for b in bases:
        paper = paper_reference.RECALL_AT_100P.get(b, {})
        row = [b]
        for p in protos:
            ref = f"{100 * paper[p]:.1f}" if p in paper else "—"
            ours_ = [_mean(idx, f"{b} · {m}", p, "recall_paper", 100, 1) for m in TABLE1_MATCHERS]
            if p in paper and ours_[0] not in ("—", "n/a"):  # like for like: the paper's matcher, in bold
                ours_[0] = f"**{ours_[0]}**"
            if (f"{b} · {OWN_MATCHING}", p) in idx:
                own.add(b)
                ours_ = [f"{_mean(idx, f'{b} · {OWN_MATCHING}', p, 'recall_paper', 100, 1)} {OWN_MARK}",
                         f"n/a {OWN_MARK}"]
            row.append(" / ".join([ref, *ours_]))
        rows.append(row)
    return ["## Table I side by side", "",
            "Recall at 100% precision, paper convention, percent. Each cell: **the paper's value / ours under "
            "`seqslam` / ours under `nearest`**. The paper ran SeqSLAM for every method, so the middle figure is "
            "the like-for-like comparison, in bold where the paper has a value. Paper: "
            f"{paper_reference.SOURCE}; {ours}: the mean over the noise seeds (± std and seed counts: appendix, "
            "paper grid); `—` not run (or not in the paper).", "",
            md_table(["descriptor", *(f"{p}: paper / seqslam / nearest" for p in protos)], rows), ""] + (
        [OWN_NOTE, ""] if own else [])


def table3_side_by_side(runs: list[Result], ours: str) -> list[str]:
    """Table III: one describe time per network and setting (hardware, batch, threads; the
    median over every protocol and seed of its plain runs) beside the paper's (the median of
    its six per-protocol figures)."""
    from .timings import FILL_MARK, FILL_NOTE, MEMORY_TITLE, timing_rows

    plain = [r for r in runs if not r.info.get("upper_bound") and descriptor_label(r.info) == r.info["descriptor"]]
    if not plain:
        return []
    rows = []
    for row in timing_rows(plain):
        net, cpu, batch, threads, n = row[:5]
        describe = row[5 + 3]
        ref = paper_reference.INFERENCE_MS.get(net)
        paper = (f"{statistics.median(ref.values()):.1f} ({min(ref.values()):.1f}–{max(ref.values()):.1f})"
                 if ref else "—")
        rows.append([net, cpu, batch, threads, n, describe, row[-1], paper])
    return ["## Table III side by side", "",
            "Feature inference, ms per frame: ours on the stated CPU, batch (frames per forward pass) and threads, "
            "the median (range) over every protocol and seed of the network's runs (the work per frame does not "
            f"depend on the protocol) — {ours}; the paper's on a Titan X GPU, batch and threads not stated, the "
            "median (range) of its six per-protocol figures; memory: one frame's feature row in the database (width x "
            "4 bytes). Every stage: appendix, timings.", "",
            md_table(["network", "ours: CPU", "batch", "threads", "runs", "ours: describe, ms",
                      f"ours: {MEMORY_TITLE}", "paper: Titan X, ms"], rows), ""] + (
        ["† ‡ and `not recorded`: old runs or partly cached stages, explained on the timings page.", ""]
        if any(m in c for row in rows for c in row for m in ("†", "‡", "not recorded")) else []) + (
        [FILL_NOTE, ""] if any(FILL_MARK in row[5] for row in rows) else [])


def loop_counts(runs: list[Result], proto: str) -> list[tuple[int, dict[str, int]]]:
    """The distinct (queries with a true loop in all sequences, per sequence) of the runs under
    `proto` that record them: one entry where every run scored the same frames."""
    seen: dict[str, tuple[int, dict[str, int]]] = {}
    for r in runs:
        if r.info.get("protocol") != proto or r.info.get("upper_bound") or "n_true" not in r.metrics:
            continue
        per = {s: int(m["n_true"]) for s, m in sorted(r.per_sequence.items()) if "n_true" in m}
        seen.setdefault(repr((int(r.metrics["n_true"]), per)), (int(r.metrics["n_true"]), per))
    return list(seen.values())


def revisit_definitions(revisit_protos: list[str], protocols: dict) -> list[str]:
    """The revisit protocols of page one's table: the main distance definition (`revisit`, else
    the first) and, beside it, the first overlap definition without viewpoint noise."""
    main = "revisit" if "revisit" in revisit_protos else revisit_protos[0]
    overlap = [p for p in revisit_protos if p != main and p in protocols and protocols[p].truth == "overlap"
               and not protocols[p].is_noisy]
    return [main, *overlap[:1]]


def _definition_text(proto: str, protocols: dict, runs: list[Result]) -> str:
    p = protocols.get(proto)
    rule = p.truth_rule.describe() if p is not None else "rule not recorded"
    kind = "overlap" if p is not None and p.truth == "overlap" else "distance"
    counts = loop_counts(runs, proto)
    if not counts:
        return f"`{proto}` ({kind}: {rule})"
    if len(counts) > 1:
        totals = sorted(t for t, _ in counts)
        return (f"`{proto}` ({kind}: {rule}): {totals[0]}–{totals[-1]} queries with a true loop (its runs scored "
                "different frames)")
    total, per = counts[0]
    return (f"`{proto}` ({kind}: {rule}): {total} queries with a true loop"
            + (f" ({', '.join(f'{s}: {n}' for s, n in per.items())})" if len(per) > 1 else ""))


def revisit_summary(agg, labels: list[str], revisit_protos: list[str], ours: str,
                    protocols: dict | None = None, runs: list[Result] | None = None) -> list[str]:
    """The revisit table: every plain row and the upper bound under the main revisit protocol
    (`revisit`, else the first) and, where the runs have one, beside it the same metrics under
    the overlap definition of a loop (`revisit_ov0.3`, OverlapNet's), each definition with its
    loop counts: strict R@100P, strict max F1, Recall@1, strict EP."""
    if not revisit_protos:
        return []
    protocols, runs = protocols or {}, runs or []
    defs = revisit_definitions(revisit_protos, protocols)
    idx = {(r.descriptor, r.protocol): r for r in agg.itertuples()}
    rows = []
    for lb in [*labels, ORACLE_LABEL]:
        found = [idx.get((lb, p)) for p in defs]
        if not any(found):
            continue
        cells = []
        for c, _, s, d in REVISIT_COLUMNS:
            cells.append(" / ".join("—" if r is None else
                                    cell(getattr(r, f"{c}_mean", math.nan), getattr(r, f"{c}_std", math.nan),
                                         r.n_seeds, s, d) for r in found))
        rows.append([f"**{lb}**" if lb == ORACLE_LABEL else lb, *cells])
    if not rows:
        return []
    both = len(defs) > 1
    which = (f" Each cell: **under `{defs[0]}` / under `{defs[1]}`**, the same runs' queries scored under the distance "
             "and the overlap definition of a loop (`—`: not run under one; the upper bound, derived from the saved "
             "positions, has none under the overlap rule, which needs the scans)." if both else "")
    return [f"## Revisits ({' / '.join(f'`{p}`' for p in defs)})", "",
            "Every descriptor and peer on its own loops (queries against earlier frames outside the exclusion "
            "window), strict convention (a query with a true loop that is not accepted correctly is a false "
            "negative): recall at 100% precision, maximum F1, Recall@1 and extended precision (the mean of the "
            f"precision at minimum recall and the recall at 100% precision) — {ours}, mean ± std over seeds; "
            "`n/a` where the runs do not record the metric." + which + " Ground truth: "
            + "; ".join(_definition_text(p, protocols, runs) for p in defs) + ". Every revisit protocol and the "
            "paper convention: appendix, revisits.", "",
            md_table(["descriptor · matcher", *(t for _, t, _, _ in REVISIT_COLUMNS)], rows), ""]
