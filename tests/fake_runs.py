"""Small fake run folders for the report tests: a square route driven twice per sequence, the
protocols' true viewpoints, synthetic scores (correct with a probability set per descriptor),
metrics from lcdbench.metrics (the dict shape; or the old float shape, `old=True`), seeded, so every figure and table of a report has data."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np

from lcdbench.metrics import lcd_metrics
from lcdbench.protocol import load_protocol
from lcdbench.result import SCHEMA_VERSION, Result

SIDE = 15
LAP = 4 * SIDE
N = 2 * LAP
QUALITY = {"sad": 0.55, "2d": 0.6, "mix": 0.8, "scancontext": 0.7}


def route(n: int = N) -> np.ndarray:
    """A square of side SIDE m, one frame a metre, driven n frames (x, y, yaw)."""
    s = np.arange(n) % LAP
    leg, t = s // SIDE, (s % SIDE).astype(float)
    x = np.select([leg == 0, leg == 1, leg == 2, leg == 3], [t, SIDE, SIDE - t, 0.0])
    y = np.select([leg == 0, leg == 1, leg == 2, leg == 3], [0.0, t, SIDE, SIDE - t])
    return np.stack([x, y, leg * np.pi / 2], axis=1)


def field_metrics(base: dict[str, Any], seed: int, old: bool) -> dict[str, Any]:
    """`base` (lcd_metrics, the dict shape) with made-up deterministic Recall@N (the fake runs
    rank no references), or in the old float shape without the field's metrics (`old`)."""
    m = dict(base)
    if old:
        for k in ("max_f1", "average_precision"):
            m[k] = m[k]["paper"] if isinstance(m[k], dict) else m[k]
        m.pop("extended_precision", None)
        m.pop("recall_at_n", None)
        return m
    top1 = m["n_correct"] / m["n_true"] if m["n_true"] else 0.0
    m["recall_at_n"] = {"1": top1, "5": min(1.0, top1 + 0.1), "10": min(1.0, top1 + 0.15 + 0.01 * seed),
                        "25": min(1.0, top1 + 0.2)}
    return m


def save_run(root: Path, descriptor: str, protocol: str, seed: int, matcher: str = "seqslam",
             sequences: tuple[str, ...] = ("00", "10"), old: bool = False, dataset: str = "sim",
             descriptor_conf: dict[str, Any] | None = None) -> Path:
    """One fake run folder under `root` (`descriptor_conf` e.g. {"weights": "untrained"});
    returns it."""
    p = load_protocol(protocol).with_seed(seed)
    q = QUALITY.get(descriptor, 0.6) + (0.05 if matcher == "seqslam" else 0) - 0.2 * p.heading_rad
    rng = np.random.default_rng([seed, len(descriptor), len(matcher), int(100 * p.heading_rad), len(protocol)])
    arrays: dict[str, list[np.ndarray]] = {k: [] for k in ("sequence", "query_index", "pred_ref", "score", "correct",
                                                         "has_true_match", "query_viewpoint", "true_xy_yaw")}
    per_seq = {}
    for s in sequences:
        true = route()
        vp = p.query_viewpoints(true, s)
        has_true = np.asarray(p.true_matches(true), bool)
        allowed = p.candidates(N)
        has_cand = np.ones(N, bool) if allowed is None else np.asarray(allowed).any(axis=1)
        correct = (rng.random(N) < q) & has_true & has_cand
        pred = np.where(has_cand, np.maximum(np.arange(N) - LAP, 0), -1)
        score = rng.normal(0, 1, N) + 1.5 * correct
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            per_seq[s] = field_metrics(lcd_metrics(score, correct, has_true, has_cand), seed, old)
        for k, v in (("sequence", np.array([s] * N)), ("query_index", np.arange(N)), ("pred_ref", pred),
                     ("score", score), ("correct", correct), ("has_true_match", has_true),
                     ("query_viewpoint", vp), ("true_xy_yaw", true)):
            arrays[k].append(v)
    a = {k: np.concatenate(v) for k, v in arrays.items()}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        metrics = field_metrics(lcd_metrics(a["score"], a["correct"], a["has_true_match"], a["pred_ref"] >= 0), seed,
                                old)
    config = {"descriptor": descriptor, "protocol": p.to_dict(), "dataset": dataset, "sequences": list(sequences),
              "matcher": matcher, "descriptor_conf": descriptor_conf or {}, "matcher_conf": {}, "mapper_conf": {}, "frames": N,
              "rotations": 1}
    info = {"schema_version": SCHEMA_VERSION, "lcdbench_version": "0.1.0",
            "created_utc": f"2026-01-0{seed + 1}T00:00:00+00:00",
            "machine": {"node": "h", "machine": "x86_64", "cpu_count": 2, "python": "3.11", "cpu_model": "Test CPU"},
            "versions": {"lcdbench": "0.1.0"}, "git_commit": "0", "descriptor": descriptor, "protocol": protocol,
            "matcher": matcher, "dataset": dataset, "simulated": dataset == "sim", "sequences": list(sequences),
            "n_frames": {s: N for s in sequences}, "seed": seed, "config": config, "rotations": 1,
            "map_frame": "heading", "fingerprint_fields": {"config": config},
            "command": "lcdbench bench --descriptors sad,2d,mix,scancontext --protocols paper,revisit"}
    timings = {"mapping_ms_per_frame": 2.0 + seed, "descriptor_ms_per_frame": 1.0 + len(descriptor) / 10,
               "matching_ms_total": 60.0, "stages_cached": [], "threads": 2, "describe_batch": 256}
    tag = "__" + "_".join(f"{k}-{v}" for k, v in sorted(descriptor_conf.items())) if descriptor_conf else ""
    folder = root / f"{descriptor}__{protocol}__{matcher}__seed{seed}{tag}"
    Result(info, metrics, per_seq, timings, a).save(folder)
    return folder


def make_grid(root: Path, descriptors: tuple[str, ...] = ("sad", "2d", "mix", "scancontext"),
              protocols: tuple[str, ...] = ("T1_R1", "T10_R1.5", "revisit"), seeds: int = 2,
              matchers: tuple[str, ...] = ("seqslam", "nearest"), old: tuple[str, ...] = ()) -> Path:
    """A grid of fake runs (noise-free protocols get one seed); descriptors in `old` store the
    old float shape of the metrics. Returns `root`."""
    for d in descriptors:
        for p in protocols:
            for m in matchers:
                for seed in range(seeds if load_protocol(p).is_noisy else 1):
                    save_run(root, d, p, seed, m, old=d in old)
    return root
