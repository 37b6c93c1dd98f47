"""extract_maps: one pass over a sequence, several viewpoint sets out, each cached on its own."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError
from ..frames import Sequence, TimedSequence, dropped_points
from ..maps import INPUTS, MapBatch, MapSpec
from ..progress import progress
from ..storage import atomic_write_json
from .cache import ViewMaps, entry_key, entry_meta, load_entry, maps_dir, save_entry
from .extract import cut_view
from .localmap import LocalMapper, resolve_conf

log = logging.getLogger(__name__)


def mapper_conf_for(spec: MapSpec, mapper_conf: dict[str, Any] | None) -> dict[str, Any]:
    """The resolved mapper conf, its vertical window widened to hold the spec's z range."""
    conf = resolve_conf(mapper_conf)
    lo, hi = conf["z_window_m"]
    conf["z_window_m"] = (min(lo, float(spec.z_range_m[0])), max(hi, float(spec.z_range_m[1])))
    return conf


def _check_viewpoints(name: str, v: np.ndarray, n: int) -> np.ndarray:
    v = np.ascontiguousarray(v, dtype=np.float64)
    if v.shape != (n, 3):
        raise ConfigError(f"viewpoints {name!r}: expected shape ({n}, 3) (x, y, heading per frame), got {v.shape}")
    if not np.isfinite(v).all():
        raise ConfigError(f"viewpoints {name!r}: non-finite values")
    return v


def extract_maps(sequence: Sequence, viewpoints: dict[str, np.ndarray], spec: MapSpec,
                 inputs: tuple[str, ...], mapper_conf: dict | None = None,
                 cache: bool = True) -> dict[str, MapBatch]:
    """One pass over the sequence; viewpoints: name -> (n, 3) world x, y, heading per frame
    (n = len(sequence)), e.g. {"ref": true_xy_yaw, "query": perturbed}. Returns name -> MapBatch
    holding the requested inputs ('top_view', 'voxels', 'points').

    Each set is cached on its own (lcdbench.mapping.cache); when every set is cached no scan
    is read. Maps are cut at frame i from the local map after inserting scans 0..i, at the
    sensor height of frame i's true pose (see lcdbench.mapping.extract for the layouts).
    """
    inputs = tuple(inputs)
    bad = sorted(set(inputs) - set(INPUTS))
    if bad:
        raise ConfigError(f"unknown map input(s) {bad}; known: {list(INPUTS)}")
    n = len(sequence)
    vps = {name: _check_viewpoints(name, v, n) for name, v in viewpoints.items()}
    conf = mapper_conf_for(spec, mapper_conf)
    ident = sequence.identity()
    metas = {name: entry_meta(ident, conf, spec, v) for name, v in vps.items()}
    paths = {name: maps_dir() / f"{entry_key(m)}.npz" for name, m in metas.items()}

    stored: dict[str, ViewMaps] = {}
    timings_of: dict[str, dict[str, Any]] = {}
    if cache:
        for name in vps:
            hit = load_entry(paths[name], metas[name], spec, vps[name], inputs)
            if hit is not None:
                stored[name] = hit
    hits = set(stored)
    todo = {name: vps[name] for name in vps if name not in stored}
    if todo:
        log.info("building local maps of sequence %s for %s", sequence.id, sorted(todo))
        timed = TimedSequence(sequence)
        t0 = time.perf_counter()
        built = build_view_maps(timed, todo, spec, conf)
        timing = {"mapping_s": time.perf_counter() - t0 - timed.read_s, "scan_s": timed.read_s,
                  "sets_in_pass": len(todo), "frames": n, "dropped_points": dropped_points(sequence)}
        for name, maps in built.items():
            stored[name] = maps
            if cache:
                try:
                    save_entry(paths[name], metas[name], maps)
                    _save_timing(paths[name], timing)
                except OSError as e:
                    log.warning("could not write map cache entry %s (%s); continuing without it", paths[name], e)
            timings_of[name] = timing
    out = {}
    for name in vps:
        batch = stored[name].to_batch(inputs, spec, conf["resolution_m"])
        batch.extra["from_cache"] = name in hits
        batch.extra.update(timings_of.get(name) or _load_timing(paths[name]))
        out[name] = batch
    return out


def _timing_path(entry: Path) -> Path:
    return entry.with_name(entry.stem + ".timing.json")


def _save_timing(entry: Path, timing: dict[str, Any]) -> None:
    """Keep how long the pass that built an entry took, so cached maps report real mapping cost."""
    atomic_write_json(_timing_path(entry), timing)


def _load_timing(entry: Path) -> dict[str, Any]:
    try:
        data = json.loads(_timing_path(entry).read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def cached_maps(sequence: Sequence, viewpoints: dict[str, np.ndarray], spec: MapSpec,
                inputs: tuple[str, ...], mapper_conf: dict | None = None) -> dict[str, MapBatch] | None:
    """What extract_maps would return, when every set is in the cache; else None (nothing is built)."""
    n = len(sequence)
    vps = {name: _check_viewpoints(name, v, n) for name, v in viewpoints.items()}
    conf = mapper_conf_for(spec, mapper_conf)
    ident = sequence.identity()
    out = {}
    for name, vp in vps.items():
        meta = entry_meta(ident, conf, spec, vp)
        hit = load_entry(maps_dir() / f"{entry_key(meta)}.npz", meta, spec, vp, tuple(inputs))
        if hit is None:
            return None
        out[name] = hit.to_batch(tuple(inputs), spec, conf["resolution_m"])
    return out


def build_view_maps(sequence: Sequence, viewpoints: dict[str, np.ndarray], spec: MapSpec,
                    conf: dict[str, Any]) -> dict[str, ViewMaps]:
    """Run the mapper over the sequence and cut every viewpoint set's maps at each frame."""
    mapper = LocalMapper(conf)
    res, radius = mapper.res, mapper.radius
    poses = np.asarray(sequence.poses, np.float64)
    n = len(sequence)
    H, W = spec.top_view_shape
    nbytes = (int(np.prod(spec.voxel_shape)) + 7) // 8
    tops = {k: np.zeros((n, H, W), np.uint8) for k in viewpoints}
    voxs = {k: np.zeros((n, nbytes), np.uint8) for k in viewpoints}
    cells: dict[str, list[np.ndarray]] = {k: [] for k in viewpoints}
    anchors = np.floor(poses[:, :3, 3] / res).astype(np.int64) if n else np.zeros((0, 3), np.int64)
    sensor_z = poses[:, 2, 3].copy() if n else np.zeros(0)
    # relative keys span the window: +-(half + 1) columns, nz levels (int8 at 0.5 m)
    span = max(mapper.half + 2, mapper.nz + 2)
    dtype = np.int8 if span < 2**7 else np.int16 if span < 2**15 else np.int32
    for i in progress(range(n), desc=f"local maps {sequence.id}", total=n, unit="frame"):
        mapper.insert(sequence.points(i), poses[i])
        keys = mapper.occupied_keys()
        for name, vp in viewpoints.items():
            top, vox, near = cut_view(keys, anchors[i], res, radius, vp[i], sensor_z[i], spec)
            tops[name][i] = top
            voxs[name][i] = np.packbits(vox.reshape(-1))
            cells[name].append(near.astype(dtype))
    out = {}
    for name, vp in viewpoints.items():
        # stored column by column (3, m): zlib packs it ~6x smaller and ~4x faster than rows
        rel = np.ascontiguousarray(np.concatenate(cells[name]).T) if cells[name] else np.zeros((3, 0), dtype)
        counts = [len(c) for c in cells[name]]
        cells[name] = []
        out[name] = ViewMaps(
            top_view=tops[name],
            voxels_packed=voxs[name],
            cell_rel=rel,
            cell_offsets=np.concatenate([[0], np.cumsum(counts, dtype=np.int64)]).astype(np.int64),
            anchors=anchors,
            sensor_z=sensor_z,
            viewpoints=vp,
        )
    return out
