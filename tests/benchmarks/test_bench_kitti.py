"""KITTI reader benchmark: ms to read one velodyne scan (the real 000094.bin where
../shared/kitti is present, else a simulated scan written in the KITTI layout)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from lcdbench.datasets.kitti import KittiDataset, write_sequence
from lcdbench.datasets.sim import SimDataset

KITTI = Path(__file__).resolve().parents[2].parent / "shared" / "kitti"


def test_kitti_scan_read(benchmark, tmp_path: Path) -> None:
    write_sequence(tmp_path, "00", SimDataset("frames=1").open("09"), show_progress=False)
    real = KITTI / "sequences/00/velodyne/000094.bin"
    if real.exists():
        target = tmp_path / "sequences/00/velodyne/000000.bin"
        target.unlink()
        os.symlink(real, target)
    seq = KittiDataset(str(tmp_path)).open("00")
    pts = benchmark(seq.points, 0)
    assert pts.dtype == np.float32 and len(pts) > 50_000
