"""LiDAR odometry as the pose source (`poses=odometry`) when a recording has no ground truth.

The poses come from KISS-ICP (`pip install "lcdbench[odometry]"`), run once over every scan of
the sequence and cached under the lcdbench cache, keyed by the sequence's identity and the
odometry parameters. They are the sensor's poses in its first frame: locally consistent, which
is what the viewpoint protocols need, but they DRIFT, so revisit ground truth derived from them
(which frames are loops) is not ground truth: a run says so in result.json (`dataset_notes`).
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from ..errors import ConfigError, DataError
from ..dataset import Sequence

log = logging.getLogger(__name__)

#: KISS-ICP parameters (one place): range gate in metres; voxel size None = max_range / 100.
ODOMETRY_CONF: dict[str, Any] = {"max_range": 100.0, "min_range": 2.0, "voxel_size": None}
#: Bump when the way odometry poses are computed changes (invalidates the cache).
ODOMETRY_VERSION = 1
GROUND_TRUTH_NOTE = ("poses from LiDAR odometry (KISS-ICP): they drift, so the revisit ground truth "
                     "(has_true_match, correct) derived from them is not ground truth")


def kiss_icp_version() -> str:
    """The installed kiss-icp version; ConfigError naming the extra when it is missing."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("kiss-icp")
    except PackageNotFoundError:
        raise ConfigError('poses=odometry needs KISS-ICP: pip install "lcdbench[odometry]"') from None


def run_kiss_icp(seq: Sequence, n: int, conf: dict[str, Any] | None = None) -> np.ndarray:
    """Sensor-to-first-frame poses (n, 4, 4) of the first n scans of `seq` by KISS-ICP."""
    kiss_icp_version()
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    c = {**ODOMETRY_CONF, **(conf or {})}
    config = KISSConfig()
    config.data.max_range = float(c["max_range"])
    config.data.min_range = float(c["min_range"])
    config.data.deskew = False  # the scans carry no per-point times
    config.mapping.voxel_size = float(c["voxel_size"] or c["max_range"] / 100.0)
    odom = KissICP(config=config)
    out = np.empty((n, 4, 4))
    for i in range(n):
        pts = np.asarray(seq.points(i)[:, :3], dtype=np.float64)
        if len(pts) == 0:
            raise DataError(f"sequence {seq.id}: scan {i} is empty; odometry cannot register it")
        odom.register_frame(pts, np.zeros(len(pts)))
        out[i] = odom.last_pose
    return out


class OdometryPoses:
    """The odometry trajectory of a sequence whose scans are known (`seq.files` or `len(seq)`),
    computed on first use and cached on disk."""

    def __init__(self, seq: Sequence) -> None:
        self.seq = seq
        self.version = kiss_icp_version()

    def notes(self) -> dict[str, Any]:
        """What a run records about these poses."""
        return {"pose_source": f"odometry (KISS-ICP {self.version})", "ground_truth": GROUND_TRUTH_NOTE}

    def poses(self) -> np.ndarray:
        """The poses, from the cache or computed now (one pass over every scan)."""
        from ..hashing import digest
        from ..storage import atomic_savez, cache_dir

        n = len(self.seq)
        key = digest({"seq": self.seq.identity(), "conf": ODOMETRY_CONF, "kiss_icp": self.version,
                      "version": ODOMETRY_VERSION, "n": n}, 24)
        path = cache_dir() / "odometry" / f"{key}.npz"
        if path.exists():
            try:
                with np.load(path, allow_pickle=False) as z:
                    poses = z["poses"]
                if poses.shape == (n, 4, 4) and np.isfinite(poses).all():
                    return poses
            except (OSError, ValueError, KeyError) as e:
                log.warning("%s: unreadable odometry cache entry (%s); recomputing", path, e)
        log.warning("sequence %s: computing LiDAR odometry (KISS-ICP) over %d scans; %s", self.seq.id, n,
                    GROUND_TRUTH_NOTE)
        poses = run_kiss_icp(self.seq, n)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_savez(path, poses=poses)
        return poses
