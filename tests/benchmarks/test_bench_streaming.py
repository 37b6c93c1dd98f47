"""`lcdbench score` with the streaming matcher path on long synthetic sequences (issue 17):
wall time (the benchmark) and the peak RSS of the score process (`extra_info.peak_rss_mib`,
from os.wait4), in revisit mode with the default seqslam matcher.

Features: tests/synthetic_route.py, a random-walk route with planted revisits, d = 256
(synthetic features, not a descriptor's). Sizes 10^4 (default) and 5 x 10^4, 10^5 (marked
slow: minutes on the shared 2-core machine). Targets on this machine: 10^5 frames exact within
8 GiB peak RSS. `dask` runs the same score on a LocalCluster of 2 workers (`--executor dask
-j 2`); its peak RSS is the client's (the workers' own memory is not included).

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


def _record(benchmark, n: int, result: dict, peak: int) -> None:
    benchmark.extra_info.update({
        "frames": n, "dim": DIM, "peak_rss_mib": round(peak / 2**20, 1),
        "matching_ms_total": round(result["timings"]["matching_ms_total"]),
        "recall_at_100p_strict": result["metrics"]["recall_at_100p"]["strict"],
        "full_matrix_mib": round(n * n * 4 / 2**20),
    })


@pytest.mark.parametrize("n", [10_000, pytest.param(50_000, marks=pytest.mark.slow),
                               pytest.param(100_000, marks=pytest.mark.slow)])
def test_score_streaming(benchmark, files, tmp_path: Path, n: int) -> None:
    feats, poses = files(n)
    got: dict = {}

    def once() -> None:
        got["result"], got["peak"] = _score(feats, poses, tmp_path / "out", [])

    benchmark.pedantic(once, rounds=1, iterations=1)
    _record(benchmark, n, got["result"], got["peak"])
    assert got["result"]["metrics"]["n_queries"] > 0


def test_score_streaming_dask_localcluster(benchmark, files, tmp_path: Path) -> None:
    pytest.importorskip("distributed")
    n = 10_000
    feats, poses = files(n)
    got: dict = {}

    def once() -> None:
        got["result"], got["peak"] = _score(feats, poses, tmp_path / "out", ["--executor", "dask", "-j", "2"])

    benchmark.pedantic(once, rounds=1, iterations=1)
    _record(benchmark, n, got["result"], got["peak"])
    assert got["result"]["external"]["executor"] == "dask"
