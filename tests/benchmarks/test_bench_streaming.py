"""`lcdbench score` with the streaming matcher path on long synthetic sequences (issue 17):
wall time (the benchmark) and the peak RSS of the score process (`extra_info.peak_rss_mib`,
from os.wait4), in revisit mode with the default seqslam matcher.

Features: tests/synthetic_route.py, a random-walk route with planted revisits, d = 256
(synthetic features, not a descriptor's). Sizes 10^4 (default) and 5 x 10^4, 10^5 (marked
slow: minutes on the shared 2-core machine). Targets on this machine: 10^5 frames exact within
8 GiB peak RSS; prefiltered (`--prefilter 20`, lcdbench.matchers.prefilter) 10^5 frames within
2 GiB and 10 minutes. `dask` runs the same score on a LocalCluster of 2 workers (`--executor dask
-j 2`); its peak RSS is the client's (the workers' own memory is not included). The growth
exponents of time and memory (README "Long sequences") come from the three sizes.
`test_prefilter_accuracy_vs_exact` scores the same features both ways and records both metrics.

Run: LCDBENCH_PROGRESS=0 python -m pytest tests/benchmarks/test_bench_streaming.py [-m slow]
"""

from __future__ import annotations

import json
import os
import sys
import subprocess
from pathlib import Path

import numpy as np
import pytest

DIM = 256


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory):
    made: dict[int, tuple[Path, Path]] = {}
    root = tmp_path_factory.mktemp("stream")

    def get(n: int) -> tuple[Path, Path]:
        if n not in made:
            from synthetic_route import route

            from lcdbench.datasets.poses import write_tum

            feats, poses = route(n, DIM, seed=0)
            np.save(root / f"f{n}.npy", feats)
            write_tum(root / f"p{n}.txt", np.arange(n) / 10.0, poses)
            made[n] = root / f"f{n}.npy", root / f"p{n}.txt"
        return made[n]

    return get


def _score(feats: Path, poses: Path, out: Path, extra: list[str]) -> tuple[dict, int]:
    """Run `lcdbench score` in a child process; its result.json and peak RSS (bytes)."""
    # The interpreter running the tests, not PATH: CI calls .venv/bin/python without activating it.
    cmd = [sys.executable, "-c", "from lcdbench.cli import main; main()", "score", "-f", str(feats), "-P", str(poses), "--streaming", "on", "--out", str(out), *extra]
    proc = subprocess.Popen(cmd, env={**os.environ, "LCDBENCH_PROGRESS": "0"}, stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)  # reaped here: tell Popen
    assert proc.returncode == 0, cmd
    return json.loads((out / "result.json").read_text()), usage.ru_maxrss * 1024


SIZES = [10_000, pytest.param(50_000, marks=pytest.mark.slow), pytest.param(100_000, marks=pytest.mark.slow)]
PREFILTER_K = 20


def _record(benchmark, n: int, result: dict, peak: int) -> None:
    benchmark.extra_info.update({
        "frames": n, "dim": DIM, "peak_rss_mib": round(peak / 2**20, 1),
        "matching_ms_total": round(result["timings"]["matching_ms_total"]),
        "recall_at_100p_strict": result["metrics"]["recall_at_100p"]["strict"],
        "full_matrix_mib": round(n * n * 4 / 2**20),
    })


def _bench_score(benchmark, files, out: Path, n: int, extra: list[str]) -> dict:
    """One timed `lcdbench score` run of n frames (one round), recorded in extra_info; its result.json."""
    feats, poses = files(n)
    got: dict = {}

    def once() -> None:
        got["result"], got["peak"] = _score(feats, poses, out, extra)

    benchmark.pedantic(once, rounds=1, iterations=1)
    _record(benchmark, n, got["result"], got["peak"])
    return got["result"]


@pytest.mark.parametrize("n", SIZES)
def test_score_streaming(benchmark, files, tmp_path: Path, n: int) -> None:
    result = _bench_score(benchmark, files, tmp_path / "out", n, [])
    assert result["metrics"]["n_queries"] > 0


@pytest.mark.parametrize("n", SIZES)
def test_score_prefiltered(benchmark, files, tmp_path: Path, n: int) -> None:
    pytest.importorskip("faiss")
    result = _bench_score(benchmark, files, tmp_path / "out", n, ["--prefilter", str(PREFILTER_K)])
    benchmark.extra_info["prefilter_k"] = PREFILTER_K
    assert result["external"]["prefilter"]["k"] == PREFILTER_K


def test_prefilter_accuracy_vs_exact(benchmark, files, tmp_path: Path) -> None:
    """Both paths on the same 10^4 frames: the metrics of each, and how many matches agree."""
    pytest.importorskip("faiss")
    n = 10_000
    feats, poses = files(n)
    got: dict = {}

    def once() -> None:
        got["pf"], got["peak"] = _score(feats, poses, tmp_path / "pf", ["--prefilter", str(PREFILTER_K)])

    benchmark.pedantic(once, rounds=1, iterations=1)
    exact, _ = _score(feats, poses, tmp_path / "exact", [])
    with np.load(tmp_path / "pf" / "arrays.npz", allow_pickle=False) as a, \
            np.load(tmp_path / "exact" / "arrays.npz", allow_pickle=False) as b:
        agree = float((a["pred_ref"] == b["pred_ref"])[b["has_true_match"]].mean())
    keys = ("roc_auc", "max_f1", "average_precision")
    benchmark.extra_info.update({
        "frames": n, "prefilter_k": PREFILTER_K, "same_match_on_revisits": round(agree, 4),
        **{f"exact_{k}": exact["metrics"][k] for k in keys}, **{f"prefilter_{k}": got["pf"]["metrics"][k] for k in keys},
        "exact_recall_at_100p_strict": exact["metrics"]["recall_at_100p"]["strict"],
        "prefilter_recall_at_100p_strict": got["pf"]["metrics"]["recall_at_100p"]["strict"],
    })
    from lcdbench.metrics import metric_value

    assert abs(metric_value(exact["metrics"], "max_f1") - metric_value(got["pf"]["metrics"], "max_f1")) < 0.1


@pytest.mark.parametrize("n", SIZES)
def test_score_streaming_dask_localcluster(benchmark, files, tmp_path: Path, n: int) -> None:
    pytest.importorskip("distributed")
    result = _bench_score(benchmark, files, tmp_path / "out", n, ["--executor", "dask", "-j", "2"])
    assert result["external"]["executor"] == "dask"
