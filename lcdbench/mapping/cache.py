"""The map cache: one compact .npz per (sequence, mapper conf, MapSpec, viewpoint set).

An entry holds every map input (top views as uint8, voxels bit-packed with np.packbits, points as
int8 cell keys relative to each frame's sensor cell, stored by column), so a later descriptor that needs another
input still hits it. Points are always rebuilt from the stored integer keys by the same function,
so a cold and a warm run return identical arrays. Entries are written atomically (temporary file
and rename: concurrent runs never see half a file); a corrupt or partial entry (unreadable zip,
missing keys, wrong shapes or dtypes, checksum or key mismatch) is logged and rebuilt.
The extra headings of a rotation search are entries of their own without cells (`cell_rel`
empty): their points come from the cells of the base set, turned to their heading.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..frames import hash_arrays
from ..hashing import digest
from ..maps import MapBatch, MapSpec
from ..storage import atomic_savez, cache_dir
from .extract import to_view_frame, view_base

log = logging.getLogger(__name__)

#: Bump when anything changes what the mapper or the extraction computes.
MAPS_VERSION = 2

_ARRAYS = ("top_view", "voxels_packed", "cell_rel", "cell_offsets", "anchors", "sensor_z", "viewpoints")
#: The stored arrays each input is made from (viewpoints are always read, to check them).
_NEEDS = {
    "top_view": ("top_view",),
    "voxels": ("voxels_packed",),
    "points": ("cell_rel", "cell_offsets", "anchors", "sensor_z"),
}


def maps_dir() -> Path:
    """Folder of the map cache entries."""
    return cache_dir() / "maps"


def entry_meta(sequence_identity: str, conf: dict[str, Any], spec: MapSpec, viewpoints: np.ndarray,
               frame: str = "heading", cells: bool = True) -> dict[str, Any]:
    """Everything that determines one viewpoint set's maps, as plain data. The map frame and
    a cell-less entry (the extra headings of a rotation search, which share the cells of their
    base set) enter only when not the default, so default entries keep their keys."""
    meta = {
        "maps_version": MAPS_VERSION,
        "sequence": sequence_identity,
        "mapper": {k: list(v) if isinstance(v, tuple) else v for k, v in sorted(conf.items())},
        "spec": {k: list(v) if isinstance(v, tuple) else v for k, v in spec.to_dict().items()},
        "viewpoints": hash_arrays(np.asarray(viewpoints, np.float64)),
    }
    if frame != "heading":
        meta["frame"] = frame
    if not cells:
        meta["cells"] = False
    return meta


def entry_key(meta: dict[str, Any]) -> str:
    """The cache key (hex) of an entry's meta."""
    return digest(meta, 32)


@dataclass
class ViewMaps:
    """The maps of one viewpoint set as stored: n frames, m occupied cells in all. Read from the
    cache, only the arrays the requested inputs need are loaded (the others are None)."""

    top_view: np.ndarray | None  # (n, H, W) uint8
    voxels_packed: np.ndarray | None  # (n, ceil(X*Y*Z / 8)) uint8
    cell_rel: np.ndarray | None  # (3, m) int8/16: cell key minus the frame's anchor, by column
    cell_offsets: np.ndarray | None  # (n + 1,) int64
    anchors: np.ndarray | None  # (n, 3) int64: the sensor's cell key of each frame
    sensor_z: np.ndarray | None  # (n,) float64: the true pose's sensor height
    viewpoints: np.ndarray  # (n, 3) float64

    def checksums(self) -> dict[str, str]:
        """Digest of each array."""
        return {k: hash_arrays(getattr(self, k)) for k in _ARRAYS}

    def to_batch(self, inputs: tuple[str, ...], spec: MapSpec, res: float) -> MapBatch:
        """A MapBatch with the requested inputs."""
        out = MapBatch()
        n = self.viewpoints.shape[0]
        if "top_view" in inputs:
            out.top_view = self.top_view
        if "voxels" in inputs:
            bits = int(np.prod(spec.voxel_shape))
            out.voxels = np.unpackbits(self.voxels_packed, axis=1, count=bits).view(bool).reshape(n, *spec.voxel_shape)
        if "points" in inputs:
            out.points = cells_to_points(self.cell_rel, self.cell_offsets, self.anchors, self.sensor_z, self.viewpoints, res)
            out.points_offsets = self.cell_offsets.copy()
        return out


def cells_to_points(rel: np.ndarray, offsets: np.ndarray, anchors: np.ndarray, sensor_z: np.ndarray,
                    viewpoints: np.ndarray, res: float) -> np.ndarray:
    """Cell centres (m, 3) float32 in each frame's viewpoint frame, from stored cell keys rel (3, m)."""
    counts = np.diff(offsets)
    base = np.repeat(view_base(anchors, res, viewpoints, sensor_z), counts, axis=0)
    cos = np.repeat(np.cos(viewpoints[:, 2]).astype(np.float32), counts)
    sin = np.repeat(np.sin(viewpoints[:, 2]).astype(np.float32), counts)
    x, y, z = to_view_frame(rel.T, res, base, cos, sin)
    return np.stack([x, y, z], axis=1)


def save_entry(path: Path, meta: dict[str, Any], maps: ViewMaps) -> None:
    """Write an entry atomically (all arrays, the meta and a checksum per array)."""
    arrays = {k: getattr(maps, k) for k in _ARRAYS}
    atomic_savez(path, meta=np.array(json.dumps(meta, sort_keys=True)),
                 checksums=np.array(json.dumps(maps.checksums(), sort_keys=True)), **arrays)


def load_entry(path: Path, meta: dict[str, Any], spec: MapSpec, viewpoints: np.ndarray,
               inputs: tuple[str, ...] = tuple(_NEEDS)) -> ViewMaps | None:
    """The arrays of the entry at `path` that `inputs` need, when present and sound; None when
    absent; a corrupt one is logged and None returned (the caller rebuilds it and replaces the
    file atomically)."""
    if not path.exists():
        return None
    try:
        maps = _read(path, meta, spec, np.asarray(viewpoints, np.float64), inputs)
    except Exception as e:  # any failure to read means the entry cannot be trusted
        log.warning("map cache entry %s is corrupt (%s); rebuilding it", path, e)
        return None
    log.info("map cache hit: %s", path)
    return maps


class _Corrupt(Exception):
    pass


def _read(path: Path, meta: dict[str, Any], spec: MapSpec, viewpoints: np.ndarray,
          inputs: tuple[str, ...]) -> ViewMaps:
    wanted = ["viewpoints"] + [a for i in _NEEDS if i in inputs for a in _NEEDS[i]]
    with np.load(path, allow_pickle=False) as z:
        names = set(z.files)
        want = set(_ARRAYS) | {"meta", "checksums"}
        if names != want:
            raise _Corrupt(f"keys {sorted(names)} instead of {sorted(want)}")
        if json.loads(str(z["meta"])) != json.loads(json.dumps(meta, sort_keys=True)):
            raise _Corrupt("its key does not match its contents")
        sums = json.loads(str(z["checksums"]))
        arrays = {k: z[k] for k in wanted}  # the zip's CRC is checked on each read
    for k, a in arrays.items():
        if hash_arrays(a) != sums.get(k):
            raise _Corrupt(f"checksum mismatch in {k}")
    n = viewpoints.shape[0]
    H, W = spec.top_view_shape
    nbytes = (int(np.prod(spec.voxel_shape)) + 7) // 8
    shapes = {
        "viewpoints": ((n, 3), "f8"),
        "top_view": ((n, H, W), "u1"),
        "voxels_packed": ((n, nbytes), "u1"),
        "cell_offsets": ((n + 1,), "i8"),
        "anchors": ((n, 3), "i8"),
        "sensor_z": ((n,), "f8"),
    }
    for k, a in arrays.items():
        if k == "cell_rel":
            if a.ndim != 2 or a.shape[0] != 3 or a.dtype.kind != "i":
                raise _Corrupt(f"cell_rel has shape {a.shape} and dtype {a.dtype}")
        elif a.shape != shapes[k][0] or a.dtype != np.dtype(shapes[k][1]):
            raise _Corrupt(f"{k} has shape {a.shape} and dtype {a.dtype}, expected {shapes[k][0]} {shapes[k][1]}")
    if not np.array_equal(arrays["viewpoints"], viewpoints):
        raise _Corrupt("its viewpoints differ from the requested ones")
    if "cell_rel" in arrays:
        off = arrays["cell_offsets"]
        if off[0] != 0 or off[-1] != arrays["cell_rel"].shape[1] or (np.diff(off) < 0).any():
            raise _Corrupt("bad cell_offsets")
    return ViewMaps(**{k: arrays.get(k) for k in _ARRAYS})
