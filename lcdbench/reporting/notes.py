"""Placeholders in the report's discussion (`lcdbench report --notes FILE`): numbers taken from
the results when the report is made, so the prose cannot drift from the tables. The syntax is
documented in docs/report.md:

    {{ METRIC | ROW | PROTOCOL [| option ...] }}     a metric's mean over seeds
    {{ count METRIC | ROW_A OP ROW_B | PROTOCOLS }}  "k of n": protocols where A OP B
    {{ seeds | ROW | PROTOCOL }}                     the cell's number of seeds
    {{ runs }}                                       the number of runs in the report

A placeholder that resolves to nothing (an unknown metric, row, protocol, family or sequence, a
cell without a value) is a DataError naming the file, the line and the placeholder.
"""

from __future__ import annotations

import math
import operator
import re

from ..errors import DataError

_PLACEHOLDER = re.compile(r"\{\{(.*?)\}\}", re.S)
_OPS = {">=": operator.ge, "<=": operator.le, ">": operator.gt, "<": operator.lt}


def metric_format(metric: str) -> tuple[float, int]:
    """Scale and digits a metric is written with: recalls and fractions in percent with one
    digit, per-frame times with two, everything else (AUC, F1, AP, EP) with three."""
    if metric.startswith("recall") or metric == "top1_correct":
        return 100.0, 1
    if "_ms_" in metric:
        return 1.0, 2
    return 1.0, 3


class Notes:
    """Resolves the placeholders of one notes file against a report's aggregated tables:
    `agg` (dataset, descriptor = row label, protocol), `seq_agg` (the same per sequence),
    `families` (name -> member protocols) and `n_runs`."""

    def __init__(self, agg, seq_agg, families: dict[str, list[str]], n_runs: int, name: str = "notes") -> None:
        self.agg, self.seq_agg, self.families, self.n_runs, self.name = agg, seq_agg, families, n_runs, name

    def resolve(self, text: str) -> str:
        """`text` with every placeholder replaced by its value."""
        def sub(m: re.Match) -> str:
            line = text.count("\n", 0, m.start()) + 1
            try:
                return self._one(m.group(1))
            except _Unresolved as e:
                raise DataError(f"{self.name}, line {line}: placeholder {m.group(0)!r} resolves to nothing: {e}") from None

        out = _PLACEHOLDER.sub(sub, text)
        if "{{" in out or "}}" in out:
            line = out.count("\n", 0, out.find("{{") if "{{" in out else out.find("}}")) + 1
            raise DataError(f"{self.name}, line {line}: an unclosed placeholder ('{{{{' without '}}}}' or the reverse)")
        return out

    def _one(self, body: str) -> str:
        fields = [f.strip() for f in body.split("|")]
        head = fields[0].split()
        if fields == ["runs"]:
            return str(self.n_runs)
        if not head:
            raise _Unresolved("empty placeholder")
        if head[0] == "count":
            if len(head) != 2 or len(fields) < 3:
                raise _Unresolved("expected {{ count METRIC | ROW_A > ROW_B | PROTOCOLS }}")
            return self._count(head[1], fields[1], fields[2], self._options(fields[3:]))
        if len(fields) < 3 or len(head) != 1:
            raise _Unresolved("expected {{ METRIC | ROW | PROTOCOL }}")
        opts = self._options(fields[3:])
        r = self._cell(fields[1], fields[2], opts)
        if head[0] == "seeds":
            return str(int(r["n_seeds"]))
        return self._value(r, head[0], opts)

    @staticmethod
    def _options(fields: list[str]) -> dict[str, str]:
        opts = {}
        for f in fields:
            k, eq, v = f.partition("=")
            if k.strip() not in ("seq", "dataset", "digits", "pm"):
                raise _Unresolved(f"unknown option {f!r} (known: seq=, dataset=, digits=, pm)")
            opts[k.strip()] = v.strip() if eq else "1"
        return opts

    def _table(self, opts: dict[str, str]):
        table = self.seq_agg if "seq" in opts else self.agg
        if table is None or not len(table):
            raise _Unresolved("no per-sequence metrics in these runs" if "seq" in opts else "no runs")
        if "seq" in opts:
            table = table[table["sequence"] == opts["seq"]]
            if table.empty:
                raise _Unresolved(f"no sequence {opts['seq']!r}")
        datasets = list(dict.fromkeys(table["dataset"])) if "dataset" in table else []
        if "dataset" in opts:
            table = table[table["dataset"] == opts["dataset"]]
            if table.empty:
                raise _Unresolved(f"no dataset {opts['dataset']!r} (there are: {', '.join(datasets)})")
        elif len(datasets) > 1:
            raise _Unresolved(f"the report has several datasets ({', '.join(datasets)}): add | dataset=NAME")
        return table

    def _cell(self, row: str, protocol: str, opts: dict[str, str]):
        table = self._table(opts)
        sel = table[(table["descriptor"] == row) & (table["protocol"] == protocol)]
        if sel.empty:
            if not (table["descriptor"] == row).any():
                raise _Unresolved(f"no row {row!r}")
            raise _Unresolved(f"row {row!r} has no run under protocol {protocol!r}")
        return sel.iloc[0]

    @staticmethod
    def _number(r, metric: str) -> float:
        if f"{metric}_mean" not in r.index:
            raise _Unresolved(f"unknown metric {metric!r}")
        v = r[f"{metric}_mean"]
        if v is None or not math.isfinite(float(v)):
            raise _Unresolved(f"{metric} is not recorded (or undefined) for this cell")
        return float(v)

    def _value(self, r, metric: str, opts: dict[str, str]) -> str:
        scale, digits = metric_format(metric)
        digits = int(opts.get("digits", digits))
        text = f"{scale * self._number(r, metric):.{digits}f}"
        if "pm" in opts:
            sd = r.get(f"{metric}_std")
            if sd is not None and math.isfinite(float(sd)) and int(r["n_seeds"]) > 1:
                text += f" ± {scale * float(sd):.{digits}f}"
        return text

    def _protocols(self, spec: str) -> list[str]:
        if spec in self.families:
            return list(self.families[spec])
        names = [p.strip() for p in spec.split(",") if p.strip()]
        if not names:
            raise _Unresolved("no protocols")
        return names

    def _count(self, metric: str, comparison: str, protocols: str, opts: dict[str, str]) -> str:
        m = re.fullmatch(r"(.+?)\s*(>=|<=|>|<)\s*(.+)", comparison)
        if not m:
            raise _Unresolved(f"expected ROW_A > ROW_B (or <, >=, <=), got {comparison!r}")
        a, op, b = m.group(1).strip(), _OPS[m.group(2)], m.group(3).strip()
        table = self._table(opts)
        for row in (a, b):
            if not (table["descriptor"] == row).any():
                raise _Unresolved(f"no row {row!r}")
        wins = n = 0
        for p in self._protocols(protocols):
            va = table[(table["descriptor"] == a) & (table["protocol"] == p)]
            vb = table[(table["descriptor"] == b) & (table["protocol"] == p)]
            if va.empty or vb.empty:
                continue
            x, y = self._number(va.iloc[0], metric), self._number(vb.iloc[0], metric)
            n += 1
            wins += bool(op(x, y))
        if n == 0:
            raise _Unresolved(f"no protocol of {protocols!r} has both rows")
        return f"{wins} of {n}"


class _Unresolved(Exception):
    """Why a placeholder resolves to nothing (turned into a DataError naming it)."""
