"""Regenerate the golden run folders used by tests/test_report.py.

    python tests/data/make_golden_runs.py

Synthetic per-query arrays with a fixed seed; metrics are computed from them by lcdbench's own
metrics, and the provenance fields are fixed so that the rendered report is reproducible.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from lcdbench.metrics import lcd_metrics
from lcdbench.result import SCHEMA_VERSION, Result

HERE = Path(__file__).resolve().parent
OUT = HERE / "golden_runs"


def _arrays(rng: np.random.Generator, quality: float, n: int = 40) -> dict[str, np.ndarray]:
    correct = rng.random(n) < quality
    score = rng.normal(0, 1, n) + 1.5 * correct
    return {
        "sequence": np.array(["00"] * n),
        "query_index": np.arange(n, dtype=np.int64),
        "pred_ref": np.arange(n, dtype=np.int64),
        "score": score,
        "correct": correct,
        "has_true_match": np.ones(n, dtype=bool),
    }


def main() -> None:
    shutil.rmtree(OUT, ignore_errors=True)
    quality = {"sad": 0.5, "mix": 0.8}
    for d, q in quality.items():
        for p, hardness in (("T1_R1", 0.0), ("T10_R1.5", 0.3)):
            for seed in (0, 1):
                rng = np.random.default_rng([seed, len(d), int(hardness * 10)])
                arrays = _arrays(rng, q - hardness)
                m = lcd_metrics(arrays["score"], arrays["correct"], arrays["has_true_match"])
                info = {
                    "schema_version": SCHEMA_VERSION, "lcdbench_version": "0.1.0",
                    "created_utc": f"2026-01-0{seed + 1}T00:00:00+00:00",
                    "machine": {"node": "golden-host", "machine": "x86_64", "cpu_count": 2, "python": "3.11.7"},
                    "versions": {"lcdbench": "0.1.0", "numpy": "2.0"}, "git_commit": "0000000",
                    "descriptor": d, "protocol": p, "matcher": "seqslam", "dataset": "sim", "simulated": True,
                    "sequences": ["00"], "n_frames": {"00": 40}, "seed": seed,
                    "command": "lcdbench bench --descriptors sad,mix --protocols T1_R1,T10_R1.5 --seeds 2",
                }
                timings = {"mapping_ms_per_frame": 5.0 + seed, "descriptor_ms_per_frame": {"sad": 0.1, "mix": 2.0}[d],
                           "matching_ms_total": 10.0, "maps_from_cache": False}
                Result(info, m, {"00": m}, timings, arrays).save(OUT / f"{d}__{p}__seqslam__seed{seed}")


if __name__ == "__main__":
    main()
