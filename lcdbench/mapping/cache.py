"""The map cache: one compact .npz per (sequence, mapper conf, MapSpec, viewpoint set).

An entry holds every input (top views as uint8, voxels bit-packed with np.packbits, points as
int16 cell keys relative to each frame's sensor cell), so a later descriptor that needs another
input still hits it. Points are always rebuilt from the stored integer keys by the same function,
so a cold and a warm run return identical arrays. Entries are written atomically (temporary file
and rename: concurrent runs never see half a file); a corrupt or partial entry (unreadable zip,
missing keys, wrong shapes or dtypes, checksum or key mismatch) is logged and rebuilt.
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..frames import hash_arrays
from ..maps import MapBatch, MapSpec
from ..storage import atomic_savez, cache_dir
from .extract import to_view_frame

log = logging.getLogger(__name__)

#: Bump when anything changes what the mapper or the extraction computes.
MAPS_VERSION = 1

_ARRAYS = ("top_view", "voxels_packed", "cell_rel", "cell_offsets", "anchors", "sensor_z", "viewpoints")


def maps_dir() -> Path:
    """Folder of the map cache entries."""
    return cache_dir() / "maps"


def entry_meta(sequence_identity: str, conf: dict[str, Any], spec: MapSpec, viewpoints: np.ndarray) -> dict[str, Any]:
    """Everything that determines one viewpoint set's maps, as plain data."""
    return {
        "maps_version": MAPS_VERSION,
        "sequence": sequence_identity,
        "mapper": {k: list(v) if isinstance(v, tuple) else v for k, v in sorted(conf.items())},
        "spec": {k: list(v) if isinstance(v, tuple) else v for k, v in spec.to_dict().items()},
        "viewpoints": hash_arrays(np.asarray(viewpoints, np.float64)),
    }


def entry_key(meta: dict[str, Any]) -> str:
    """The cache key (hex) of an entry's meta."""
    return hashlib.sha256(json.dumps(meta, sort_keys=True).encode()).hexdigest()[:32]


@dataclass
class ViewMaps:
    """The maps of one viewpoint set as stored: n frames, m occupied cells in all."""

    top_view: np.ndarray  # (n, H, W) uint8
    voxels_packed: np.ndarray  # (n, ceil(X*Y*Z / 8)) uint8
    cell_rel: np.ndarray  # (m, 3) int16: cell key minus the frame's anchor
    cell_offsets: np.ndarray  # (n + 1,) int64
    anchors: np.ndarray  # (n, 3) int64: the sensor's cell key of each frame
    sensor_z: np.ndarray  # (n,) float64
    viewpoints: np.ndarray  # (n, 3) float64

    def checksum(self) -> str:
        """Digest of every array."""
        return hash_arrays(*(getattr(self, k) for k in _ARRAYS))

    def to_batch(self, inputs: tuple[str, ...], spec: MapSpec, res: float) -> MapBatch:
        """A MapBatch with the requested inputs."""
        out = MapBatch()
        n = self.top_view.shape[0]
        if "top_view" in inputs:
            out.top_view = self.top_view
        if "voxels" in inputs:
            bits = int(np.prod(spec.voxel_shape))
            out.voxels = np.unpackbits(self.voxels_packed, axis=1, count=bits).astype(bool).reshape(n, *spec.voxel_shape)
        if "points" in inputs:
            out.points = cells_to_points(self.cell_rel, self.cell_offsets, self.anchors, self.sensor_z, self.viewpoints, res)
            out.points_offsets = self.cell_offsets.copy()
        return out


def cells_to_points(rel: np.ndarray, offsets: np.ndarray, anchors: np.ndarray, sensor_z: np.ndarray,
                    viewpoints: np.ndarray, res: float) -> np.ndarray:
    """Cell centres (m, 3) float32 in each frame's viewpoint frame, from stored cell keys."""
    counts = np.diff(offsets)
    frame = np.repeat(np.arange(len(counts)), counts)
    keys = rel.astype(np.int64) + anchors[frame]
    vp = viewpoints[frame]
    x, y, z = to_view_frame(keys, res, vp[:, 0], vp[:, 1], vp[:, 2], sensor_z[frame])
    return np.stack([x, y, z], axis=1)


def save_entry(path: Path, meta: dict[str, Any], maps: ViewMaps) -> None:
    """Write an entry atomically."""
    arrays = {k: getattr(maps, k) for k in _ARRAYS}
    atomic_savez(path, meta=np.array(json.dumps(meta, sort_keys=True)), checksum=np.array(maps.checksum()), **arrays)


def load_entry(path: Path, meta: dict[str, Any], spec: MapSpec, viewpoints: np.ndarray) -> ViewMaps | None:
    """The entry at `path` when present and sound; None when absent; a corrupt one is logged
    and None returned (the caller rebuilds it and replaces the file atomically)."""
    if not path.exists():
        return None
    try:
        maps = _read(path, meta, spec, np.asarray(viewpoints, np.float64))
    except Exception as e:  # any failure to read means the entry cannot be trusted
        log.warning("map cache entry %s is corrupt (%s); rebuilding it", path, e)
        return None
    log.info("map cache hit: %s", path)
    return maps


class _Corrupt(Exception):
    pass


def _read(path: Path, meta: dict[str, Any], spec: MapSpec, viewpoints: np.ndarray) -> ViewMaps:
    with np.load(path, allow_pickle=False) as z:
        names = set(z.files)
        want = set(_ARRAYS) | {"meta", "checksum"}
        if names != want:
            raise _Corrupt(f"keys {sorted(names)} instead of {sorted(want)}")
        stored_meta = json.loads(str(z["meta"]))
        if stored_meta != json.loads(json.dumps(meta, sort_keys=True)):
            raise _Corrupt("its key does not match its contents")
        checksum = str(z["checksum"])
        maps = ViewMaps(**{k: z[k] for k in _ARRAYS})
    n = viewpoints.shape[0]
    H, W = spec.top_view_shape
    nbytes = (int(np.prod(spec.voxel_shape)) + 7) // 8
    m = maps.cell_rel.shape[0] if maps.cell_rel.ndim == 2 else -1
    checks = [
        (maps.top_view.shape == (n, H, W) and maps.top_view.dtype == np.uint8, "top_view"),
        (maps.voxels_packed.shape == (n, nbytes) and maps.voxels_packed.dtype == np.uint8, "voxels"),
        (maps.cell_rel.ndim == 2 and maps.cell_rel.shape[1] == 3 and maps.cell_rel.dtype.kind == "i", "cell_rel"),
        (maps.cell_offsets.shape == (n + 1,) and maps.cell_offsets.dtype == np.int64, "cell_offsets"),
        (maps.anchors.shape == (n, 3) and maps.anchors.dtype == np.int64, "anchors"),
        (maps.sensor_z.shape == (n,) and maps.sensor_z.dtype == np.float64, "sensor_z"),
        (maps.viewpoints.shape == viewpoints.shape and np.array_equal(maps.viewpoints, viewpoints), "viewpoints"),
    ]
    for ok, what in checks:
        if not ok:
            raise _Corrupt(f"bad {what}")
    off = maps.cell_offsets
    if off[0] != 0 or off[-1] != m or (np.diff(off) < 0).any():
        raise _Corrupt("bad cell_offsets")
    if maps.checksum() != checksum:
        raise _Corrupt("checksum mismatch")
    return maps
