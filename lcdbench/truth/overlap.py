"""The overlap rule of OverlapNet (Chen et al., "OverlapNet: Loop Closing for LiDAR-based SLAM",
RSS 2020), as lcdbench computes it.

Each scan is projected into a range image (`BeamModel`: rows x columns over the sensor's field of
view, points beyond `max_range_m` dropped, the nearest point of a pixel kept). The overlap of a
query q with a reference r is the share of pixels at which r's visible points, moved into q's
frame by the relative true pose T_q^-1 T_r and projected into q's range image, reproduce q's range
within the tolerance (|r_q(u, v) - r'_r(u, v)| < tolerance_m, OverlapNet's 1 m), out of the smaller
of the two images' valid pixel counts (the paper's normalisation): 1 for a scan with itself, 0
for scans of places farther apart than the range. A pair is a loop when overlap >= threshold.

Beam models: recorded data (KITTI and any other) uses OverlapNet's image of KITTI's HDL-64E
(+3 to -25 degrees, 64 x 900, 50 m); the simulator's sequences use the simulated HDL-64E's field
of view (lcdbench/sim/config.py, +2 to -24.8 degrees) at the same 64 x 900 and 50 m.

Overlaps are computed only for the pairs a protocol asks for (candidates within a stated
distance) and cached under the cache root's `truth/` folder, keyed on the sequence's identity,
its poses, the pairs, the beam model and the tolerance.
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

#: Bump when the overlap computation changes (invalidates the cache).
OVERLAP_VERSION = 1
#: Reference scans whose visible points are kept in memory while a sequence's pairs are computed.
_LRU_FRAMES = 96


@dataclass(frozen=True)
class BeamModel:
    """A range image: `rows` x `cols` pixels over elevations fov_down_deg..fov_up_deg and all
    azimuths, ranges in (0, max_range_m)."""

    name: str
    fov_up_deg: float
    fov_down_deg: float
    rows: int = 64
    cols: int = 900
    max_range_m: float = 50.0

    def as_dict(self) -> dict:
        """Plain-data form (cache keys, result notes)."""
        return asdict(self)


#: OverlapNet's range image of KITTI's HDL-64E (their range_projection defaults).
KITTI_HDL64E = BeamModel("kitti-hdl64e", 3.0, -25.0, 64, 900, 50.0)


def beam_model_of(seq: Any) -> BeamModel:
    """The beam model of a sequence: the simulator's sensor where the sequence (or one it wraps,
    via `.base`) is simulated, else KITTI_HDL64E."""
    s = seq
    while s is not None:
        sensor = getattr(s, "sensor", None)
        if sensor is not None and hasattr(sensor, "upper_deg") and hasattr(sensor, "lower_deg"):
            return BeamModel("sim-hdl64e", float(sensor.upper_deg[0]), float(sensor.lower_deg[1]),
                             KITTI_HDL64E.rows, KITTI_HDL64E.cols, KITTI_HDL64E.max_range_m)
        s = getattr(s, "base", None)
    return KITTI_HDL64E


def range_image(points: np.ndarray, model: BeamModel, transform: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The range image (rows, cols) float32 (-1: empty) of points (m, >=3), moved first by the
    4x4 `transform` when given, and the visible points (k, 3) float64 (one per valid pixel)."""
    from ._overlap_kernel import project

    T = np.eye(4) if transform is None else np.asarray(transform, np.float64)
    img = np.full((model.rows, model.cols), -1.0, np.float32)
    vert = np.zeros((model.rows, model.cols, 3), np.float64)
    pts = np.ascontiguousarray(np.asarray(points)[:, :3], dtype=np.float64)
    project(pts, np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]), np.radians(model.fov_up_deg),
            np.radians(model.fov_down_deg), float(model.max_range_m), img, vert)
    return img, vert[img > 0]


def image_overlap(img_q: np.ndarray, img_r: np.ndarray, tolerance_m: float) -> float:
    """Overlap of two range images of the same frame (see the module doc)."""
    vq, vr = img_q > 0, img_r > 0
    den = min(int(vq.sum()), int(vr.sum()))
    if den == 0:
        return 0.0
    both = vq & vr
    return float(np.count_nonzero(np.abs(img_q[both] - img_r[both]) < tolerance_m)) / den


def pair_overlaps(points_of: Callable[[int], np.ndarray], poses: np.ndarray, pairs: np.ndarray, model: BeamModel,
                  tolerance_m: float) -> np.ndarray:
    """Overlap (k,) of every (query, reference) row of `pairs`; `points_of(i)` gives frame i's
    points in its sensor frame, `poses` (n, 4, 4) sensor-to-world."""
    poses = np.asarray(poses, np.float64)
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    out = np.zeros(len(pairs), np.float64)
    visible: OrderedDict[int, np.ndarray] = OrderedDict()

    def visible_points(i: int) -> np.ndarray:
        if i in visible:
            visible.move_to_end(i)
            return visible[i]
        visible[i] = range_image(points_of(i), model)[1]
        if len(visible) > _LRU_FRAMES:
            visible.popitem(last=False)
        return visible[i]

    for q in np.unique(pairs[:, 0]):
        rows = np.nonzero(pairs[:, 0] == q)[0]
        img_q = range_image(points_of(int(q)), model)[0]
        inv_q = np.linalg.inv(poses[q])
        for k in rows:
            r = int(pairs[k, 1])
            img_r = range_image(visible_points(r), model, inv_q @ poses[r])[0]
            out[k] = image_overlap(img_q, img_r, tolerance_m)
    return out


def cached_pair_overlaps(seq: Any, pairs: np.ndarray, model: BeamModel, tolerance_m: float) -> np.ndarray:
    """pair_overlaps over a sequence's scans, read from / written to the cache (`truth/`)."""
    from ..frames import hash_arrays
    from ..hashing import digest
    from ..storage import atomic_savez, cache_dir

    pairs = np.ascontiguousarray(np.asarray(pairs, np.int64).reshape(-1, 2))
    poses = np.asarray(seq.poses, np.float64)
    key = digest({"version": OVERLAP_VERSION, "sequence": seq.identity(), "poses": hash_arrays(poses),
                  "pairs": hash_arrays(pairs), "model": model.as_dict(), "tolerance_m": float(tolerance_m)}, 32)
    path = cache_dir() / "truth" / f"overlap-{key}.npz"
    if path.is_file():
        try:
            with np.load(path, allow_pickle=False) as z:
                ov = np.asarray(z["overlap"], np.float64)
            if ov.shape == (len(pairs),):
                return ov
        except (OSError, ValueError, KeyError) as e:
            log.warning("%s: unreadable overlap cache entry (%s); computing again", path, e)
    log.info("overlap of %d pairs of sequence %s (%s)", len(pairs), getattr(seq, "id", "?"), model.name)
    ov = pair_overlaps(seq.points, poses, pairs, model, tolerance_m)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_savez(path, overlap=ov)
    return ov
