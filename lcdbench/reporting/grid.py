"""Row and column order of the report's tables, and the descriptor x protocol table itself.

Rows are row labels (collect.row_label): `descriptor[ (untrained)][ (frame)][ K=k][ [params]] ·
matcher[ [params]]`, or ORACLE_LABEL, which always comes last.
"""

from __future__ import annotations

import math
import re

from ..protocol import PAPER_PROTOCOLS

#: Descriptors in the order of the paper's tables; others follow alphabetically.
DESCRIPTOR_ORDER = ("sad", "2d", "3d", "mix", "mix-async", "scancontext", "m2dp")
PROTOCOL_ORDER = (*PAPER_PROTOCOLS, "T0_R0", "revisit")
_K = re.compile(r" K=(\d+)")
_FRAME = re.compile(r" \((?!untrained\))([\w-]+)\)")


def protocol_sort_key(name: str) -> tuple:
    """Other T{t}_R{r} protocols by heading noise, then translation; everything else by name."""
    from ..protocol import parse_protocol_name

    p = parse_protocol_name(name)
    return (0, p.heading_rad, p.translation_m, name) if p is not None and p.mode == "viewpoint" else (1, 0, 0, name)


def label_parts(label: str) -> dict:
    """The parts of a row label: base descriptor, untrained, frame, K, the rest of the
    descriptor part (parameters) and the matcher."""
    desc, _, matcher = label.partition(" · ")
    k = _K.search(desc)
    f = _FRAME.search(desc)
    rest = _FRAME.sub("", _K.sub("", desc))
    return {"base": desc.split(" ")[0], "untrained": "(untrained)" in desc, "frame": f.group(1) if f else "",
            "k": int(k.group(1)) if k else 1, "rest": rest, "matcher": matcher}


def row_key(label: str, k_first: bool = False) -> tuple:
    """Sort key of a row: paper order of the descriptor, trained before untrained, the other
    parameters, then map frame and K (K before frame with `k_first`), then the matcher order;
    the upper bound last."""
    from .collect import MATCHER_ORDER, ORACLE_LABEL

    if label == ORACLE_LABEL:
        return (1,)
    p = label_parts(label)
    m = p["matcher"].split(" ")[0]
    di = DESCRIPTOR_ORDER.index(p["base"]) if p["base"] in DESCRIPTOR_ORDER else len(DESCRIPTOR_ORDER)
    mi = MATCHER_ORDER.index(m) if m in MATCHER_ORDER else len(MATCHER_ORDER)
    variant = (p["k"], p["frame"]) if k_first else (p["frame"], p["k"])
    return (0, di, p["base"], p["untrained"], p["rest"], mi, p["matcher"], *variant)


def order_rows(labels: list[str], k_first: bool = False) -> list[str]:
    """Row labels in table order (row_key)."""
    return sorted(dict.fromkeys(labels), key=lambda lb: row_key(lb, k_first))


def order_protocols(values: list[str]) -> list[str]:
    """Protocols: the paper's, T0_R0, revisit, then the others (protocol_sort_key)."""
    values = list(dict.fromkeys(values))
    first = [v for v in PROTOCOL_ORDER if v in values]
    return first + sorted((v for v in values if v not in PROTOCOL_ORDER), key=protocol_sort_key)


def cell(mean: float, std: float, n: int, scale: float, digits: int) -> str:
    """'mean ± std' (std only with more than one seed); 'n/a' for NaN."""
    if mean is None or (isinstance(mean, float) and math.isnan(mean)):
        return "n/a"
    s = f"{scale * mean:.{digits}f}"
    if n > 1 and not math.isnan(std):
        s += f" ± {scale * std:.{digits}f}"
    return s


def pivot(agg, metric: str, scale: float = 1.0, digits: int = 3, rows: list[str] | None = None,
          protos: list[str] | None = None, headers: list[str] | None = None) -> tuple[list[str], list[list[str]]]:
    """Row x protocol table of `metric` as 'mean ± std' strings ('—' where a cell has no run);
    `rows` / `protos` (already ordered) default to every row and protocol of `agg`; `headers`
    replaces the protocol names in the header."""
    from .collect import ORACLE_LABEL

    descs = rows if rows is not None else order_rows(list(agg["descriptor"]))
    protos = protos if protos is not None else order_protocols(list(agg["protocol"]))
    idx = {(r.descriptor, r.protocol): r for r in agg.itertuples()}
    out = []
    for d in descs:
        row = [f"**{d}**" if d == ORACLE_LABEL else d]
        for p in protos:
            r = idx.get((d, p))
            row.append("—" if r is None else cell(getattr(r, f"{metric}_mean"), getattr(r, f"{metric}_std"),
                                                  r.n_seeds, scale, digits))
        out.append(row)
    return ["descriptor · matcher", *(headers or protos)], out


def md_table(headers: list[str], rows: list[list[str]]) -> str:
    """A GitHub markdown table (registered with the page being built, reporting.pages, which
    writes it as CSV and LaTeX too)."""
    from tabulate import tabulate

    from .pages import register

    text = tabulate(rows, headers=headers, tablefmt="github", disable_numparse=True)
    return register(text, headers, rows)
