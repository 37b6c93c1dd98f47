"""One run, top to bottom: dataset -> local maps -> features -> distances -> matches -> metrics.

`run()` is what `lcdbench run` and every cell of `lcdbench bench` call.
"""

from __future__ import annotations

import contextlib
import contextvars
import logging
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import defaults, registry
from .descriptor import Descriptor
from .errors import ConfigError
from .frames import HeadSequence, Sequence, dropped_points, pose_xy_yaw
from .maps import MapBatch
from .matcher import MatchGeometry
from .protocol import Protocol
from .result import Result
from .runconfig import (ResolvedRun, RunConfig, check_rotations, dataset_tag, default_run_dir,  # noqa: F401
                        effective_rotations, fingerprint, fingerprint_diff, fingerprint_fields, resolve, run_name)
from .threads import one_blas_thread

log = logging.getLogger(__name__)

#: Frames described per forward batch (bounds memory on long sequences).
DESCRIBE_BATCH = 512
#: Frames per batch for descriptors of raw scans (~120k points each).
SCAN_BATCH = 32


def map_frame_of(config: RunConfig) -> str:
    """The resolved map frame of a run (mapper option `frame`)."""
    return config.map_frame


def _dataset_notes(seq: Sequence) -> dict[str, Any]:
    """What the reader records about a sequence (e.g. where its poses came from), following
    wrappers (`.base`) down to the reader."""
    while seq is not None:
        notes = getattr(seq, "notes", None)
        if isinstance(notes, dict):
            return dict(notes)
        seq = getattr(seq, "base", None)
    return {}


def describe_all(descriptor: Descriptor, maps: MapBatch) -> np.ndarray:
    """Features of every map, in batches of DESCRIBE_BATCH."""
    n = len(maps)
    parts = [descriptor.describe(maps.select(slice(i, min(n, i + DESCRIBE_BATCH)))) for i in range(0, n, DESCRIBE_BATCH)]
    return np.concatenate(parts) if parts else np.zeros((0, 0), np.float32)


@dataclass
class _SequenceOutcome:
    arrays: dict[str, np.ndarray]
    metrics: dict[str, Any]
    n_frames: int
    scan_s: float
    sets_in_pass: int
    mapping_s: float
    describe_s: float
    n_described: int
    matching_s: float
    maps_from_cache: bool
    matcher_resolved: dict[str, Any] = field(default_factory=dict)
    dropped_points: int = 0
    cut_s: float = 0.0
    query_describe_s: float = 0.0
    features_from_cache: bool = False
    compile_s: dict[str, float] = field(default_factory=dict)
    cache_fill: dict[str, float] = field(default_factory=dict)
    mapping_wall_s: float = float("nan")
    query_scan: str | None = None
    feature_bytes: int | None = None


@dataclass
class SequenceDistances:
    """One sequence of a run up to the distance matrix: what every matcher needs.
    With a rotation search, `rotation_argmin` (n_query, n_ref) holds the heading index k that
    gave each distance.

    Stage seconds (`scan_s`, `mapping_s`, `cut_s`, `describe_s`) are what this process spent;
    a stage it did not run (maps or features from the cache) is NaN, and `cache_fill` keeps the
    figures of the pass that filled the map cache. `compile_s` holds the first-call warm-ups
    (JIT compilation) kept out of the stage figures."""

    seq_id: str
    n_frames: int
    xy_yaw: np.ndarray
    query_viewpoint: np.ndarray
    dist: np.ndarray
    allowed: np.ndarray | None
    geometry: MatchGeometry
    scan_s: float
    sets_in_pass: int
    mapping_s: float
    describe_s: float
    n_described: int
    distance_s: float
    maps_from_cache: bool
    dropped_points: int = 0
    rotations: int = 1
    rotation_argmin: np.ndarray | None = None
    cut_s: float = 0.0
    query_describe_s: float = 0.0
    #: Set (a `lcdbench.matchers.streaming.RowSource`): the distances are served by blocks of
    #: query rows to the streaming matcher path; `dist` and `allowed` are then unused.
    stream: Any = None
    features_from_cache: bool = False
    compile_s: dict[str, float] = field(default_factory=dict)
    cache_fill: dict[str, float] = field(default_factory=dict)
    #: The mapping pass's wall time less its waits for scans (with the time the mapping thread
    #: waited for a core while scans were read ahead); `mapping_s` is that thread's CPU time.
    mapping_wall_s: float = float("nan")
    #: Where the queries' `scan` input came from (view_scans.SCAN_SOURCES; None: no scan input).
    query_scan: str | None = None
    #: A descriptor that is its own matcher: its Matches (the run's matcher is not used; `dist`
    #: is empty, `describe_s` is the whole system's time).
    own_matches: Any = None
    #: The loop ground truth of a revisit protocol whose rule needs the sequence (3D distance, a
    #: seconds or metres exclusion, the overlap rule: lcdbench.truth.GroundTruth); None: the
    #: protocol's own ground-plane rule.
    truth: Any = None
    #: Bytes of one frame's feature row (width x item size; None: no feature rows, e.g. a
    #: descriptor that is its own matcher).
    feature_bytes: int | None = None


def sequence_distances(
    seq: Sequence, protocol: Protocol, descriptor: Descriptor, mapper_conf: dict[str, Any] | None = None,
    rotations: int = defaults.ROTATIONS, stream: bool = False,
) -> SequenceDistances:
    """Maps (cached), features (cached) and the query x reference distance matrix of one sequence.

    With rotations = K > 1 (and a descriptor that is not rotation invariant) the queries are
    described at their K headings (+ 2 pi k / K, cut in the mapping pass) and the distance is
    Descriptor.rotation_distance over them (by default the minimum). With `stream` (and no
    rotation search) no matrix is computed: `stream` of the result serves the distances by
    blocks of query rows to the streaming matcher path. A revisit protocol whose ground truth
    needs the sequence (Protocol.needs_sequence) gets its GroundTruth here, once."""
    truth = protocol.ground_truth(seq) if protocol.needs_sequence else None
    if truth is not None and (protocol.exclusion_s or protocol.exclusion_m):
        stream = False  # the streaming rows know a frame exclusion only
    sd = _sequence_distances(seq, protocol, descriptor, mapper_conf, rotations, stream, truth)
    sd.truth = truth
    return sd


def _candidates(protocol: Protocol, n: int, truth: Any) -> np.ndarray | None:
    """The candidate mask of a sequence: the ground truth's when it has one, else the protocol's."""
    return truth.candidates() if truth is not None else protocol.candidates(n)


def _feature_metas(seq: Sequence, descriptor: Descriptor, viewpoints: dict[str, np.ndarray],
                   sets: dict[str, Any], sensor_at: dict[str, np.ndarray] | None = None) -> dict[str, dict[str, Any]]:
    """The feature cache entry of every viewpoint set (empty when the cache is off); a set whose
    scans are taken at a sensor viewpoint of its own keys on it and on the scans' source."""
    from . import feature_cache
    from .frames import hash_arrays
    from .hashing import digest
    from .provenance import plugin_code

    if not feature_cache.enabled():
        return {}
    code, phash = plugin_code(type(descriptor), registry.distribution("descriptor", descriptor.name)), descriptor.param_hash()
    if code.startswith("unhashable:"):
        return {}
    needs_scan = "scan" in descriptor.inputs
    ident = seq.identity() if needs_scan else ""
    out = {}
    for name, vp in viewpoints.items():
        scan = {"sequence": ident, "viewpoints": hash_arrays(np.asarray(vp, np.float64))} if needs_scan else None
        if scan is not None and name in (sensor_at or {}):
            from .mapping.view_scans import scan_source
            from .mapping.virtual_scan import VERSION

            source = scan_source(seq)
            scan["taken_at"] = hash_arrays(np.asarray(sensor_at[name], np.float64))
            scan["source"] = source if source == "simulated" else f"{source}-{VERSION}"
        key = {"maps": sets[name].key if name in sets else None, "scan": scan}
        out[name] = feature_cache.entry_meta(digest(key, 32), code, phash)
    return out


def _describe_sets(seq: Sequence, descriptor: Descriptor, viewpoints: dict[str, np.ndarray], sets: dict[str, Any],
                   mapper_conf: dict[str, Any] | None, sensor_at: dict[str, np.ndarray] | None = None,
                   ) -> tuple[dict[str, np.ndarray], dict[str, float], float, bool, float, float,
                              dict[str, dict[str, Any] | None]]:
    """Features of every named set (map sets from `sets`; for the `scan` input, the viewpoints
    in the map frame, a set in `sensor_at` seeing the scan taken at its own sensor viewpoint:
    lcdbench.mapping.view_scans), each scan read once for all sets, each set read from the
    feature cache when it is there; also the describe seconds per set (0 for cached sets), the
    seconds spent making scans at sensor viewpoints (virtual) and turning scans into viewpoint
    frames, whether every set came from the cache, the seconds of the first-call warm-up (one
    frame described before the timed pass), the seconds spent simulating scans at sensor
    viewpoints and, per cached set, the describe timing of the pass that filled its entry
    (feature_cache.load_entry; None where the entry has none)."""
    from . import feature_cache
    from .mapping.build import mapper_conf_for
    from .mapping.view_scans import ViewScans

    n = len(seq)
    spec = descriptor.map_spec
    res = mapper_conf_for(spec, mapper_conf)["resolution_m"]
    needs_scan = "scan" in descriptor.inputs
    step = SCAN_BATCH if needs_scan else DESCRIBE_BATCH
    metas = _feature_metas(seq, descriptor, viewpoints, sets, sensor_at)
    feats: dict[str, np.ndarray] = {}
    fills: dict[str, dict[str, Any] | None] = {}
    for name, meta in metas.items():
        hit = feature_cache.load_entry(meta, n)
        if hit is not None:
            feats[name], fills[name] = hit
    todo = [name for name in viewpoints if name not in feats]
    spent = dict.fromkeys(viewpoints, 0.0)
    scan_cost = warm_s = 0.0
    parts: dict[str, list[np.ndarray]] = {name: [] for name in todo}
    view_scans = ViewScans(seq, {k: viewpoints[k] for k in todo},
                           {k: v for k, v in (sensor_at or {}).items() if k in todo}) if needs_scan else None

    def batch_of(name: str, a: int, b: int, scans: dict[str, MapBatch]) -> MapBatch:
        batch = sets[name].batch(descriptor.inputs, spec, res, slice(a, b)) if name in sets else MapBatch()
        if needs_scan:
            batch.scan, batch.scan_offsets = scans[name].scan, scans[name].scan_offsets
        return batch

    for a in range(0, n if todo else 0, step):
        b = min(n, a + step)
        scans = {}
        if view_scans is not None:
            scans, cost = view_scans.batch(range(a, b))
            scan_cost += cost
        if a == 0:  # compile kernels / initialise models outside the timed describe
            t0 = time.perf_counter()
            one = sets[todo[0]].batch(descriptor.inputs, spec, res, slice(0, 1)) if todo[0] in sets else MapBatch()
            if needs_scan:
                s0 = scans[todo[0]].frame_scan(0)
                one.scan, one.scan_offsets = s0, np.array([0, len(s0)], np.int64)
            descriptor.describe(one)
            warm_s = time.perf_counter() - t0
        for name in todo:
            batch = batch_of(name, a, b, scans)
            t0 = time.perf_counter()
            parts[name].append(descriptor.describe(batch))
            spent[name] += time.perf_counter() - t0
    for name in todo:
        feats[name] = np.concatenate(parts[name]) if parts[name] else np.zeros((0, 0), np.float32)
        if name in metas and len(feats[name]) == n:
            feature_cache.save(metas[name], feats[name], {"describe_s": spent[name], "frames": n})
    simulate_s = view_scans.simulate_s if view_scans is not None else 0.0
    return {name: feats[name] for name in viewpoints}, spent, scan_cost, not todo, warm_s, simulate_s, fills


def _sequence_distances(
    seq: Sequence, protocol: Protocol, descriptor: Descriptor, mapper_conf: dict[str, Any] | None = None,
    rotations: int = defaults.ROTATIONS, stream: bool = False, truth: Any = None,
) -> SequenceDistances:
    """Maps (cached), features (cached) and the query x reference distance matrix of one sequence.

    With rotations = K > 1 (and a descriptor that is not rotation invariant) the queries are
    described at their K headings (+ 2 pi k / K, cut in the mapping pass) and the distance is
    Descriptor.rotation_distance over them (by default the minimum). With `stream` (and no
    rotation search) no matrix is computed: `stream` of the result serves the distances by
    blocks of query rows to the streaming matcher path.

    A descriptor of the raw `scan` under a viewpoint protocol gets, for its queries, the scan a
    sensor at the perturbed viewpoint would have taken (lcdbench.mapping.view_scans: simulated
    on the simulator, a virtual scan of the local map on recorded data; `query_scan` of the
    result says which); map inputs are cut from the local map as before."""
    from .frames import TimedSequence
    from .mapping.build import (extract_view_maps, frame_viewpoints, map_frame, rotated_viewpoints, rotation_fraction,
                                rotation_key)
    from .maps import MAP_INPUTS

    K = effective_rotations(descriptor, rotations)
    xy_yaw = pose_xy_yaw(seq.poses)
    viewpoints = {"ref": xy_yaw}
    if protocol.is_noisy:
        viewpoints["query"] = protocol.query_viewpoints(xy_yaw, seq.id)
    qname = "query" if "query" in viewpoints else "ref"
    qkeys = [rotation_key(qname, k, K) for k in range(K)]
    frame = map_frame(mapper_conf)
    all_vps = {name: frame_viewpoints(v, frame) for name, v in viewpoints.items()}  # what the maps are cut at
    for k in range(1, K):
        all_vps[qkeys[k]] = rotated_viewpoints(all_vps[qname], rotation_fraction(k, K))
    map_inputs = tuple(i for i in descriptor.inputs if i in MAP_INPUTS)
    sets: dict[str, Any] = {}
    if map_inputs:
        with one_blas_thread():
            sets = extract_view_maps(seq, viewpoints, descriptor.map_spec, map_inputs, mapper_conf or None,
                                     rotations={qname: K} if K > 1 else None)

    def most(key: str, default: float = 0.0, built: bool = True) -> float:
        vals = [float(m.timing.get(key, np.nan)) for m in sets.values() if m.from_cache != built]
        return max(vals or [default])

    from_cache = bool(sets) and all(m.from_cache for m in sets.values())  # no maps (scan input only): False
    built_here = bool(sets) and not from_cache
    nan = float("nan")
    mapping_s = most("mapping_s") if built_here else (nan if sets else 0.0)
    mapping_wall_s = most("mapping_wall_s", nan) if built_here else nan
    scan_s = most("scan_s") if built_here else (nan if sets else 0.0)
    cut_s = most("cut_s") if built_here else (nan if sets else 0.0)
    compile_s = {"mapping": most("compile_s")} if built_here else {}
    cache_fill = {}
    if from_cache:  # the figures of the pass that filled the cache, labelled as such
        cache_fill = {k: most(k, nan, built=False) for k in ("scan_s", "mapping_s", "mapping_wall_s", "cut_s")}
        cache_fill["frames"] = most("frames", nan, built=False)
    sets_in_pass = int(max([int(m.timing.get("sets_in_pass", 0) or 0) for m in sets.values()] or [0]))
    dropped = int(max([int(m.timing.get("dropped_points", 0) or 0) for m in sets.values()] or [0]))

    if descriptor.own_matcher:
        return _own_matches(seq, protocol, descriptor, sets, viewpoints, xy_yaw, mapper_conf, truth, timing=(
            scan_s, sets_in_pass, mapping_s, from_cache, dropped, cut_s, compile_s, cache_fill, mapping_wall_s))
    timed = TimedSequence(seq)
    sensor_at = {k: viewpoints["query"] for k in qkeys} if "query" in viewpoints and "scan" in descriptor.inputs else {}
    query_scan = None
    if "scan" in descriptor.inputs:
        from .mapping.view_scans import scan_source

        query_scan = scan_source(seq) if sensor_at else "own"
    feats, spent, scan_cost, feats_cached, warm_s, simulate_s, fills = _describe_sets(
        timed, descriptor, all_vps, sets, mapper_conf or None, sensor_at)
    if "scan" in descriptor.inputs and not feats_cached:
        scan_s = (0.0 if np.isnan(scan_s) else scan_s) + timed.read_s + simulate_s
        mapping_s = (0.0 if np.isnan(mapping_s) else mapping_s) + scan_cost
        dropped = max(dropped, dropped_points(seq))
    elif feats_cached and not sets:  # scan input only, features from the cache: no scan was read
        scan_s = mapping_s = cut_s = nan
    describe_s = nan if feats_cached else sum(spent.values())
    query_describe_s = nan if feats_cached else sum(spent[k] for k in qkeys)
    n_described = sum(len(f) for k, f in feats.items() if k not in fills)  # rows described in this process
    known = [f for f in fills.values() if f]
    if known:  # the describe figures of the passes that filled the feature cache, labelled as such
        cache_fill = {**cache_fill, "describe_s": sum(f["describe_s"] for f in known),
                      "described": sum(f["frames"] for f in known)}
    if warm_s:
        compile_s["describe"] = warm_s

    if len(feats["ref"]):  # the distance's kernels compile on a one-row call, outside the timing
        t0 = time.perf_counter()
        if K == 1:
            descriptor.distance(feats[qname][:1], feats["ref"][:1])
        else:
            descriptor.rotation_distance(np.stack([feats[k][:1] for k in qkeys]), feats["ref"][:1])
        compile_s["distance"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    argmin = source = None
    if K == 1 and stream:
        from .matchers.streaming import FeatureRows

        source = FeatureRows(descriptor, feats[qname], feats["ref"], protocol.exclusion)
        dist = np.zeros((0, 0), np.float32)
    elif K == 1:
        dist = descriptor.distance(feats[qname], feats["ref"])
    else:
        dist, argmin = descriptor.rotation_distance(np.stack([feats[k] for k in qkeys]), feats["ref"])
    distance_s = time.perf_counter() - t0
    query_vp = viewpoints.get("query", xy_yaw)
    geometry = MatchGeometry(xy_yaw[:, :2], query_vp[:, :2], protocol.d_thresh_m)
    return SequenceDistances(
        seq.id, len(seq), xy_yaw, query_vp, dist, None if source is not None else _candidates(protocol, len(seq), truth),
        geometry, scan_s, sets_in_pass, mapping_s, describe_s, n_described, distance_s, from_cache, dropped,
        K, argmin, cut_s, query_describe_s, source, feats_cached, compile_s, cache_fill, mapping_wall_s, query_scan,
        feature_bytes=int(feats["ref"].shape[1] * feats["ref"].itemsize) if feats["ref"].size else None,
    )


def _own_matches(seq: Sequence, protocol: Protocol, descriptor: Descriptor, sets: dict[str, Any],
                 viewpoints: dict[str, np.ndarray], xy_yaw: np.ndarray, mapper_conf: dict[str, Any] | None,
                 truth: Any, timing: tuple) -> SequenceDistances:
    """sequence_distances for a descriptor that is its own matcher: its matches of the query
    maps against the reference maps (viewpoint protocols) or of the sequence's maps in frame
    order (revisit), within the candidates the protocol allows."""
    from .mapping.build import mapper_conf_for

    if "scan" in descriptor.inputs or not sets:
        raise ConfigError(f"descriptor {descriptor.name!r} is its own matcher: only map inputs are supported")
    scan_s, sets_in_pass, mapping_s, from_cache, dropped, cut_s, compile_s, cache_fill, mapping_wall_s = timing
    res = mapper_conf_for(descriptor.map_spec, mapper_conf)["resolution_m"]
    n = len(seq)
    noisy = "query" in viewpoints
    query = sets["query" if noisy else "ref"].batch(descriptor.inputs, descriptor.map_spec, res)
    ref = sets["ref"].batch(descriptor.inputs, descriptor.map_spec, res) if protocol.mode == "viewpoint" else None
    allowed = _candidates(protocol, n, truth)
    t0 = time.perf_counter()
    matches = descriptor.match_maps(query, ref, allowed)
    describe_s = time.perf_counter() - t0
    query_vp = viewpoints.get("query", xy_yaw)
    geometry = MatchGeometry(xy_yaw[:, :2], query_vp[:, :2], protocol.d_thresh_m)
    return SequenceDistances(
        seq.id, n, xy_yaw, query_vp, np.zeros((0, 0), np.float32), allowed, geometry, scan_s, sets_in_pass,
        mapping_s, describe_s, n + (n if ref is not None else 0), 0.0, from_cache, dropped, 1, None, cut_s,
        describe_s, None, False, compile_s, cache_fill, mapping_wall_s, None, matches,
    )


#: The label of the run in progress (a bench cell's), prefixed to its warnings.
_RUN_LABEL: contextvars.ContextVar[str] = contextvars.ContextVar("lcdbench_run_label", default="")


@contextlib.contextmanager
def run_label(label: str) -> Iterator[None]:
    """Name the runs started inside the block in their warnings (`bench` names its cells)."""
    token = _RUN_LABEL.set(label)
    try:
        yield
    finally:
        _RUN_LABEL.reset(token)


def sequence_metrics(where: str, protocol: Protocol, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    """metrics.from_arrays, its warnings turned into one log line each, naming the run (in a
    bench) and the sequence and saying when a revisit stretch has no loop at all. A matcher
    that ranks no references is said once per run, by finish_run."""
    import warnings

    from .metrics import NoRankingWarning, from_arrays

    if _RUN_LABEL.get():
        where = f"{_RUN_LABEL.get()}: {where}"

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m = from_arrays(arrays)
    if protocol.mode == "revisit" and not np.asarray(arrays["has_true_match"]).any():
        log.warning("%s: no frame revisits an earlier one (within %g m, outside %d frames): recall, AUC, F1, AP, EP "
                    "and Recall@N are undefined (NaN)", where, protocol.d_thresh_m, protocol.exclusion_frames)
    else:
        for w in caught:
            if not issubclass(w.category, NoRankingWarning):
                log.warning("%s: %s", where, w.message)
    return m


def match_sequence(sd: SequenceDistances, protocol: Protocol, matcher: Any,
                   executor: Any = None) -> tuple[dict[str, np.ndarray], float]:
    """Per-query arrays of one sequence under one matcher, and the matching wall time; with
    `sd.stream` by the streaming path (its query blocks on `executor`, e.g. dask, when given)."""
    t0 = time.perf_counter()
    if sd.own_matches is not None:
        return query_arrays(sd, protocol, sd.own_matches), 0.0
    if sd.stream is not None:
        from .matchers.streaming import stream_match

        matches = stream_match(matcher, sd.stream, sd.geometry, executor)
    else:
        matches = matcher.match(sd.dist, sd.allowed, sd.geometry)
    matching_s = time.perf_counter() - t0
    return query_arrays(sd, protocol, matches), matching_s


def query_arrays(sd: SequenceDistances, protocol: Protocol, matches: Any) -> dict[str, np.ndarray]:
    """The per-query arrays (arrays.npz) of one sequence from its matches; with the matcher's
    ranked references (`matches.top_refs`) also `top_refs` and `top_correct` (n, TOP_K), best
    first, -1 / False padded."""
    n = sd.n_frames
    truth = getattr(sd, "truth", None)

    def correct_of(pred: np.ndarray) -> np.ndarray:
        return truth.is_correct(pred) if truth is not None else protocol.is_correct(sd.xy_yaw, pred)

    correct = correct_of(matches.pred_ref)
    arrays = {
        "sequence": np.array([sd.seq_id] * n),
        "query_index": np.arange(n, dtype=np.int64),
        "pred_ref": matches.pred_ref,
        "score": matches.score,
        "correct": correct,
        "has_true_match": truth.has_true_match if truth is not None else protocol.true_matches(sd.xy_yaw),
        "has_candidate": _has_candidate(sd, protocol),
        "query_viewpoint": sd.query_viewpoint,
        "true_xy_yaw": sd.xy_yaw,
    }
    top = getattr(matches, "top_refs", None)
    if top is not None:
        top = _padded_top_refs(sd.seq_id, top, matches.pred_ref)
        arrays["top_refs"] = top
        arrays["top_correct"] = np.stack([correct_of(top[:, k]) for k in range(top.shape[1])], axis=1)
    if sd.rotation_argmin is not None:
        arrays["rotation_argmin"] = _matched_rotation(sd, matches.pred_ref)
    return arrays


def _has_candidate(sd: SequenceDistances, protocol: Protocol) -> np.ndarray:
    """Per query, whether any reference is a candidate (the candidate mask's rows; without one,
    the protocol's revisit exclusion: query q has the candidates r < q - exclusion)."""
    if sd.allowed is not None:
        return np.asarray(sd.allowed, dtype=bool).any(axis=1)
    exclusion = protocol.exclusion
    n = sd.n_frames
    return np.ones(n, bool) if exclusion is None else np.arange(n) > exclusion


def _padded_top_refs(seq_id: str, top: Any, pred_ref: np.ndarray) -> np.ndarray:
    """A matcher's `top_refs` (n, K <= TOP_K) widened to TOP_K columns with -1, checked."""
    from .errors import PluginError
    from .metrics import TOP_K

    top = np.asarray(top)
    n = len(pred_ref)
    if top.ndim != 2 or top.shape[0] != n or top.shape[1] > TOP_K or not np.issubdtype(top.dtype, np.integer):
        raise PluginError(f"sequence {seq_id}: the matcher's top_refs has shape {top.shape} ({top.dtype}), expected "
                          f"({n}, K) integers with K <= {TOP_K}")
    differ = int((top[:, 0] != pred_ref).sum()) if top.shape[1] else 0
    if differ:
        raise PluginError(f"sequence {seq_id}: the matcher's top_refs[:, 0] differs from pred_ref in {differ} queries")
    out = np.full((n, TOP_K), -1, np.int64)
    out[:, : top.shape[1]] = top
    return out


def _matched_rotation(sd: SequenceDistances, pred_ref: np.ndarray) -> np.ndarray:
    """Per query, the heading index k of the rotation search at the matched reference (at the
    nearest reference when the matcher matched none; -1 when there is no reference)."""
    n = sd.n_frames
    if sd.rotation_argmin is None or sd.dist.size == 0:
        return np.full(n, -1, np.int64)
    ref = np.where(pred_ref >= 0, pred_ref, np.argmin(sd.dist, axis=1))
    return sd.rotation_argmin[np.arange(n), ref].astype(np.int64)


def check_measurable(seq_id: str, n: int, xy: np.ndarray, protocol: Protocol) -> None:
    """A sequence too short for the protocol to measure anything is a ConfigError (checked from
    the poses, before any map is built)."""
    if protocol.mode == "revisit" and n < protocol.exclusion_frames + 1:
        raise ConfigError(f"sequence {seq_id}: {n} frames: fewer than the {protocol.exclusion_frames}-frame revisit "
                          f"exclusion of protocol {protocol.name} plus one, so no frame has a candidate")


def check_window(seq_id: str, n: int, matcher: Any) -> None:
    """A sequence shorter than the matcher's resolved window (SeqSLAM's ds + 1 frames) is a
    ConfigError: every trajectory would be clipped, and its scores would measure the clipping."""
    window = int(matcher.window_frames()) if hasattr(matcher, "window_frames") else 1
    if n < window:
        raise ConfigError(f"sequence {seq_id}: {n} frames: fewer than the {window}-frame window of matcher "
                          f"{matcher.name!r} (resolved: {matcher.resolved()}); use more frames or a smaller "
                          "--matcher-set ds=")


def _run_sequence(seq: Sequence, resolved: ResolvedRun, descriptor: Descriptor, matcher: Any) -> _SequenceOutcome:
    from .matchers.streaming import streams

    config = resolved.config
    sd = sequence_distances(seq, config.protocol, descriptor, config.mapper_conf, resolved.rotations,
                            stream=streams(matcher, len(seq)))
    compile_s = dict(sd.compile_s)
    warm_up = getattr(matcher, "warm_up", None)
    if callable(warm_up) and sd.own_matches is None:
        compile_s["matching"] = float(warm_up() or 0.0)
    arrays, matching_s = match_sequence(sd, config.protocol, matcher)
    if sd.own_matches is None:
        check_window(sd.seq_id, sd.n_frames, matcher)
    metrics = sequence_metrics(f"sequence {sd.seq_id}", config.protocol, arrays)
    return _SequenceOutcome(
        arrays, metrics, sd.n_frames, sd.scan_s, sd.sets_in_pass, sd.mapping_s, sd.describe_s, sd.n_described,
        sd.distance_s + matching_s, sd.maps_from_cache, matcher.resolved(), sd.dropped_points, sd.cut_s,
        sd.query_describe_s, sd.features_from_cache, compile_s, sd.cache_fill, sd.mapping_wall_s, sd.query_scan,
        sd.feature_bytes,
    )


#: Stage -> (_SequenceOutcome field, timings key); a stage's figure is per frame of the
#: sequences that ran it in this process.
_STAGES = {"scan": ("scan_s", "scan_ms_per_frame"), "mapping": ("mapping_s", "mapping_ms_per_frame"),
           "cut": ("cut_s", "cut_ms_per_frame"), "describe": ("query_describe_s", "query_describe_ms_per_frame")}


def _timings(outcomes: dict[str, _SequenceOutcome], rotations: int, threads: int) -> dict[str, Any]:
    """The run's stage figures: each measured in this process, or None with the stage listed in
    `stages_cached` (its input came from a cache; `cache_fill` keeps the figures of the passes that
    filled the map cache and the feature cache). `compile_ms`: first-call warm-ups, outside every stage.
    `feature_bytes_per_frame`: the memory one frame's feature row takes in the database (None for
    a descriptor that is its own matcher)."""
    os_ = list(outcomes.values())
    n_frames = sum(o.n_frames for o in os_)
    timings: dict[str, Any] = {}
    cached: list[str] = []
    partly: list[str] = []
    for stage, (attr, key) in _STAGES.items():
        ran = [o for o in os_ if not np.isnan(getattr(o, attr))]
        timings[key] = 1e3 * sum(getattr(o, attr) for o in ran) / max(1, sum(o.n_frames for o in ran)) if ran else None
        if not ran:
            cached.append(stage)
        elif len(ran) < len(os_):
            partly.append(stage)
    walled = [o for o in os_ if not np.isnan(o.mapping_wall_s)]
    timings["mapping_wall_ms_per_frame"] = (1e3 * sum(o.mapping_wall_s for o in walled)
                                            / max(1, sum(o.n_frames for o in walled))) if walled else None
    described = [o for o in os_ if not np.isnan(o.describe_s)]
    timings["descriptor_ms_per_frame"] = (1e3 * sum(o.describe_s for o in described)
                                          / max(1, sum(o.n_described for o in described))) if described else None
    timings["matching_ms_total"] = 1e3 * sum(o.matching_s for o in os_)
    timings["maps_from_cache"] = all(o.maps_from_cache for o in os_)
    timings["features_from_cache"] = all(o.features_from_cache for o in os_)
    timings["viewpoint_sets_per_mapping_pass"] = max(o.sets_in_pass for o in os_)
    timings["rotations"] = rotations
    timings["stages_cached"] = cached
    if partly:
        timings["stages_partly_cached"] = partly
    compile_ms: dict[str, float] = {}
    for o in os_:
        for k, v in o.compile_s.items():
            compile_ms[k] = compile_ms.get(k, 0.0) + 1e3 * v
    timings["compile_ms"] = compile_ms
    fills = [o.cache_fill for o in os_ if "frames" in o.cache_fill]
    if fills:
        frames = sum(f.get("frames") or 0 for f in fills) or n_frames
        timings["cache_fill"] = {f"{k[:-2]}_ms_per_frame": 1e3 * sum(f.get(k) or 0.0 for f in fills) / frames
                                 for k in ("scan_s", "mapping_s", "mapping_wall_s", "cut_s")}
    feature_fills = [o.cache_fill for o in os_ if o.cache_fill.get("described")]
    if feature_fills:  # feature cache: the filling passes' describe seconds over their rows
        timings.setdefault("cache_fill", {})["descriptor_ms_per_frame"] = (
            1e3 * sum(f["describe_s"] for f in feature_fills) / sum(f["described"] for f in feature_fills))
    widths = [o.feature_bytes for o in os_ if o.feature_bytes]
    timings["feature_bytes_per_frame"] = max(widths) if widths else None
    timings["threads"] = threads
    timings["n_frames"] = n_frames
    return timings


def finish_run(resolved: ResolvedRun, outcomes: dict[str, dict[str, Any]], fields: dict[str, Any],
               timings: dict[str, Any], out: Path, **info_fields: Any) -> Result:
    """The tail every run shares (`run`, `score`): pool the per-sequence arrays, score them,
    refuse a run in which no query has a true match, write the envelope (fingerprint and
    provenance included) and save. `outcomes`: sequence -> {"arrays", "metrics", "n_frames"}."""
    from .provenance import provenance

    config = resolved.config
    first = next(iter(outcomes.values()))
    arrays = {k: np.concatenate([o["arrays"][k] for o in outcomes.values()]) for k in first["arrays"]}
    if not np.asarray(arrays["has_true_match"]).any():
        p = config.protocol
        why = (f"within {p.d_thresh_m:g} m and more than {p.exclusion_frames} frames earlier" if p.mode == "revisit"
               else f"within {p.d_thresh_m:g} m")
        raise ConfigError(f"protocol {p.name} leaves no query with a true match ({why}) in sequence(s) "
                          f"{', '.join(outcomes)}: recall, AUC, F1 and AP would be undefined")
    metrics = sequence_metrics("all sequences", config.protocol, arrays)
    if "top_correct" not in arrays:
        label = f"{_RUN_LABEL.get()}: " if _RUN_LABEL.get() else ""
        log.warning("%smatcher %r ranks no references (Matches.top_refs): Recall@N is NaN", label, config.matcher)
    info = Result.make_info(
        descriptor=config.descriptor, protocol=config.protocol.name, matcher=config.matcher, dataset=config.dataset,
        sequences=list(outcomes), n_frames={s: o["n_frames"] for s, o in outcomes.items()}, seed=config.protocol.seed,
        config=config.to_dict(), d_thresh_m=config.protocol.d_thresh_m, **info_fields,
    )
    info["provenance"] = provenance()
    info["fingerprint"] = fingerprint(fields)
    info["fingerprint_fields"] = fields
    result = Result(info, metrics, {s: o["metrics"] for s, o in outcomes.items()}, timings, arrays)
    result.save(out)
    result.info["run_dir"] = str(out)
    log.info("saved %s", out)
    return result


def check_out_dir(out: Path, overwrite: bool) -> None:
    """Refuse to replace a finished run (a result.json in `out`) unless `overwrite`."""
    from .result import RESULT_FILE

    if not overwrite and (out / RESULT_FILE).exists():
        raise ConfigError(f"{out}: holds a finished run; pass --overwrite to replace it, or -o another folder")


def open_sequence(dataset: Any, sequence: str, frames: int | str | None) -> Sequence:
    """A dataset's sequence, cut to `frames` (N, or START:STOP[:STEP])."""
    from .runconfig import frames_slice, parse_frames

    seq = dataset.open(sequence)
    frames = parse_frames(frames)
    if frames is None:
        return seq
    if isinstance(frames, int):
        return HeadSequence(seq, frames)
    from .frames import SlicedSequence

    return SlicedSequence(seq, frames_slice(frames))


def run(config: RunConfig, out_dir: str | Path | None = None, command: str | None = None,
        overwrite: bool = True) -> Result:
    """Run one descriptor under one protocol on every sequence; save and return the Result.
    `command` is the command line recorded in the envelope; with `overwrite` False a finished
    run in the folder is an error (nothing is computed)."""
    import os

    from .progress import progress

    resolved = resolve(config)
    out = Path(out_dir) if out_dir is not None else resolved.run_dir()
    check_out_dir(out, overwrite)
    descriptor: Descriptor = registry.create("descriptor", config.descriptor, config.descriptor_conf)
    matcher = registry.create("matcher", config.matcher, config.matcher_conf)
    dataset = registry.create_dataset(config.dataset)
    available = dataset.sequences()
    for s in resolved.sequences:
        if s not in available:
            raise ConfigError(f"dataset {config.dataset!r} has no sequence {s!r}; available: {', '.join(available)}")
    seqs = {s: open_sequence(dataset, s, config.frames) for s in resolved.sequences}
    for s, seq in seqs.items():  # before any map is built
        check_measurable(s, len(seq), pose_xy_yaw(seq.poses), config.protocol)

    outcomes: dict[str, _SequenceOutcome] = {}
    notes: dict[str, dict[str, Any]] = {}
    for s in progress(resolved.sequences, desc=f"{config.descriptor} {config.protocol.name}", unit="seq"):
        seq = seqs[s]
        log.info("sequence %s: %d frames", s, len(seq))
        outcomes[s] = _run_sequence(seq, resolved, descriptor, matcher)
        if _dataset_notes(seq):
            notes[s] = _dataset_notes(seq)

    from .threads import kernel_threads

    timings = _timings(outcomes, resolved.rotations, kernel_threads(os.cpu_count() or 1))
    timings["describe_batch"] = SCAN_BATCH if "scan" in descriptor.inputs else DESCRIBE_BATCH
    return finish_run(
        resolved, {s: {"arrays": o.arrays, "metrics": o.metrics, "n_frames": o.n_frames} for s, o in outcomes.items()},
        fingerprint_fields(resolved, descriptor, matcher), timings, out,
        simulated=bool(getattr(dataset, "simulated", False)), command=command,
        dropped_points={s: o.dropped_points for s, o in outcomes.items()},
        param_hash={"descriptor": descriptor.param_hash(), "matcher": matcher.param_hash()},
        descriptor_conf=descriptor.conf, matcher_conf=matcher.conf,
        matcher_resolved={s: o.matcher_resolved for s, o in outcomes.items() if o.matcher_resolved},
        rotations=resolved.rotations, rotations_requested=config.rotations, map_frame=resolved.map_frame,
        **({"dataset_notes": notes} if notes else {}),
        **_query_scans(outcomes), **_own_matcher_fields(descriptor, config.matcher),
    )


def _own_matcher_fields(descriptor: Descriptor, matcher: str) -> dict[str, Any]:
    """result.json's `matched_by` (a descriptor that is its own matcher, and the matcher it
    replaced) and `versions` with the descriptor's libraries added."""
    out: dict[str, Any] = {}
    if descriptor.own_matcher:
        out["matched_by"] = {"descriptor": descriptor.name, "replaces_matcher": matcher}
    extra = descriptor.versions()
    if extra:
        from .result import versions

        out["versions"] = {**versions(), **extra}
    return out


def _query_scans(outcomes: dict[str, _SequenceOutcome]) -> dict[str, Any]:
    """result.json's `query_scans`: per sequence, where the queries' raw scans came from
    (lcdbench.mapping.view_scans.SCAN_SOURCES); absent for descriptors of maps only."""
    got = {s: o.query_scan for s, o in outcomes.items() if o.query_scan is not None}
    return {"query_scans": got} if got else {}
