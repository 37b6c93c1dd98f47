"""The report generator cell by cell: small runs with known metrics and timings are saved, the
report is generated afresh, its markdown tables are parsed and every cell is checked against the
inputs (mixed simulated and real datasets, all simulated, cached stages, fingerprints)."""

from __future__ import annotations

import json
import statistics
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from independent import mean_std_text

from lcdbench.errors import DataError
from lcdbench.reporting import make_report
from lcdbench.reporting.collect import aggregate, load_runs, long_table
from lcdbench.result import SCHEMA_VERSION, Result

REAL = "folder:/data/kitti/dataset"
CPU = "Intel(R) Xeon(R) CPU @ 2.20GHz"
#: The metrics of the paper grid: report heading, metric, scale, digits.
GRID = (
    ("Recall at 100% precision, paper convention (Table I)", "paper", 100, 1),
    ("Recall at 100% precision, strict convention", "strict", 100, 1),
    ("ROC AUC (the paper's Fig. 7 as a table)", "roc_auc", 1, 3),
    ("Maximum F1", "max_f1", 1, 3),
    ("Average precision", "average_precision", 1, 3),
)
N = 20


def _metrics(base: float) -> dict[str, Any]:
    return {"recall_at_100p": {"paper": base, "strict": base / 2}, "roc_auc": 0.5 + base / 3,
            "max_f1": 0.4 + base / 4, "average_precision": 0.3 + base / 5, "n_queries": N, "n_correct": 10,
            "n_true": N}


def _save(root: Path, descriptor: str, protocol: str, seed: int, dataset: str = "sim", base: float = 0.5,
          timings: dict[str, Any] | None = None, machine: dict[str, Any] | None = None,
          fields: dict[str, Any] | None = None, simulated: bool | None = None) -> Path:
    """A run folder whose metrics are `_metrics(base)`; no viewpoints, so no upper-bound rows."""
    config = {"descriptor": descriptor, "protocol": {"name": protocol, "seed": seed}, "dataset": dataset,
              "matcher": "seqslam", "sequences": ["00"]}
    info = {"schema_version": SCHEMA_VERSION, "lcdbench_version": "0.1.0",
            "created_utc": "2026-01-01T00:00:00+00:00", "git_commit": "0",
            "machine": machine or {"node": "h", "machine": "x86_64", "cpu_count": 2, "python": "3.11"},
            "descriptor": descriptor, "protocol": protocol, "matcher": "seqslam", "dataset": dataset,
            "simulated": dataset == "sim" if simulated is None else simulated, "sequences": ["00"],
            "n_frames": {"00": N}, "seed": seed, "config": config,
            "fingerprint_fields": {"config": config, "descriptor_code": "d1", "matcher_code": "m1", **(fields or {})}}
    arrays = {"sequence": np.array(["00"] * N), "query_index": np.arange(N), "pred_ref": np.arange(N),
              "score": np.linspace(0, 1, N), "correct": np.arange(N) % 2 == 0, "has_true_match": np.ones(N, bool)}
    m = _metrics(base)
    t = timings or {"descriptor_ms_per_frame": 1.0, "mapping_ms_per_frame": 2.0, "matching_ms_total": 30.0,
                    "stages_cached": []}
    tag = "real" if dataset != "sim" else "sim"
    folder = root / tag / f"{descriptor}__{protocol}__seqslam__seed{seed}"
    Result(info, m, {"00": m}, t, arrays).save(folder)
    return folder


def _page(report: Path, stem: str) -> str:
    """An appendix page of the report written to `report` (tables/<stem>.md beside it)."""
    return (report.parent / "tables" / f"{stem}.md").read_text()


def _section(text: str, heading: str, level: str = "##") -> str:
    """The text under `heading` up to the next heading of the same or a higher level."""
    start = text.index(f"{level} {heading}\n")
    rest = text[start + len(level) + len(heading) + 2:]
    ends = [i for i in (rest.find("\n" + "#" * n + " ") for n in range(1, len(level) + 1)) if i >= 0]
    return rest[:min(ends)] if ends else rest


def _table(section: str) -> tuple[list[str], list[list[str]]]:
    """The first markdown table of `section`: header and rows of cell texts."""
    all_lines = section.splitlines()
    first = next(i for i, ln in enumerate(all_lines) if ln.startswith("|"))
    lines = []
    for ln in all_lines[first:]:
        if not ln.startswith("|"):
            break
        lines.append(ln)
    split = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in lines]
    assert set("".join(split[1])) <= {"-", ":"}
    return split[0], split[2:]


def _cells(section: str) -> dict[tuple[str, str], str]:
    header, rows = _table(section)
    return {(row[0], col): c for row in rows for col, c in zip(header[1:], row[1:])}


def _grid_expectations(inputs: dict[tuple[str, str], list[float]], metric: str, scale: float,
                       digits: int) -> dict[tuple[str, str], str]:
    out = {}
    for (row, proto), bases in inputs.items():
        vals = []
        for b in bases:
            m = _metrics(b)
            vals.append(m["recall_at_100p"][metric] if metric in ("paper", "strict") else m[metric])
        out[(row, proto)] = mean_std_text(vals, scale, digits)
    return out


# -- datasets ---------------------------------------------------------------------------------
SIM_INPUTS = {("sad · seqslam", "T1_R1"): [0.5, 0.6, 0.9], ("sad · seqslam", "T10_R1.5"): [0.3, 0.2],
              ("mix · seqslam", "T1_R1"): [0.7, 0.8]}
REAL_INPUTS = {("sad · seqslam", "T1_R1"): [0.1, 0.25], ("sad · seqslam", "T10_R1.5"): [0.05]}


def _save_inputs(root: Path, inputs: dict[tuple[str, str], list[float]], dataset: str) -> None:
    for (row, proto), bases in inputs.items():
        for seed, b in enumerate(bases):
            _save(root, row.split(" ")[0], proto, seed, dataset, b)


def _check_grid(part: str, inputs: dict[tuple[str, str], list[float]], level: str) -> None:
    for heading, metric, scale, digits in GRID:
        cells = _cells(_section(part, heading, level))
        want = _grid_expectations(inputs, metric, scale, digits)
        shown = {k: v for k, v in cells.items() if v != "—"}
        assert shown == want, heading
        assert all(cells[k] == "—" for k in set(cells) - set(want))


def test_mixed_sim_and_real_runs_are_reported_apart(tmp_path: Path) -> None:
    _save_inputs(tmp_path, SIM_INPUTS, "sim")
    _save_inputs(tmp_path, REAL_INPUTS, REAL)
    out = make_report([tmp_path], tmp_path / "r.md", figures=False)
    text = out.read_text()
    assert "SIMULATED DATA" not in text
    lines = [ln for ln in text.splitlines() if ln.startswith("> **Dataset")]
    assert lines == [f"> **Dataset `{REAL}`** (3 runs): **real data**: recorded scans read by lcdbench.",
                     "> **Dataset `sim`** (7 runs): **SIMULATED**: lcdbench's embedded LiDAR simulator (a procedural "
                     "city scanned by a simulated HDL-64E)."]
    assert "> **Warning:** results mix datasets" in text
    # each dataset has appendix pages of its own, linked from page one
    assert "](tables/folder-dataset-paper.md)" in text and "](tables/sim-paper.md)" in text
    real = _page(out, "folder-dataset-paper")
    sim = _page(out, "sim-paper")
    assert real.startswith(f"# Paper grid — dataset `{REAL}` (real)") and "(SIMULATED)" in sim.splitlines()[0]
    _check_grid(real, REAL_INPUTS, "##")
    _check_grid(sim, SIM_INPUTS, "##")
    assert "ours (SIMULATED)" not in real and "— ours, " in real
    assert "— ours (SIMULATED), " in sim
    seeds = _cells(_section(_page(out, "folder-dataset-seeds"), "Seeds per cell"))
    assert seeds == {("sad · seqslam", "T1_R1"): "2", ("sad · seqslam", "T10_R1.5"): "1"}
    seeds = _cells(_section(_page(out, "sim-seeds"), "Seeds per cell"))
    assert seeds == {("sad · seqslam", "T1_R1"): "3", ("sad · seqslam", "T10_R1.5"): "2",
                     ("mix · seqslam", "T1_R1"): "2", ("mix · seqslam", "T10_R1.5"): "—"}
    # the aggregated table keeps them apart too
    rows = json.loads(make_report([tmp_path], tmp_path / "r.json", fmt="json").read_text())
    got = {(r["dataset"], r["descriptor"], r["protocol"]): r["n_seeds"] for r in rows}
    want = {(d, *k): len(v) for d, inputs in (("sim", SIM_INPUTS), (REAL, REAL_INPUTS)) for k, v in inputs.items()}
    assert got == want


def test_all_simulated_runs_get_the_banner(tmp_path: Path) -> None:
    _save_inputs(tmp_path, SIM_INPUTS, "sim")
    out = make_report([tmp_path], tmp_path / "r.md", figures=False)
    text = out.read_text()
    assert text.splitlines()[2].startswith("> **SIMULATED DATA.** Every number below comes from lcdbench's embedded")
    assert "## Dataset" not in text and "> **Dataset" not in text and "Warning" not in text
    _check_grid(_page(out, "paper"), SIM_INPUTS, "##")


def test_a_real_dataset_alone_is_labelled_real(tmp_path: Path) -> None:
    _save_inputs(tmp_path, REAL_INPUTS, REAL)
    _save(tmp_path / "old", "mix", "T1_R1", 0, "folder:/other", simulated=None)
    d = json.loads((tmp_path / "old/real/mix__T1_R1__seqslam__seed0/result.json").read_text())
    del d["simulated"]
    (tmp_path / "old/real/mix__T1_R1__seqslam__seed0/result.json").write_text(json.dumps(d))
    text = make_report([tmp_path], tmp_path / "r.md", figures=False).read_text()
    assert "SIMULATED" not in text
    assert f"> **Dataset `{REAL}`** (3 runs): **real data**" in text
    assert "> **Dataset `folder:/other`** (1 runs): not recorded whether simulated." in text


# -- fingerprints -----------------------------------------------------------------------------
@pytest.mark.parametrize("field", ["descriptor_code", "matcher_code", "dataset_code", "sequence_identities"])
def test_runs_of_other_plugin_code_are_refused(tmp_path: Path, field: str) -> None:
    _save(tmp_path, "sad", "T1_R1", 0)
    _save(tmp_path, "sad", "T1_R1", 1, fields={field: "changed"})
    with pytest.raises(DataError, match=rf"differ in {field}, not only in the seed"):
        load_runs([tmp_path])


def test_provenance_fields_do_not_keep_runs_apart(tmp_path: Path) -> None:
    _save(tmp_path, "sad", "T1_R1", 0, fields={"lcdbench_code": "a", "lcdbench_commit": "c1"})
    _save(tmp_path, "sad", "T1_R1", 1, fields={"lcdbench_code": "b", "lcdbench_commit": "c2"})
    agg = aggregate(long_table(load_runs([tmp_path])))
    assert agg["n_seeds"].tolist() == [2]


def test_one_row_on_two_datasets_is_two_cells_not_an_error(tmp_path: Path) -> None:
    _save(tmp_path, "sad", "T1_R1", 0, "sim", 0.2)
    _save(tmp_path, "sad", "T1_R1", 0, REAL, 0.8)
    agg = aggregate(long_table(load_runs([tmp_path])))
    assert sorted(zip(agg["dataset"], agg["n_seeds"], agg["recall_paper_mean"])) == [(REAL, 1, 0.8), ("sim", 1, 0.2)]


# -- timings ----------------------------------------------------------------------------------
def _machine(cpu: str | None = CPU, n: int = 2) -> dict[str, Any]:
    m = {"node": "h", "machine": "x86_64", "processor": "x86_64", "cpu_count": n, "python": "3.11"}
    if cpu:
        m["cpu_model"] = cpu
    return m


def _t(describe: float | None, mapping: float | None, cached: list[str] | None, threads: int | None = 2,
       batch: int | None = 512, compile_ms: Any = None, **more: Any) -> dict[str, Any]:
    t = {"descriptor_ms_per_frame": describe, "mapping_ms_per_frame": mapping, "scan_ms_per_frame": more.pop("scan", None),
         "cut_ms_per_frame": more.pop("cut", None), "matching_ms_total": 30.0, **more}
    for k, v in (("stages_cached", cached), ("threads", threads), ("describe_batch", batch), ("compile_ms", compile_ms)):
        if v is not None:
            t[k] = v
    return t


def _spread(values: list[float], n_runs: int) -> str:
    """Median, (min–max; k of n runs) as the timing table prints a cell, computed here."""
    s = sorted(values)
    med = s[len(s) // 2] if len(s) % 2 else (s[len(s) // 2 - 1] + s[len(s) // 2]) / 2
    notes = ([f"{s[0]:.2f}–{s[-1]:.2f}"] if len(s) > 1 else []) + ([f"{len(s)} of {n_runs} runs"] if len(s) < n_runs else [])
    return f"{med:.2f}" + (f" ({'; '.join(notes)})" if notes else "")


def test_timing_table_cell_by_cell(tmp_path: Path) -> None:
    hw = f"{CPU}, 2 logical CPUs"
    # sad: maps measured under T1_R1, taken from the cache under T10_R1.5 (whose stale figure is
    # still in the file and must not be shown); describe measured in all three runs
    _save(tmp_path, "sad", "T1_R1", 0, timings=_t(0.10, 5.0, [], scan=20.0, cut=1.0, compile_ms={"describe": 30.0},
                                                  feature_bytes_per_frame=4800),
          machine=_machine())
    _save(tmp_path, "sad", "T1_R1", 1, timings=_t(0.30, 7.0, [], scan=22.0, cut=1.5, compile_ms={"describe": 10.0,
                                                                                                   "matching": 5.0},
                                                  stages_partly_cached=["cut"], feature_bytes_per_frame=4800),
          machine=_machine())
    _save(tmp_path, "sad", "T10_R1.5", 0, timings=_t(0.14, 99.0, ["scan", "mapping", "cut"], scan=99.0, cut=99.0,
                                                     compile_ms={}), machine=_machine())
    # mix: every stage but describe cached; one run with other threads is a row of its own
    _save(tmp_path, "mix", "T1_R1", 0, timings=_t(2.0, None, ["scan", "mapping", "cut"], feature_bytes_per_frame=1024),
          machine=_machine())
    _save(tmp_path, "mix", "T10_R1.5", 0, timings=_t(2.4, None, ["scan", "mapping", "cut"], feature_bytes_per_frame=512),
          machine=_machine())
    _save(tmp_path, "mix", "T10_R1.5", 1, timings=_t(1.0, None, ["scan", "mapping", "cut"], threads=1,
                                                     feature_bytes_per_frame=None),
          machine=_machine())
    # 3d: old runs (no stages_cached, batch, threads, CPU model); maps from the cache in one
    _save(tmp_path, "3d", "T1_R1", 0, timings=_t(0.5, 4.0, None, threads=None, batch=None, maps_from_cache=True),
          machine=_machine(None, 8))
    _save(tmp_path, "3d", "T1_R1", 1, timings=_t(0.7, 6.0, None, threads=None, batch=None, maps_from_cache=False),
          machine=_machine(None, 8))
    text = _page(make_report([tmp_path], tmp_path / "r.md", figures=False), "timings")
    section = _section(text, "Timings, ms per frame (Table III)")
    header, rows = _table(section)
    assert header == ["network", "CPU", "batch", "threads", "runs", "scan", "mapping", "cut (part of mapping)",
                      "describe", "JIT warm-up, ms", "memory, bytes/frame"]
    want = [
        ["sad", hw, "512", "2", "3", _spread([20.0, 22.0], 3), _spread([5.0, 7.0], 3), _spread([1.0, 1.5], 3) + " ‡",
         _spread([0.10, 0.30, 0.14], 3), _spread([30.0, 15.0, 0.0], 3), "4800 (2 of 3 runs)"],
        ["3d", "CPU model not recorded, 8 logical CPUs", "not recorded", "not recorded", "2",
         "n/a", f"{_spread([6.0], 2)} †", "n/a", f"{_spread([0.5, 0.7], 2)} †", "not recorded", "not recorded"],
        ["mix", hw, "512", "1", "1", "cached", "cached", "cached", _spread([1.0], 1), "not recorded", "own matching"],
        ["mix", hw, "512", "2", "2", "cached", "cached", "cached", _spread([2.0, 2.4], 2), "not recorded",
         "512 / 1024"],
    ]
    assert rows == want
    assert "99.00" not in section
    assert "† Unknown: old run. 2 of these 8 runs" in section
    assert "`not recorded`: runs from before lcdbench recorded the batch and thread count." in section
    assert "‡ Measured on only some sequences of a run" in section
    assert "`memory, bytes/frame`: `not recorded` and `k of n runs`" in section
    # the per-protocol aggregate never carries a cached figure either
    agg = aggregate(long_table(load_runs([tmp_path]))).set_index(["descriptor", "protocol"])
    assert np.isnan(agg.loc[("sad · seqslam", "T10_R1.5"), "mapping_ms_per_frame_mean"])
    assert agg.loc[("sad · seqslam", "T1_R1"), "mapping_ms_per_frame_mean"] == statistics.mean([5.0, 7.0])


def test_new_runs_have_no_old_run_footnote(tmp_path: Path) -> None:
    _save(tmp_path, "sad", "T1_R1", 0, timings=_t(0.1, 5.0, [], compile_ms={"describe": 3.0},
                                                  feature_bytes_per_frame=64), machine=_machine())
    section = _section(_page(make_report([tmp_path], tmp_path / "r.md", figures=False), "timings"),
                       "Timings, ms per frame (Table III)")
    assert "†" not in section and "not recorded" not in section.replace("JIT warm-up", "")


def test_cost_of_rotation_search_shows_cached_stages(tmp_path: Path) -> None:
    _save(tmp_path, "sad", "T1_R1", 0, timings=_t(0.1, 2.0, [], cut=0.5, query_describe_ms_per_frame=1.0))
    k48 = _save(tmp_path, "sad", "T1_R1", 1, timings=_t(3.0, None, ["scan", "mapping", "cut"],
                                                         query_describe_ms_per_frame=48.0))
    d = json.loads((k48 / "result.json").read_text())
    d["rotations"] = d["config"]["rotations"] = 48
    (k48 / "result.json").write_text(json.dumps(d))
    text = _page(make_report([tmp_path], tmp_path / "r.md", figures=False), "timings")
    header, rows = _table(_section(text, "Cost of rotation search"))
    assert header[2:] == ["mapping", "cuts", "describing queries", "matching", "total", "vs K = 1", "runs"]
    match = f"{30.0 / N:.2f}"
    assert rows == [["sad · seqslam", "1", "2.00", "0.50", "1.00", match, f"{2.0 + 1.0 + 30.0 / N:.2f}", "1.00×", "1"],
                    ["sad K=48 · seqslam", "48", "cached", "cached", "48.00", match, "n/a (cached stages)", "—", "1"]]


def test_cached_stages_show_the_filling_pass_figures(tmp_path: Path) -> None:
    """A grid reads most reference sets from the feature cache: Table III shows the figures the
    cache kept of the passes that filled it, marked §, where no run of the row measured them."""
    hw = f"{CPU}, 2 logical CPUs"
    fill = {"scan_ms_per_frame": 9.0, "mapping_ms_per_frame": 4.0, "cut_ms_per_frame": 1.0}
    every = ["scan", "mapping", "cut", "describe"]
    _save(tmp_path, "mix", "revisit", 0, timings=_t(None, None, every, cache_fill={**fill, "descriptor_ms_per_frame": 2.0}),
          machine=_machine())
    _save(tmp_path, "mix", "T1_R1", 0, timings=_t(None, None, every, cache_fill={**fill, "descriptor_ms_per_frame": 3.0}),
          machine=_machine())
    # sad: describe measured in one run, so the other run's fill figure is not shown; no fill for its maps
    _save(tmp_path, "sad", "T1_R1", 0, timings=_t(0.5, None, ["scan", "mapping", "cut"]), machine=_machine())
    _save(tmp_path, "sad", "revisit", 0, timings=_t(None, None, every, cache_fill={"descriptor_ms_per_frame": 7.0}),
          machine=_machine())
    report = make_report([tmp_path], tmp_path / "r.md", figures=False)
    section = _section(_page(report, "timings"), "Timings, ms per frame (Table III)")
    _, rows = _table(section)
    assert rows == [
        ["sad", hw, "512", "2", "2", "cached", "cached", "cached", _spread([0.5], 2), "not recorded", "not recorded"],
        ["mix", hw, "512", "2", "2", "9.00 §", "4.00 §", "1.00 §", f"{_spread([2.0, 3.0], 2)} §", "not recorded",
         "not recorded"],
    ]
    assert "7.00" not in section and "§ From the cache" in section
    front = _section(report.read_text(), "Table III side by side")
    _, rows = _table(front)
    assert [r[0] for r in rows] == ["sad", "mix"] and rows[1][5] == f"{_spread([2.0, 3.0], 2)} §"
    assert "§ From the cache" in front


def test_a_whole_system_is_marked_in_table_i(tmp_path: Path) -> None:
    """MapClosures matches its queries itself: its row says so, and Table I puts its one figure
    in the seqslam place, marked and explained, with n/a under nearest."""
    _save(tmp_path, "sad", "T1_R1", 0, base=0.4)
    own = _save(tmp_path, "mapclosures", "T1_R1", 0, base=0.3)
    d = json.loads((own / "result.json").read_text())
    d["matched_by"] = {"descriptor": "mapclosures", "replaces_matcher": "seqslam"}
    (own / "result.json").write_text(json.dumps(d))
    report = make_report([tmp_path], tmp_path / "r.md", figures=False)
    front = _section(report.read_text(), "Table I side by side")
    _, rows = _table(front)
    cells = {r[0]: r[1] for r in rows}
    assert cells["sad"] == f"{100 * 0.283:.1f} / **40.0** / —"  # like for like in bold
    assert cells["mapclosures"] == "— / 30.0 ¶ / n/a ¶"
    assert "¶ A whole loop-closure system" in front
    assert "mapclosures · own matching" in _page(report, "paper") and "mapclosures · seqslam" not in _page(report,
                                                                                                            "paper")


def test_revisit_summary_beside_the_overlap_definition_with_loop_counts(tmp_path: Path) -> None:
    """Issue 31: page one's revisit rows under the distance and the overlap definition side by
    side, each definition with its rule and its count of queries with a true loop."""
    import dataclasses

    from lcdbench.protocol import load_protocol

    for proto, base, n_true in (("revisit", 0.6, 12), ("revisit_ov0.3", 0.4, 7)):
        for d in ("sad", "scancontext"):
            f = _save(tmp_path, d, proto, 0, base=base + (0.1 if d == "sad" else 0.0))
            env = json.loads((f / "result.json").read_text())
            env["config"]["protocol"] = {k: list(v) if isinstance(v, tuple) else v
                                         for k, v in dataclasses.asdict(load_protocol(proto)).items()}
            env["metrics"]["n_true"] = n_true
            env["per_sequence"] = {"00": {**env["metrics"], "n_true": n_true - 2},
                                   "09": {**env["metrics"], "n_true": 2}}
            (f / "result.json").write_text(json.dumps(env))
    _save(tmp_path, "mix", "revisit", 0, base=0.5)  # only under one definition, on other frames
    text = make_report([tmp_path], tmp_path / "r.md", figures=False).read_text()
    assert "`revisit` (distance: within 5 m (ground plane), outside 50 frames): 12–20 queries with a true loop (its " \
        "runs scored different frames)" in text
    _, rows = _table(_section(text, "Revisits (`revisit` / `revisit_ov0.3`)"))
    assert {r[0]: r[1] for r in rows}["mix · seqslam"] == f"{100 * 0.5 / 2:.1f} / —"
    (tmp_path / "sim" / "mix__revisit__seqslam__seed0").rename(tmp_path / "mix")
    text = make_report([tmp_path / "sim"], tmp_path / "r.md", figures=False).read_text()
    section = _section(text, "Revisits (`revisit` / `revisit_ov0.3`)")
    header, rows = _table(section)
    assert header[1] == "R@100P strict, %"
    cells = {r[0]: r[1:] for r in rows}
    assert cells["sad · seqslam"][0] == f"{100 * 0.7 / 2:.1f} / {100 * 0.5 / 2:.1f}"
    assert cells["scancontext · seqslam"][0] == f"{100 * 0.6 / 2:.1f} / {100 * 0.4 / 2:.1f}"
    assert "mix · seqslam" not in cells
    assert "`revisit` (distance: within 5 m (ground plane), outside 50 frames): 12 queries with a true loop (00: 10, 09: 2)" \
        in section
    assert "`revisit_ov0.3` (overlap: overlap >= 0.3" in section and "7 queries with a true loop (00: 5, 09: 2)" in section


def test_a_protocol_whose_truth_needs_the_sequence_gets_no_derived_bound(tmp_path: Path) -> None:
    """The oracle is derived from the saved positions, which cannot honour the overlap rule: the
    report still renders, with the bound of `revisit` and none of `revisit_ov0.3` (it used to stop
    with the protocol's 'needs the sequence' error)."""
    import dataclasses
    import shutil

    from fake_runs import make_grid

    from lcdbench.protocol import load_protocol

    make_grid(tmp_path / "runs", ("sad",), ("revisit",), seeds=1, matchers=("nearest",))
    (src,) = [p.parent for p in (tmp_path / "runs").rglob("result.json")]
    dst = src.with_name(src.name.replace("revisit", "revisit_ov0.3"))
    shutil.copytree(src, dst)  # the same queries, labelled as scored under the overlap rule
    env = json.loads((dst / "result.json").read_text())
    env["protocol"] = "revisit_ov0.3"
    env["config"]["protocol"] = {k: list(v) if isinstance(v, tuple) else v
                                 for k, v in dataclasses.asdict(load_protocol("revisit_ov0.3")).items()}
    (dst / "result.json").write_text(json.dumps(env))
    text = _page(make_report([tmp_path / "runs"], tmp_path / "r.md", figures=False), "revisit")
    _, rows = _table(_section(text, "Recall at 100% precision, strict convention, percent", "###"))
    assert rows[0][0] == "sad · nearest" and rows[1][0] == "**ORACLE: upper bound from true poses**"
    assert rows[1][1] != "—" and rows[1][2] == "—"


def test_the_report_marks_are_latex() -> None:
    from lcdbench.reporting.pages import latex_escape

    assert latex_escape("0.33 § / n/a ¶ / 1.0 † ‡") == r"0.33 \S{} / n/a \P{} / 1.0 \dag{} \ddag{}"


def test_a_library_only_some_runs_use_is_no_version_mix(tmp_path: Path) -> None:
    """MapClosures' runs record map-closures beside the shared libraries: no warning for that;
    two numpy versions are still one."""
    base = {"lcdbench": "0.1.0", "numpy": "2.2.6"}
    for d, versions in (("sad", base), ("mapclosures", {**base, "map-closures": "2.2.0"})):
        f = _save(tmp_path, d, "T1_R1", 0)
        env = json.loads((f / "result.json").read_text())
        env["versions"] = versions
        (f / "result.json").write_text(json.dumps(env))
    assert "mix library versions" not in make_report([tmp_path], tmp_path / "r.md", figures=False).read_text()
    f = _save(tmp_path, "mix", "T1_R1", 0)
    env = json.loads((f / "result.json").read_text())
    env["versions"] = {**base, "numpy": "2.3.0"}
    (f / "result.json").write_text(json.dumps(env))
    text = make_report([tmp_path], tmp_path / "r.md", figures=False).read_text()
    assert "> **Warning:** results mix library versions: numpy 2.2.6, 2.3.0." in text
