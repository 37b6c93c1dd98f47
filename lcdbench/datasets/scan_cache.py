"""The scan cache: simulated scans kept on disk, one small .npz per frame, so that a second
protocol, mapper setting or descriptor never simulates the same frame again.

An entry is `scans/<sequence key>/<frame>.npz` under the cache root (`lcdbench.storage.cache_dir`)
holding the frame's points exactly as the simulator returned them (stored, not compressed: the
scan's float32 noise does not compress, and reading stays a copy) and its meta. The sequence key
hashes everything that determines the scans: the simulator version (`SIM_VERSION`), the world
recipe, the scenario parameters except the frame count (so `sim:frames=N` shares the entries of
the full sequence, whose first N frames are the same bytes), the sensor and the noise seed (not
the simulator's code: `tests/test_sim_sources.py` makes a code change come with a new
`SIM_VERSION`, see CONTRIBUTING.md, "Changing the simulator"); the meta adds the frame index, a digest of its pose and its time since the first frame (the clock
of the world's moving objects). A scan taken at another pose at a frame's time (a viewpoint
protocol's query scan, `SimSequence.points_at`) is `<frame>-<pose digest>.npz` beside it. Entries are written atomically (temporary
file and rename, so a concurrent reader never sees half a file); one that cannot be read back
(unreadable zip, CRC error, wrong keys, meta or dtype) is logged in one line and simulated again.

`LCDBENCH_SCAN_CACHE=0` turns the cache off. An HDL-64E scan of the embedded simulator is about
1.8 MB (tests/benchmarks/test_bench_scan_cache.py reports it); the three test sequences (2000
frames) take about 3.7 GB.
"""

from __future__ import annotations

import io
import json
import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..frames import hash_arrays
from ..hashing import digest
from ..storage import atomic_write_bytes, cache_dir

log = logging.getLogger(__name__)

#: Bump when the layout of an entry changes.
SCAN_CACHE_FORMAT = 1
#: Environment variable that turns the cache off when "0".
ENV_SWITCH = "LCDBENCH_SCAN_CACHE"


def enabled() -> bool:
    """Whether scans are cached (LCDBENCH_SCAN_CACHE is not "0")."""
    return os.environ.get(ENV_SWITCH, "1").strip() != "0"


def scans_dir() -> Path:
    """Folder of the scan cache."""
    return cache_dir() / "scans"


def sequence_meta(scenario: Any, sensor: Any) -> dict[str, Any]:
    """Everything that determines a simulated sequence's scans, as plain data (frame count aside)."""
    from ..sim import config as C

    params = {k: v for k, v in scenario.params.items() if k != "frames"}
    return json.loads(json.dumps({
        "format": SCAN_CACHE_FORMAT,
        "sim_version": C.SIM_VERSION,
        "world": scenario.world_key,
        "params": params,
        "sensor": sensor.as_dict(),
        "noise_seed": int(scenario.noise_seed),
    }, sort_keys=True, default=str))


def entry_path(seq_meta: dict[str, Any], frame: int, pose: np.ndarray | None = None) -> Path:
    """Where frame `frame` of the sequence with meta `seq_meta` is stored; with `pose`, the scan
    taken at that pose at the frame's time (a perturbed viewpoint's), beside the frame's own."""
    key = digest(seq_meta, 32)
    if pose is None:
        return scans_dir() / key / f"{frame:06d}.npz"
    return scans_dir() / key / f"{frame:06d}-{hash_arrays(np.asarray(pose, np.float64))[:16]}.npz"


def _frame_meta(seq_meta: dict[str, Any], frame: int, pose: np.ndarray, clock: float) -> str:
    return json.dumps({**seq_meta, "frame": frame, "pose": hash_arrays(np.asarray(pose, np.float64)),
                       "clock": repr(float(clock))}, sort_keys=True)


#: Cache folders a write failed in (the warning is given once per process).
_unwritable: set[str] = set()


class _Corrupt(Exception):
    pass


def _read(path: Path, meta: str) -> np.ndarray:
    with np.load(path, allow_pickle=False) as z:
        if set(z.files) != {"points", "meta"}:
            raise _Corrupt(f"keys {sorted(z.files)} instead of ['meta', 'points']")
        if str(z["meta"]) != meta:
            raise _Corrupt("its key does not match its contents")
        points = z["points"]  # the zip's CRC is checked on reading
    if points.ndim != 2 or points.dtype != np.float32:
        raise _Corrupt(f"points have shape {points.shape} and dtype {points.dtype}")
    return points


def cached_scan(scenario: Any, sensor: Any, frame: int, simulate: Callable[[], np.ndarray],
                pose: np.ndarray | None = None) -> np.ndarray:
    """Scan `frame` of a simulated sequence (its Scenario and SensorConfig): read from the cache,
    or `simulate()`d and stored. With `pose`, the scan taken at that pose at the frame's time
    (an entry of its own, keyed by the pose). A corrupt entry is logged and replaced."""
    if not enabled():
        return simulate()
    seq_meta = sequence_meta(scenario, sensor)
    path = entry_path(seq_meta, frame, pose)
    at = scenario.poses[frame] if pose is None else pose
    meta = _frame_meta(seq_meta, frame, at, scenario.times[frame] - scenario.times[0])
    if path.exists():
        try:
            return _read(path, meta)
        except Exception as e:  # any failure to read means the entry cannot be trusted
            log.warning("scan cache entry %s is corrupt (%s); simulating it again", path, e)
    points = simulate()
    buf = io.BytesIO()
    np.savez(buf, points=points, meta=np.array(meta))
    try:
        # No fsync: a file torn by a crash fails its CRC or shape check and is simulated again.
        atomic_write_bytes(path, buf.getvalue(), fsync=False)
    except OSError as e:  # a full or read-only disk costs the cache, not the run
        if not _unwritable:
            log.warning("scan cache: cannot write %s (%s); going on without storing scans", path, e)
        _unwritable.add(str(path.parent))
    return points
