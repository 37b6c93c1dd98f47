"""extract_maps: one pass over a sequence, several viewpoint sets out, each cached on its own.

Two map options live beside the mapper's own parameters in `mapper_conf`: `frame` (`heading`,
the default: axes turned with the viewpoint's heading; `world`: axes of the world, centred on the
viewpoint) and, per viewpoint set, the K headings of a test-time rotation search (`rotations`):
the set's headings + 2 pi k / K, cut from the same local map in the same pass (all K at once,
extract.cut_views). Each extra heading is a cache entry of its own keyed by the reduced
fraction k / K, so K = 12 reuses the headings of an earlier K = 24 or 48 search and k = 0 is the
plain set.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import time
from collections.abc import Collection
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from .. import defaults
from ..errors import ConfigError
from ..frames import Sequence, TimedSequence, dropped_points, iter_points
from ..maps import INPUTS, MAP_INPUTS, MapBatch, MapSpec
from ..progress import progress
from ..storage import atomic_write_json
from ..threads import kernel_threads
from .cache import ViewMaps, entry_key, entry_meta, load_entry, maps_dir, save_entry
from .extract import cut_views
from .localmap import LocalMapper, resolve_conf

#: The map frames (the `frame` option of mapper_conf).
MAP_FRAMES = ("heading", "world")

log = logging.getLogger(__name__)


def map_frame(mapper_conf: dict[str, Any] | None) -> str:
    """The map frame a mapper conf asks for (`frame`, default defaults.MAP_FRAME)."""
    frame = (mapper_conf or {}).get("frame", defaults.MAP_FRAME)
    if frame not in MAP_FRAMES:
        raise ConfigError(f"mapper: frame must be one of {list(MAP_FRAMES)}, got {frame!r}")
    return str(frame)


def frame_viewpoints(viewpoints: np.ndarray, frame: str) -> np.ndarray:
    """The viewpoints the maps are cut at: in the `world` frame every heading is 0."""
    if frame == "heading":
        return viewpoints
    out = np.array(viewpoints, np.float64, copy=True)
    out[:, 2] = 0.0
    return out


def rotation_fraction(k: int, rotations: int) -> Fraction:
    """The heading offset of rotation k of K, in turns, reduced (so equal offsets coincide)."""
    return Fraction(int(k) % int(rotations), int(rotations))


def rotation_key(name: str, k: int, rotations: int) -> str:
    """The name of viewpoint set `name` turned by 2 pi k / K (`name` itself for k = 0)."""
    f = rotation_fraction(k, rotations)
    return name if f == 0 else f"{name}@rot{f.numerator}/{f.denominator}"


def rotated_viewpoints(viewpoints: np.ndarray, turn: Fraction) -> np.ndarray:
    """Viewpoints with every heading increased by 2 pi * turn."""
    out = np.array(viewpoints, np.float64, copy=True)
    out[:, 2] += 2.0 * math.pi * float(turn)
    return out


def mapper_conf_for(spec: MapSpec, mapper_conf: dict[str, Any] | None) -> dict[str, Any]:
    """The resolved mapper conf (map options such as `frame` apart), its vertical window widened
    to hold the spec's z range."""
    conf = resolve_conf({k: v for k, v in (mapper_conf or {}).items() if k != "frame"})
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


@dataclass
class ExtractedSet:
    """The stored maps of one viewpoint set (or one extra heading of it), whether they came from
    the cache, and the cost of the pass that built them."""

    maps: ViewMaps
    from_cache: bool
    timing: dict[str, Any]
    #: The set's map cache key (what determines its maps), e.g. for the feature cache.
    key: str = ""

    def batch(self, inputs: tuple[str, ...], spec: MapSpec, res: float, frames: slice | None = None) -> MapBatch:
        """The map inputs of frames `frames` (all by default) as a MapBatch."""
        vm = self.maps if frames is None else slice_view_maps(self.maps, frames)
        out = vm.to_batch(tuple(i for i in inputs if i in MAP_INPUTS), spec, res)
        out.extra["from_cache"] = self.from_cache
        out.extra.update(self.timing)
        return out


def slice_view_maps(vm: ViewMaps, frames: slice) -> ViewMaps:
    """The stored maps of a contiguous run of frames."""
    sl = slice(*frames.indices(vm.viewpoints.shape[0]))
    off = vm.cell_offsets
    rel, offsets = None, None
    if off is not None and vm.cell_rel is not None:
        a, b = int(off[sl.start]), int(off[sl.stop])
        rel, offsets = vm.cell_rel[:, a:b], off[sl.start : sl.stop + 1] - a
    return ViewMaps(
        top_view=None if vm.top_view is None else vm.top_view[sl],
        voxels_packed=None if vm.voxels_packed is None else vm.voxels_packed[sl],
        cell_rel=rel, cell_offsets=offsets,
        anchors=None if vm.anchors is None else vm.anchors[sl],
        sensor_z=None if vm.sensor_z is None else vm.sensor_z[sl],
        viewpoints=vm.viewpoints[sl],
    )


def _rotation_sets(rotations: dict[str, int | Collection[int]] | None, names: Collection[str]) -> dict[str, tuple[str, Fraction]]:
    """Extra heading sets: key -> (base set, turn), for every K asked for each base set."""
    out: dict[str, tuple[str, Fraction]] = {}
    for name, ks in (rotations or {}).items():
        if name not in names:
            raise ConfigError(f"rotations asked for an unknown viewpoint set {name!r}")
        for K in [ks] if isinstance(ks, (int, np.integer)) else ks:
            if isinstance(K, bool) or not isinstance(K, (int, np.integer)) or K < 1:
                raise ConfigError(f"rotations must be an integer >= 1, got {K!r}")
            for k in range(1, int(K)):
                out[rotation_key(name, k, int(K))] = (name, rotation_fraction(k, int(K)))
    return out


def extract_view_maps(sequence: Sequence, viewpoints: dict[str, np.ndarray], spec: MapSpec,
                      inputs: tuple[str, ...], mapper_conf: dict | None = None, cache: bool = True,
                      rotations: dict[str, int | Collection[int]] | None = None) -> dict[str, ExtractedSet]:
    """The stored maps of every viewpoint set, from the cache or from one pass over the sequence
    for all sets missing there. `rotations`: set name -> K (or several K): the set's extra
    headings 2 pi k / K (k = 1..K-1) are returned too, under rotation_key(name, k, K); their
    points are the base set's cells turned to the new heading. Only `inputs` are loaded from
    the cache (a pass computes every map input)."""
    inputs = tuple(inputs)
    bad = sorted(set(inputs) - set(INPUTS))
    if bad:
        raise ConfigError(f"unknown map input(s) {bad}; known: {list(INPUTS)}")
    map_inputs = tuple(i for i in inputs if i in MAP_INPUTS)
    n = len(sequence)
    frame = map_frame(mapper_conf)
    vps = {name: frame_viewpoints(_check_viewpoints(name, v, n), frame) for name, v in viewpoints.items()}
    extra = _rotation_sets(rotations, vps)
    for key, (base, turn) in extra.items():
        vps[key] = rotated_viewpoints(vps[base], turn)
    conf = mapper_conf_for(spec, mapper_conf)
    ident = sequence.identity()
    metas = {name: entry_meta(ident, conf, spec, v, frame, cells=name not in extra) for name, v in vps.items()}
    paths = {name: maps_dir() / f"{entry_key(m)}.npz" for name, m in metas.items()}

    stored: dict[str, ViewMaps] = {}
    timings_of: dict[str, dict[str, Any]] = {}
    if cache:
        for name in vps:
            want = tuple(i for i in map_inputs if i != "points") if name in extra else map_inputs
            hit = load_entry(paths[name], metas[name], spec, vps[name], want)
            if hit is not None:
                stored[name] = hit
    hits = set(stored)
    todo = {name: vps[name] for name in vps if name not in stored}
    if todo:
        log.info("building local maps of sequence %s for %d viewpoint set(s)", sequence.id, len(todo))
        compile_s = warm_up_mapper(conf)
        timed = TimedSequence(sequence)
        t0 = time.perf_counter()
        built, cut_s, cpu_s = build_view_maps(timed, todo, spec, conf, no_cells=set(extra), timed=True)
        # mapping_s: this thread's CPU time of the mapping work, what the mapping benchmarks
        # measure; mapping_wall_s: the pass's wall time less the waits for scans, which also holds
        # the time the mapping thread waited for a core while the scan read-ahead ran
        timing = {"mapping_s": cpu_s, "mapping_wall_s": time.perf_counter() - t0 - timed.read_s,
                  "scan_s": timed.read_s, "cut_s": cut_s,
                  "sets_in_pass": len(todo), "frames": n, "dropped_points": dropped_points(sequence),
                  "compile_s": compile_s}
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
        vm = stored[name]
        if name in extra:
            base = stored[extra[name][0]]
            vm = dataclasses.replace(vm, cell_rel=base.cell_rel, cell_offsets=base.cell_offsets,
                                     anchors=base.anchors, sensor_z=base.sensor_z)
        out[name] = ExtractedSet(vm, name in hits, timings_of.get(name) or _load_timing(paths[name]),
                                 entry_key(metas[name]))
    return out


def extract_maps(sequence: Sequence, viewpoints: dict[str, np.ndarray], spec: MapSpec,
                 inputs: tuple[str, ...], mapper_conf: dict | None = None,
                 cache: bool = True, rotations: dict[str, int | Collection[int]] | None = None) -> dict[str, MapBatch]:
    """One pass over the sequence; viewpoints: name -> (n, 3) world x, y, heading per frame
    (n = len(sequence)), e.g. {"ref": true_xy_yaw, "query": perturbed}. Returns name -> MapBatch
    holding the requested map inputs ('top_view', 'voxels', 'points'; 'scan' is read by
    scan_batch, not here), and the extra headings of `rotations` (see extract_view_maps).

    Each set is cached on its own (lcdbench.mapping.cache); when every set is cached no scan
    is read. Maps are cut at frame i from the local map after inserting scans 0..i, at the
    sensor height of frame i's true pose (see lcdbench.mapping.extract for the layouts).
    """
    sets = extract_view_maps(sequence, viewpoints, spec, inputs, mapper_conf, cache, rotations)
    res = mapper_conf_for(spec, mapper_conf)["resolution_m"]
    return {name: s.batch(tuple(inputs), spec, res) for name, s in sets.items()}


def scan_batch(sequence: Sequence, frames: range, viewpoints: dict[str, np.ndarray],
               sensor_at: dict[str, np.ndarray] | None = None) -> tuple[dict[str, MapBatch], float]:
    """The `scan` input of `frames` for every viewpoint set (name -> (n, 3) x, y, heading, the
    map frame already applied: frame_viewpoints), at the sensor height of the frame's true pose:
    each raw scan is read once and expressed in each set's viewpoint frame; a set in `sensor_at`
    (name -> (n, 3) world x, y, heading of its sensor) sees the scan taken there instead (see
    lcdbench.mapping.view_scans; for a virtual scan the frames must follow on from the first of
    the sequence). Also returns the seconds spent making and moving scans (reading apart)."""
    from .view_scans import ViewScans

    return ViewScans(sequence, viewpoints, sensor_at).batch(frames)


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
    frame = map_frame(mapper_conf)
    vps = {name: frame_viewpoints(_check_viewpoints(name, v, n), frame) for name, v in viewpoints.items()}
    conf = mapper_conf_for(spec, mapper_conf)
    ident = sequence.identity()
    map_inputs = tuple(i for i in inputs if i in MAP_INPUTS)
    out = {}
    for name, vp in vps.items():
        meta = entry_meta(ident, conf, spec, vp, frame)
        hit = load_entry(maps_dir() / f"{entry_key(meta)}.npz", meta, spec, vp, map_inputs)
        if hit is None:
            return None
        out[name] = hit.to_batch(map_inputs, spec, conf["resolution_m"])
    return out


def warm_up_mapper(conf: dict[str, Any]) -> float:
    """Compile the mapper's kernels (or load them from numba's disk cache) on a tiny synthetic scan,
    so that a pass's timing holds no compilation; returns the seconds it took."""
    t0 = time.perf_counter()
    mapper = LocalMapper(conf)
    rng = np.random.default_rng(0)
    pts = np.concatenate([rng.uniform(-10, 10, (64, 2)), rng.uniform(-1, 2, (64, 1)), np.zeros((64, 1))], axis=1)
    mapper.insert(pts.astype(np.float32), np.eye(4))
    mapper.occupied_keys()
    return time.perf_counter() - t0


def build_view_maps(sequence: Sequence, viewpoints: dict[str, np.ndarray], spec: MapSpec,
                    conf: dict[str, Any], no_cells: Collection[str] = (), timed: bool = False):
    """Run the mapper over the sequence and cut every viewpoint set's maps at each frame.

    Sets at the same positions (x, y of every frame; e.g. a set and its extra headings) are cut
    together, all their headings in one vectorised step. Sets in `no_cells` store no cells
    (an empty `cell_rel`). Returns name -> ViewMaps, and with `timed` also the seconds spent
    cutting and the seconds of all of this thread's mapping work (inserting, cutting, packing;
    reading scans apart), both in CPU time of the thread: what the mapping benchmarks measure,
    whatever else runs beside it.
    """
    mapper = LocalMapper(conf)
    res, radius = mapper.res, mapper.radius
    poses = np.asarray(sequence.poses, np.float64)
    n = len(sequence)
    H, W = spec.top_view_shape
    nbytes = (int(np.prod(spec.voxel_shape)) + 7) // 8
    tops = {k: np.zeros((n, H, W), np.uint8) for k in viewpoints}
    voxs = {k: np.zeros((n, nbytes), np.uint8) for k in viewpoints}
    cells: dict[str, list[np.ndarray]] = {k: [] for k in viewpoints if k not in no_cells}
    anchors = np.floor(poses[:, :3, 3] / res).astype(np.int64) if n else np.zeros((0, 3), np.int64)
    sensor_z = poses[:, 2, 3].copy() if n else np.zeros(0)
    # relative keys span the window: +-(half + 1) columns, nz levels (int8 at 0.5 m)
    span = max(mapper.half + 2, mapper.nz + 2)
    dtype = np.int8 if span < 2**7 else np.int16 if span < 2**15 else np.int32
    groups: dict[bytes, list[str]] = {}
    for name, vp in viewpoints.items():
        groups.setdefault(np.ascontiguousarray(vp[:, :2]).tobytes(), []).append(name)
    plan = []
    for names in groups.values():
        keep = tuple(j for j, name in enumerate(names) if name in cells)
        heads = np.stack([viewpoints[name][:, 2] for name in names], axis=1) if n else np.zeros((0, len(names)))
        plan.append((names, keep, viewpoints[names[0]][:, :2], heads))
    cut_s = cpu_s = 0.0
    scans = iter_points(sequence, range(n), kernel_threads(os.cpu_count() or 1))
    for i in progress(range(n), desc=f"local maps {sequence.id}", total=n, unit="frame"):
        points = next(scans)
        c0 = time.thread_time()
        mapper.insert(points, poses[i])
        keys = mapper.occupied_keys()
        t0 = time.thread_time()
        for names, keep, xy, heads in plan:
            top, vox, near = cut_views(keys, anchors[i], res, radius, xy[i], heads[i], sensor_z[i], spec, near_of=keep)
            for j, name in enumerate(names):
                tops[name][i] = top[j]
                voxs[name][i] = np.packbits(vox[j].reshape(-1))
            for j, rel in zip(keep, near):
                cells[names[j]].append(rel.astype(dtype))
        cut_s += time.thread_time() - t0
        cpu_s += time.thread_time() - c0
    out = {}
    for name, vp in viewpoints.items():
        # stored column by column (3, m): zlib packs it ~6x smaller and ~4x faster than rows
        parts = cells.get(name, [])
        rel = np.ascontiguousarray(np.concatenate(parts).T) if parts else np.zeros((3, 0), dtype)
        counts = [len(c) for c in parts] if name in cells else [0] * n
        cells.pop(name, None)
        out[name] = ViewMaps(
            top_view=tops[name],
            voxels_packed=voxs[name],
            cell_rel=rel,
            cell_offsets=np.concatenate([[0], np.cumsum(counts, dtype=np.int64)]).astype(np.int64),
            anchors=anchors,
            sensor_z=sensor_z,
            viewpoints=vp,
        )
    return (out, cut_s, cpu_s) if timed else out
