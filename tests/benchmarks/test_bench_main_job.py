"""The main job warm: `lcdbench run --descriptor mix --protocol T10_R1.5` as a fresh process, with
every scan, map and feature already in the cache (target <= 4 s on the 2-core machine).

Slow: the first call fills the cache (about 100 s and 3.5 GB on the 2-core machine, see the
README), so the benchmark is skipped unless asked for. The cache is `LCDBENCH_BENCH_CACHE` when set
(reuse one across sessions), else a temporary folder. `extra_info` records the run's own stage
figures (every stage `cached`, features from the cache) and the first-call warm-ups.

Run: LCDBENCH_PROGRESS=0 python -m pytest tests/benchmarks/test_bench_main_job.py -m slow --benchmark-only
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ARGS = ["run", "--descriptor", "mix", "--protocol", "T10_R1.5"]


@pytest.mark.slow
def test_bench_main_job_warm(benchmark, tmp_path: Path) -> None:
    cache = os.environ.get("LCDBENCH_BENCH_CACHE") or str(tmp_path / "cache")
    env = {**os.environ, "LCDBENCH_CACHE": cache, "LCDBENCH_FEATURE_CACHE": "1", "LCDBENCH_PROGRESS": "0"}
    out = tmp_path / "run"
    cmd = [sys.executable, "-c", "from lcdbench.cli import main; main()", *ARGS, "-o", str(out), "--overwrite"]

    def once() -> None:
        subprocess.run(cmd, env=env, check=True, capture_output=True, timeout=1800)

    once()  # fills the cache on the first use of a cache folder
    benchmark.pedantic(once, rounds=5, iterations=1)
    data = json.loads((out / "result.json").read_text())
    t = data["timings"]
    assert t["features_from_cache"] and t["maps_from_cache"]
    benchmark.extra_info.update(stages_cached=t["stages_cached"], compile_ms=t["compile_ms"],
                                matching_ms_total=t["matching_ms_total"], n_frames=t["n_frames"])
