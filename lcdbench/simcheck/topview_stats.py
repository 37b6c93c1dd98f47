"""Top-view statistics of local maps, to compare simulated scans with real KITTI ones.

A local map is built the way the benchmark builds them (lcdbench.mapping.extract_maps, default
MapSpec and mapper, no cache) from a few consecutive scans, and its top view (uint8, 0 = empty ..
255 = the whole column filled) is cut at the last scan's pose. Per top view:

- occupied: share of pixels > 0;
- hist: shares of the occupied pixels' values in the bins TOPVIEW_BINS (faint: ground and low
  things, bright: walls, poles, trunks);
- edges: share of horizontally or vertically adjacent pixel pairs where one is occupied and the
  other is not (outline length per pixel: thin lines and texture score high, large empty or full
  areas low).

Also per scan: the share of points in the reflectance bins REFL_BINS.
"""

from __future__ import annotations

from ..hashing import bytes_digest
from pathlib import Path

import numpy as np

from ..frames import Sequence, pose_xy_yaw

TOPVIEW_BINS = (1, 32, 64, 96, 128, 192, 256)
REFL_BINS = (0.0, 0.05, 0.1, 0.2, 0.3, 0.45, 1.0)
#: The real scans of ../shared/kitti (sequence 00): two pairs of consecutive frames.
KITTI_PAIRS = ((94, 95), (198, 199))
#: Simulated views compared with them (spread evenly over a sequence).
SIM_VIEWS = 8


class FrameList(Sequence):
    """A few frames held in memory (scans and sensor-to-world poses), as a Sequence."""

    def __init__(self, seq_id: str, scans: list[np.ndarray], poses: np.ndarray) -> None:
        self.id = seq_id
        self._scans = [np.asarray(s, np.float32) for s in scans]
        self._poses = np.asarray(poses, np.float64)

    @property
    def poses(self) -> np.ndarray:
        return self._poses

    @property
    def times(self) -> np.ndarray:
        return np.arange(len(self._scans)) * 0.1

    def points(self, i: int) -> np.ndarray:
        return self._scans[i]

    def identity(self) -> str:
        return "frames-" + bytes_digest(self._poses.tobytes(), *(s.tobytes() for s in self._scans))


def top_view_of(frames: Sequence) -> np.ndarray:
    """The top view (H, W) uint8 at the last frame's pose of a local map of all `frames`."""
    from ..maps import MapSpec
    from ..mapping.build import extract_maps

    maps = extract_maps(frames, {"ref": pose_xy_yaw(frames.poses)}, MapSpec(), ("top_view",), cache=False)
    return maps["ref"].top_view[-1]


def top_view_stats(tv: np.ndarray) -> dict[str, float | list[float]]:
    """occupied, hist and edges of one top view (see the module doc)."""
    occ = np.asarray(tv) > 0
    vals = np.asarray(tv)[occ]
    hist = np.histogram(vals, bins=TOPVIEW_BINS)[0] / max(len(vals), 1)
    pairs = occ[:, 1:].size + occ[1:, :].size
    edges = (np.count_nonzero(occ[:, 1:] != occ[:, :-1]) + np.count_nonzero(occ[1:, :] != occ[:-1, :])) / pairs
    return {"occupied": float(occ.mean()), "hist": [float(v) for v in hist], "edges": float(edges)}


def reflectance_hist(points: np.ndarray) -> list[float]:
    """Shares of a scan's points in the reflectance bins REFL_BINS."""
    r = np.asarray(points)[:, 3]
    return [float(v) for v in np.histogram(np.clip(r, 0.0, 0.999), bins=REFL_BINS)[0] / max(len(r), 1)]


def kitti_frames(root: str | Path) -> list[FrameList]:
    """The real scan pairs of KITTI_PAIRS under a KITTI-layout root holding
    sequences/00/velodyne/*.bin, poses/00.txt and calib/calib_00-02.txt (or sequences/00/calib.txt)."""
    from ..datasets.kitti import camera_to_lidar, read_bin, read_calib, read_poses
    from ..errors import DataError

    root = Path(root)
    calib = root / "calib" / "calib_00-02.txt"
    if not calib.is_file():
        calib = root / "sequences" / "00" / "calib.txt"
    if not calib.is_file():
        raise DataError(f"{root}: no calib/calib_00-02.txt or sequences/00/calib.txt")
    cam = read_poses(root / "poses" / "00.txt")
    tr = read_calib(calib)["Tr"]
    out = []
    for pair in KITTI_PAIRS:
        scans = [read_bin(root / "sequences" / "00" / "velodyne" / f"{f:06d}.bin")[0] for f in pair]
        out.append(FrameList(f"kitti00:{pair[-1]}", scans, camera_to_lidar(cam[list(pair)], tr)))
    return out


def sim_frames(seq_id: str, ends: list[int], k: int = 2) -> list[FrameList]:
    """Runs of k consecutive simulated frames ending at each of `ends` (SIMULATED)."""
    from ..datasets.sim import SimDataset

    seq = SimDataset().open(seq_id)
    return [FrameList(f"sim{seq_id}:{e}", [seq.points(i) for i in range(e - k + 1, e + 1)],
                      seq.poses[e - k + 1:e + 1]) for e in ends]


def summarize(runs: list[FrameList]) -> dict[str, float | list[float]]:
    """Mean top-view statistics and reflectance histogram over several runs of frames."""
    tvs = [top_view_stats(top_view_of(r)) for r in runs]
    refl = [reflectance_hist(r.points(len(r) - 1)) for r in runs]
    return {"views": len(runs), "occupied": float(np.mean([t["occupied"] for t in tvs])),
            "edges": float(np.mean([t["edges"] for t in tvs])),
            "hist": [float(v) for v in np.mean([t["hist"] for t in tvs], axis=0)],
            "refl": [float(v) for v in np.mean(refl, axis=0)],
            "points": float(np.mean([len(r.points(len(r) - 1)) for r in runs]))}


def markdown_table(rows: list[tuple[str, dict]]) -> str:
    """A markdown table of named summarize() results."""
    hb = " / ".join(f"{a}-{b - 1}" for a, b in zip(TOPVIEW_BINS[:-1], TOPVIEW_BINS[1:]))
    rb = " / ".join(f"{a:g}-{b:g}" for a, b in zip(REFL_BINS[:-1], REFL_BINS[1:]))
    out = [f"| maps | views | occupied | edges | top-view values {hb} | points a scan | reflectance {rb} |",
           "| --- | ---: | ---: | ---: | --- | ---: | --- |"]
    for name, s in rows:
        out.append(f"| {name} | {s['views']} | {s['occupied']:.3f} | {s['edges']:.3f} | "
                   + " / ".join(f"{v:.2f}" for v in s["hist"]) + f" | {s['points']:.0f} | "
                   + " / ".join(f"{v:.2f}" for v in s["refl"]) + " |")
    return "\n".join(out)
