"""The report's timing table (the paper's Table III and the other stages): one row per network
and setting (hardware, batch, threads), every stage's median over the runs that measured it.

The work per frame of a network does not depend on the protocol, so its figures are pooled over
every protocol and seed of the row: a difference between protocols would be measurement noise.
A stage whose outputs came from a cache is never given the figure of the run that read it: where
no run of a row measured the stage, the cell shows the figures the cache kept of the passes that
filled it (`timings.cache_fill`: map cache and feature cache), marked FILL_MARK, and `cached`
only where the cache kept none (reporting.stages).
"""

from __future__ import annotations

import math
import statistics
from typing import Any

from ..result import Result
from .grid import md_table, order_rows
from .stages import CACHED, MEASURED, STAGES, UNKNOWN, stage_status

#: Marks a figure from runs that do not record which stages they measured.
UNKNOWN_MARK = "†"
#: Marks a figure measured on only some sequences of a run (`timings.stages_partly_cached`).
PARTLY_MARK = "‡"
#: Marks a figure of the pass that filled the cache the row's runs read (`timings.cache_fill`).
FILL_MARK = "§"
NOT_RECORDED = "not recorded"
#: Column titles of the stages, in STAGES order.
STAGE_TITLES = {"scan": "scan", "mapping": "mapping", "cut": "cut (part of mapping)", "describe": "describe"}


def cpu_text(machine: dict[str, Any]) -> str:
    """`<CPU model>, <n> logical CPUs` from a run envelope's machine info (`cpu_model`, else an
    informative `processor`)."""
    proc = machine.get("processor")
    model = machine.get("cpu_model") or (proc if proc and proc != machine.get("machine") else None)
    n = machine.get("cpu_count")
    return f"{model or 'CPU model not recorded'}, {n if n is not None else '?'} logical CPUs"


def _setting(value: Any) -> str:
    return NOT_RECORDED if value is None else str(value)


def compile_total(value: Any) -> float:
    """A run's JIT warm-up in ms: `compile_ms` is per part (`{"describe": ms, ...}`) or one number."""
    return float(sum(value.values())) if isinstance(value, dict) else float(value)


def spread(values: list[float], n_runs: int, digits: int = 2) -> str:
    """`median` with `(min–max)` over more than one value and `k of n runs` where only k of the
    row's n runs contributed."""
    med = statistics.median(values)
    notes = []
    if len(values) > 1:
        notes.append(f"{min(values):.{digits}f}–{max(values):.{digits}f}")
    if len(values) < n_runs:
        notes.append(f"{len(values)} of {n_runs} runs")
    return f"{med:.{digits}f}" + (f" ({'; '.join(notes)})" if notes else "")


def stage_cell(runs: list[Result], stage: str, key: str) -> str:
    """One stage of a group of runs: the spread of the figures measured in their runs; only
    where none was, that of runs that do not say (marked UNKNOWN_MARK); where every run's
    figure came from a cache, the figures of the passes that filled it (marked FILL_MARK), or
    `cached` where the cache kept none; else `n/a` (not recorded)."""
    by: dict[str, list[float]] = {MEASURED: [], UNKNOWN: [], CACHED: []}
    filled: list[float] = []
    for r in runs:
        v = r.timings.get(key)
        status = stage_status(r.timings, stage)
        if status == CACHED:
            by[CACHED].append(0.0)
            f = (r.timings.get("cache_fill") or {}).get(key)
            if f is not None and math.isfinite(f):
                filled.append(float(f))
        elif v is not None:
            by[status].append(float(v))
    if by[MEASURED]:
        partly = any(stage in (r.timings.get("stages_partly_cached") or ()) for r in runs
                     if stage_status(r.timings, stage) == MEASURED and r.timings.get(key) is not None)
        return spread(by[MEASURED], len(runs)) + (f" {PARTLY_MARK}" if partly else "")
    if by[UNKNOWN]:
        return f"{spread(by[UNKNOWN], len(runs))} {UNKNOWN_MARK}"
    if len(by[CACHED]) == len(runs):
        passes = list(dict.fromkeys(filled))  # runs that read one entry repeat its filling pass's figure
        return f"{spread(passes, len(passes))} {FILL_MARK}" if passes else "cached"
    return "n/a"


#: A run's memory per frame in the database: its feature row (pipeline._timings).
MEMORY_KEY = "feature_bytes_per_frame"
#: The memory cell of a descriptor that keeps no feature rows (it is its own matcher).
OWN_MATCHING = "own matching"
MEMORY_TITLE = "memory, bytes/frame"


def memory_cell(runs: list[Result]) -> str:
    """The bytes one frame's feature row takes (width x item size; one figure per descriptor
    setting, several joined by ` / ` if its runs differ), with `k of n runs` where only some
    runs record it; `own matching` where the descriptor keeps no feature rows; `not recorded`
    where no run records it (runs from before lcdbench did)."""
    recorded = [r.timings[MEMORY_KEY] for r in runs if MEMORY_KEY in r.timings]
    if not recorded:
        return NOT_RECORDED
    sizes = sorted({int(v) for v in recorded if v is not None})
    if not sizes:
        return OWN_MATCHING
    text = " / ".join(str(v) for v in sizes)
    return text + (f" ({len(recorded)} of {len(runs)} runs)" if len(recorded) < len(runs) else "")


def timing_rows(runs: list[Result]) -> list[list[str]]:
    """The rows of the timing table: network (descriptor label), CPU, batch, threads, runs,
    one cell per stage, JIT warm-up, memory per frame."""
    from .collect import descriptor_label

    groups: dict[tuple, list[Result]] = {}
    for r in runs:
        t = r.timings
        key = (descriptor_label(r.info), cpu_text(r.info.get("machine") or {}), _setting(t.get("describe_batch")),
               _setting(t.get("threads")))
        groups.setdefault(key, []).append(r)
    # order_rows sorts row labels `descriptor · matcher`; a network label sorts like one
    order = order_rows([f"{k[0]} · " for k in groups])
    keys = sorted(groups, key=lambda k: (order.index(f"{k[0]} · "), k[1:]))
    rows = []
    for key in keys:
        g = groups[key]
        compile_ms = [compile_total(r.timings["compile_ms"]) for r in g if r.timings.get("compile_ms") is not None]
        rows.append([*key, str(len(g)), *(stage_cell(g, stage, k) for stage, k in STAGES),
                     spread(compile_ms, len(g)) if compile_ms else NOT_RECORDED, memory_cell(g)])
    return rows


#: The note under a table with FILL_MARK figures.
FILL_NOTE = (f"{FILL_MARK} From the cache: the row's runs read this stage's outputs (maps or features) from the "
             "cache, and the figure is the one the cache kept of the pass that filled it (per frame of that pass, "
             "on the machine that ran it; a grid describes each reference set once per descriptor).")


def timing_section(runs: list[Result], ours: str) -> list[str]:
    """The timing table (Table III and the other stages) of `runs` (upper-bound runs left out)."""
    runs = [r for r in runs if not r.info.get("upper_bound")]
    if not runs:
        return []
    rows = timing_rows(runs)
    out = ["## Timings, ms per frame (Table III)", "",
           "Wall clock per frame of each stage: `scan` = simulating or reading the scans, `mapping` = local map "
           "update plus cutting every viewpoint set, scan reading excluded (as recorded by the pass that built the "
           "maps; a bench builds every viewpoint set of a sequence in one pass), of which `cut` = cutting the "
           "viewpoint sets, `describe` = batched feature inference per map. One row per network and setting: the "
           "CPU and its logical CPU count from each run's envelope, `batch` = frames per forward batch, `threads` = "
           "threads the run used. Each cell is the median over the row's runs, every protocol and seed (a network's "
           "work per frame does not depend on the protocol, so differences between protocols are measurement "
           "noise), with the range (min–max); `cached` = the stage did not run in the process that wrote any of "
           "the row's runs (its outputs came from the cache), so no figure is shown; `JIT warm-up` = compiling "
           f"kernels, ms per run, excluded from the stage figures; `{MEMORY_TITLE}` = what one frame's feature row "
           "takes in the database (width x 4 bytes, float32), `own matching` for a system that keeps its own data "
           f"instead — {ours}.", "",
           md_table(["network", "CPU", "batch", "threads", "runs", *(STAGE_TITLES[s] for s, _ in STAGES),
                     "JIT warm-up, ms", MEMORY_TITLE], rows), ""]
    old = sum(r.timings.get("stages_cached") is None for r in runs)
    if old:
        out += [f"{UNKNOWN_MARK} Unknown: old run. {old} of these {len(runs)} runs are from before lcdbench recorded "
                "which stages each run measured (`timings.stages_cached`); a figure of theirs marked "
                f"{UNKNOWN_MARK} may have been measured in that run or copied with cached scans or maps from the "
                "run that filled the cache (only maps recorded as cached, `maps_from_cache`, are shown `cached`). "
                "Measured figures, where a row has any, are shown instead.", ""]
    if any(FILL_MARK in c for row in rows for c in row):
        out += [FILL_NOTE, ""]
    if any(PARTLY_MARK in c for row in rows for c in row):
        out += [f"{PARTLY_MARK} Measured on only some sequences of a run (the others' inputs came from the cache): "
                "the figure is per frame of the sequences that ran the stage.", ""]
    if any(NOT_RECORDED in row[2:4] for row in rows):
        out += [f"`{NOT_RECORDED}`: runs from before lcdbench recorded the batch and thread count.", ""]
    if any(row[-1] == NOT_RECORDED or " of " in row[-1] for row in rows):
        out += [f"`{MEMORY_TITLE}`: `{NOT_RECORDED}` and `k of n runs` where runs are from before lcdbench "
                f"recorded the feature row's size (`timings.{MEMORY_KEY}`).", ""]
    return out
