"""The loop pairs of a GroundTruth as CSV, one row per pair: protocol, sequence, query, reference (frame
indices, the query later), distance_m (in the rule's dims), overlap (empty under the distance
rule), heading_diff_deg and reverse (0/1)."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from .ground_truth import GroundTruth
from .stats import heading_difference

COLUMNS = ("protocol", "sequence", "query", "reference", "distance_m", "overlap", "heading_diff_deg", "reverse")


def pairs_rows(protocol: str, sequence: str, gt: GroundTruth, poses: np.ndarray) -> list[tuple]:
    """The CSV rows of one sequence under one protocol (without the header)."""
    poses = np.asarray(poses, np.float64)
    yaw = np.arctan2(poses[:, 1, 0], poses[:, 0, 0])
    h = np.degrees(heading_difference(yaw, gt.pairs[:, 0], gt.pairs[:, 1]))
    return [(protocol, sequence, int(q), int(r), f"{d:.3f}", "" if np.isnan(o) else f"{o:.4f}", f"{hd:.1f}", int(hd > 90.0))
            for (q, r), d, o, hd in zip(gt.pairs, gt.distance_m, gt.overlap, h)]


def write_pairs_csv(path: str | Path, rows: list[tuple]) -> None:
    """Write rows (pairs_rows of every sequence) with the header, atomically."""
    from ..storage import atomic_write_bytes

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    w.writerows(rows)
    atomic_write_bytes(path, buf.getvalue().encode())


def read_pairs_csv(path: str | Path) -> dict[tuple[str, str], np.ndarray]:
    """The (query, reference) pairs (k, 2) per (protocol, sequence) of a pairs CSV."""
    out: dict[tuple[str, str], list[tuple[int, int]]] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            out.setdefault((row["protocol"], row["sequence"]), []).append((int(row["query"]), int(row["reference"])))
    return {s: np.array(p, np.int64).reshape(-1, 2) for s, p in out.items()}
