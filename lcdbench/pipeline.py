"""One run, top to bottom: dataset -> local maps -> features -> distances -> matches -> metrics.

`run()` is what `lcdbench run` and every cell of `lcdbench bench` call.
"""

from __future__ import annotations

import functools
import logging
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import defaults, registry
from .descriptor import Descriptor
from .errors import ConfigError
from .hashing import digest
from .frames import HeadSequence, Sequence, dropped_points, pose_xy_yaw
from .maps import MapBatch
from .matcher import MatchGeometry
from .protocol import Protocol
from .result import Result
from .threads import one_blas_thread

log = logging.getLogger(__name__)

#: Frames described per forward batch (bounds memory on long sequences).
DESCRIBE_BATCH = 512
#: Frames per batch for descriptors of raw scans (~120k points each).
SCAN_BATCH = 32


@dataclass
class RunConfig:
    """Everything that determines a run; written resolved into result.json."""

    descriptor: str
    protocol: Protocol
    dataset: str = defaults.DATASET
    sequences: tuple[str, ...] = ()
    matcher: str = defaults.MATCHER
    descriptor_conf: dict[str, Any] = field(default_factory=dict)
    matcher_conf: dict[str, Any] = field(default_factory=dict)
    mapper_conf: dict[str, Any] = field(default_factory=dict)
    frames: int | None = None
    rotations: int = defaults.ROTATIONS

    def resolved_sequences(self) -> tuple[str, ...]:
        """The sequences to run: the given ones, else the dataset's own defaults (a folder or a
        bag: all of its sequences), else the protocol's test sequences."""
        return tuple(self.sequences) or _dataset_default_sequences(self.dataset) or tuple(self.protocol.test_sequences)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form."""
        d = asdict(self)
        d["protocol"] = self.protocol.to_dict()
        d["sequences"] = list(self.resolved_sequences())
        return d


def dataset_tag(spec: str) -> str:
    """A folder-safe tag of a dataset spec: `sim`, `kitti-dataset`, ..."""
    name, _, arg = spec.partition(":")
    path, sep, opts = arg.partition(",")  # folder:PATH,KEY=VALUE...: the options name the tag too
    tail = Path(path).name + (f"-{opts}" if sep else "") if arg else ""
    return re.sub(r"[^A-Za-z0-9._-]+", "-", f"{name}-{tail}" if tail else name)


def run_name(descriptor: str, protocol: Protocol, matcher: str = defaults.MATCHER,
             rotations: int = defaults.ROTATIONS, frame: str = defaults.MAP_FRAME) -> str:
    """The run folder name; it encodes what varies across a grid (hloc-style): `__rot<K>` for a
    rotation search (K > 1), `__<frame>` for a map frame other than the default."""
    name = f"{descriptor}__{protocol.name}__{matcher}__seed{protocol.seed}"
    if rotations != defaults.ROTATIONS:
        name += f"__rot{rotations}"
    if frame != defaults.MAP_FRAME:
        name += f"__{frame}"
    return name


def check_rotations(rotations: Any) -> int:
    """K of a rotation search, checked (an integer >= 1)."""
    if isinstance(rotations, bool) or not isinstance(rotations, (int, np.integer)) or rotations < 1:
        raise ConfigError(f"rotations must be an integer >= 1, got {rotations!r}")
    return int(rotations)


def effective_rotations(descriptor: str | type[Descriptor] | Descriptor, rotations: int) -> int:
    """The K a run of this descriptor searches: 1 for a rotation-invariant one."""
    cls = registry.load("descriptor", descriptor) if isinstance(descriptor, str) else descriptor
    return 1 if getattr(cls, "rotation_invariant", False) else check_rotations(rotations)


def map_frame_of(config: RunConfig) -> str:
    """The resolved map frame of a run (mapper option `frame`)."""
    from .mapping.build import map_frame

    return map_frame(config.mapper_conf)


def default_run_dir(config: RunConfig, root: str | Path = defaults.RESULTS_DIR) -> Path:
    """results/<dataset>/<descriptor>__<protocol>__<matcher>__seed<k>[__rot<K>][__world][__<conf
    digest>]: runs with non-default parameters get their own folder, named by a digest of those
    parameters (the map frame and the effective rotation count are named in full instead)."""
    name = run_name(config.descriptor, config.protocol, config.matcher,
                    effective_rotations(config.descriptor, config.rotations), map_frame_of(config))
    mapper = {k: v for k, v in config.mapper_conf.items() if k != "frame"}
    overrides = {k: v for k, v in (("descriptor", config.descriptor_conf), ("matcher", config.matcher_conf),
                                   ("mapper", mapper), ("frames", config.frames)) if v}
    if overrides or config.sequences:
        name += "__" + digest({**overrides, "sequences": list(config.sequences)}, 8)
    return Path(root) / dataset_tag(config.dataset) / name


def fingerprint_fields(config: RunConfig, descriptor: Descriptor | None = None, matcher: Any = None) -> dict[str, Any]:
    """Everything that determines a run's numbers (issue 15): the resolved config, the plugins'
    parameter hashes (weights hashes included), the identity of every sequence, the lcdbench
    version. Two runs with equal fields give the same numbers. Sequence identities are looked up
    once per process (a bench asks for them for every cell)."""
    from . import __version__

    descriptor = descriptor or registry.create("descriptor", config.descriptor, config.descriptor_conf)
    matcher = matcher or registry.create("matcher", config.matcher, config.matcher_conf)
    cfg = config.to_dict()
    # the K actually searched (1 for a rotation-invariant descriptor); keys added later enter
    # only when not at their default, so earlier runs keep their fingerprint
    cfg["rotations"] = effective_rotations(descriptor, config.rotations)
    if cfg["rotations"] == defaults.ROTATIONS:
        del cfg["rotations"]
    return {
        "config": cfg,
        "descriptor": descriptor.param_hash(),
        "matcher": matcher.param_hash(),
        "sequence_identities": {s: _sequence_identity(config.dataset, s) for s in config.resolved_sequences()},
        "lcdbench_version": __version__,
    }


def fingerprint(fields: dict[str, Any]) -> str:
    """Digest of fingerprint_fields."""
    return digest(fields, 16)


def fingerprint_diff(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """The fingerprint fields in which `a` and `b` differ, `config` broken down into
    `config.<key>` (e.g. ['descriptor', 'config.frames'])."""
    diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    ca, cb = a.get("config"), b.get("config")
    if "config" in diff and isinstance(ca, dict) and isinstance(cb, dict):
        diff = [k for k in diff if k != "config"] + [
            f"config.{k}" for k in sorted(set(ca) | set(cb)) if ca.get(k) != cb.get(k)
        ]
    return diff


@functools.lru_cache(maxsize=None)
def _dataset_default_sequences(spec: str) -> tuple[str, ...]:
    # only datasets that define default_sequences (folder, rosbag) are opened for it
    if not hasattr(registry.load("dataset", spec.partition(":")[0]), "default_sequences"):
        return ()
    return tuple(registry.create_dataset(spec).default_sequences() or ())


def _dataset_notes(seq: Sequence) -> dict[str, Any]:
    """What the reader records about a sequence (e.g. where its poses came from), following
    wrappers (`.base`) down to the reader."""
    while seq is not None:
        notes = getattr(seq, "notes", None)
        if isinstance(notes, dict):
            return dict(notes)
        seq = getattr(seq, "base", None)
    return {}


@functools.lru_cache(maxsize=None)
def _sequence_identity(dataset: str, sequence: str) -> str:
    return registry.create_dataset(dataset).open(sequence).identity()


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


@dataclass
class SequenceDistances:
    """One sequence of a run up to the distance matrix: what every matcher needs.
    With a rotation search, `rotation_argmin` (n_query, n_ref) holds the heading index k that
    gave each distance."""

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


def _describe_sets(seq: Sequence, descriptor: Descriptor, viewpoints: dict[str, np.ndarray], sets: dict[str, Any],
                   mapper_conf: dict[str, Any] | None) -> tuple[dict[str, np.ndarray], dict[str, float], float]:
    """Features of every named set (map sets from `sets`; for the `scan` input, the viewpoints
    in the map frame), each scan read once for all sets; also the describe seconds per set and
    the seconds spent turning scans into viewpoint frames."""
    from .mapping.build import mapper_conf_for, scan_batch

    n = len(seq)
    spec = descriptor.map_spec
    res = mapper_conf_for(spec, mapper_conf)["resolution_m"]
    needs_scan = "scan" in descriptor.inputs
    step = SCAN_BATCH if needs_scan else DESCRIBE_BATCH
    parts: dict[str, list[np.ndarray]] = {name: [] for name in viewpoints}
    spent = dict.fromkeys(viewpoints, 0.0)
    scan_cost = 0.0
    for a in range(0, n, step):
        b = min(n, a + step)
        scans = {}
        if needs_scan:
            scans, cost = scan_batch(seq, range(a, b), viewpoints)
            scan_cost += cost
        for name in viewpoints:
            batch = sets[name].batch(descriptor.inputs, spec, res, slice(a, b)) if name in sets else MapBatch()
            if needs_scan:
                batch.scan, batch.scan_offsets = scans[name].scan, scans[name].scan_offsets
            t0 = time.perf_counter()
            parts[name].append(descriptor.describe(batch))
            spent[name] += time.perf_counter() - t0
    feats = {name: np.concatenate(p) if p else np.zeros((0, 0), np.float32) for name, p in parts.items()}
    return feats, spent, scan_cost


def sequence_distances(
    seq: Sequence, protocol: Protocol, descriptor: Descriptor, mapper_conf: dict[str, Any] | None = None,
    rotations: int = defaults.ROTATIONS, stream: bool = False,
) -> SequenceDistances:
    """Maps (cached), features and the query x reference distance matrix of one sequence.

    With rotations = K > 1 (and a descriptor that is not rotation invariant) the queries are
    described at their K headings (+ 2 pi k / K, cut in the mapping pass) and the distance is
    Descriptor.rotation_distance over them (by default the minimum). With `stream` (and no
    rotation search) no matrix is computed: `stream` of the result serves the distances by
    blocks of query rows to the streaming matcher path."""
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
    # The pass that built the maps recorded its cost (scan reading apart), also for cached maps.
    def most(key: str, default: float = 0.0) -> float:
        return max([float(m.timing.get(key, np.nan)) for m in sets.values()] or [default])

    from_cache = bool(sets) and all(m.from_cache for m in sets.values())  # no maps (scan input only): False
    mapping_s, scan_s, cut_s = most("mapping_s"), most("scan_s"), most("cut_s")
    sets_in_pass = int(most("sets_in_pass", 0))
    dropped = int(max([int(m.timing.get("dropped_points", 0) or 0) for m in sets.values()] or [0]))

    timed = TimedSequence(seq)
    feats, spent, scan_cost = _describe_sets(timed, descriptor, all_vps, sets, mapper_conf or None)
    if "scan" in descriptor.inputs:
        scan_s += timed.read_s
        mapping_s += scan_cost
        dropped = max(dropped, dropped_points(seq))
    describe_s = sum(spent.values())
    query_describe_s = sum(spent[k] for k in qkeys)
    n_described = sum(len(f) for f in feats.values())

    t0 = time.perf_counter()
    argmin = source = None
    if K == 1 and stream:
        from .matchers.streaming import FeatureRows

        source = FeatureRows(descriptor, feats[qname], feats["ref"],
                             protocol.exclusion_frames if protocol.mode == "revisit" else None)
        dist = np.zeros((0, 0), np.float32)
    elif K == 1:
        dist = descriptor.distance(feats[qname], feats["ref"])
    else:
        dist, argmin = descriptor.rotation_distance(np.stack([feats[k] for k in qkeys]), feats["ref"])
    distance_s = time.perf_counter() - t0
    query_vp = viewpoints.get("query", xy_yaw)
    geometry = MatchGeometry(xy_yaw[:, :2], query_vp[:, :2], protocol.d_thresh_m)
    return SequenceDistances(
        seq.id, len(seq), xy_yaw, query_vp, dist, None if source is not None else protocol.candidates(len(seq)),
        geometry, scan_s, sets_in_pass, mapping_s, describe_s, n_described, distance_s, from_cache, dropped,
        K, argmin, cut_s, query_describe_s, source,
    )


def _metrics(where: str, protocol: Protocol, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    """lcd_metrics, its warnings turned into one log line each, naming the sequence and saying
    when a revisit stretch has no loop at all."""
    import warnings

    from .metrics import lcd_metrics

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m = lcd_metrics(arrays["score"], arrays["correct"], arrays["has_true_match"], arrays["pred_ref"] >= 0)
    if protocol.mode == "revisit" and not np.asarray(arrays["has_true_match"]).any():
        log.warning("%s: no frame revisits an earlier one (within %g m, outside %d frames): recall, AUC, F1 and AP "
                    "are undefined (NaN)", where, protocol.d_thresh_m, protocol.exclusion_frames)
    else:
        for w in caught:
            log.warning("%s: %s", where, w.message)
    return m


def match_sequence(sd: SequenceDistances, protocol: Protocol, matcher: Any,
                   executor: Any = None) -> tuple[dict[str, np.ndarray], float]:
    """Per-query arrays of one sequence under one matcher, and the matching wall time; with
    `sd.stream` by the streaming path (its query blocks on `executor`, e.g. dask, when given)."""
    t0 = time.perf_counter()
    if sd.stream is not None:
        from .matchers.streaming import stream_match

        matches = stream_match(matcher, sd.stream, sd.geometry, executor)
    else:
        matches = matcher.match(sd.dist, sd.allowed, sd.geometry)
    matching_s = time.perf_counter() - t0
    return query_arrays(sd, protocol, matches), matching_s


def query_arrays(sd: SequenceDistances, protocol: Protocol, matches: Any) -> dict[str, np.ndarray]:
    """The per-query arrays (arrays.npz) of one sequence from its matches."""
    n = sd.n_frames
    arrays = {
        "sequence": np.array([sd.seq_id] * n),
        "query_index": np.arange(n, dtype=np.int64),
        "pred_ref": matches.pred_ref,
        "score": matches.score,
        "correct": protocol.is_correct(sd.xy_yaw, matches.pred_ref),
        "has_true_match": protocol.true_matches(sd.xy_yaw),
        "query_viewpoint": sd.query_viewpoint,
        "true_xy_yaw": sd.xy_yaw,
    }
    if sd.rotation_argmin is not None:
        arrays["rotation_argmin"] = _matched_rotation(sd, matches.pred_ref)
    return arrays


def _matched_rotation(sd: SequenceDistances, pred_ref: np.ndarray) -> np.ndarray:
    """Per query, the heading index k of the rotation search at the matched reference (at the
    nearest reference when the matcher matched none; -1 when there is no reference)."""
    n = sd.n_frames
    if sd.rotation_argmin is None or sd.dist.size == 0:
        return np.full(n, -1, np.int64)
    ref = np.where(pred_ref >= 0, pred_ref, np.argmin(sd.dist, axis=1))
    return sd.rotation_argmin[np.arange(n), ref].astype(np.int64)


def _run_sequence(
    seq: Sequence, config: RunConfig, descriptor: Descriptor, matcher: Any
) -> _SequenceOutcome:
    from .matchers.streaming import streams

    sd = sequence_distances(seq, config.protocol, descriptor, config.mapper_conf, config.rotations,
                            stream=streams(matcher, len(seq)))
    arrays, matching_s = match_sequence(sd, config.protocol, matcher)
    metrics = _metrics(f"sequence {sd.seq_id}", config.protocol, arrays)
    return _SequenceOutcome(
        arrays, metrics, sd.n_frames, sd.scan_s, sd.sets_in_pass, sd.mapping_s, sd.describe_s, sd.n_described,
        sd.distance_s + matching_s, sd.maps_from_cache, matcher.resolved(), sd.dropped_points, sd.cut_s,
        sd.query_describe_s,
    )


def run(config: RunConfig, out_dir: str | Path | None = None, command: str | None = None) -> Result:
    """Run one descriptor under one protocol on every sequence; save and return the Result.
    `command` is the command line recorded in the envelope."""
    from .progress import progress

    descriptor: Descriptor = registry.create("descriptor", config.descriptor, config.descriptor_conf)
    matcher = registry.create("matcher", config.matcher, config.matcher_conf)
    dataset = registry.create_dataset(config.dataset)
    sequences = config.resolved_sequences()
    if config.frames is not None and config.frames < 2:
        raise ConfigError(f"--frames must be >= 2, got {config.frames}")
    rotations = effective_rotations(descriptor, config.rotations)
    frame = map_frame_of(config)
    available = dataset.sequences()
    for s in sequences:
        if s not in available:
            raise ConfigError(f"dataset {config.dataset!r} has no sequence {s!r}; available: {', '.join(available)}")

    outcomes: dict[str, _SequenceOutcome] = {}
    notes: dict[str, dict[str, Any]] = {}
    for s in progress(sequences, desc=f"{config.descriptor} {config.protocol.name}", unit="seq"):
        seq = dataset.open(s)
        if config.frames is not None:
            seq = HeadSequence(seq, config.frames)
        log.info("sequence %s: %d frames", s, len(seq))
        outcomes[s] = _run_sequence(seq, config, descriptor, matcher)
        if _dataset_notes(seq):
            notes[s] = _dataset_notes(seq)

    arrays = {k: np.concatenate([o.arrays[k] for o in outcomes.values()]) for k in next(iter(outcomes.values())).arrays}
    metrics = _metrics("all sequences", config.protocol, arrays)
    n_frames = sum(o.n_frames for o in outcomes.values())
    timings = {
        "scan_ms_per_frame": 1e3 * sum(o.scan_s for o in outcomes.values()) / n_frames,
        "mapping_ms_per_frame": 1e3 * sum(o.mapping_s for o in outcomes.values()) / n_frames,
        "descriptor_ms_per_frame": 1e3 * sum(o.describe_s for o in outcomes.values())
        / max(1, sum(o.n_described for o in outcomes.values())),
        "matching_ms_total": 1e3 * sum(o.matching_s for o in outcomes.values()),
        "maps_from_cache": all(o.maps_from_cache for o in outcomes.values()),
        "viewpoint_sets_per_mapping_pass": max(o.sets_in_pass for o in outcomes.values()),
        # cutting every viewpoint set's maps from the local map (part of mapping), and describing
        # the query sets (all K headings of a rotation search), per query frame
        "cut_ms_per_frame": 1e3 * sum(o.cut_s for o in outcomes.values()) / n_frames,
        "query_describe_ms_per_frame": 1e3 * sum(o.query_describe_s for o in outcomes.values()) / n_frames,
        "rotations": rotations,
    }
    info = Result.make_info(
        descriptor=config.descriptor,
        protocol=config.protocol.name,
        matcher=config.matcher,
        dataset=config.dataset,
        simulated=bool(getattr(dataset, "simulated", False)),
        sequences=list(sequences),
        n_frames={s: o.n_frames for s, o in outcomes.items()},
        dropped_points={s: o.dropped_points for s, o in outcomes.items()},
        seed=config.protocol.seed,
        config=config.to_dict(),
        command=command,
        param_hash={"descriptor": descriptor.param_hash(), "matcher": matcher.param_hash()},
        descriptor_conf=descriptor.conf,
        matcher_conf=matcher.conf,
        matcher_resolved={s: o.matcher_resolved for s, o in outcomes.items() if o.matcher_resolved},
        rotations=rotations,
        rotations_requested=config.rotations,
        map_frame=frame,
        **({"dataset_notes": notes} if notes else {}),
    )
    fields = fingerprint_fields(config, descriptor, matcher)
    info["fingerprint"] = fingerprint(fields)
    info["fingerprint_fields"] = fields
    result = Result(info, metrics, {s: o.metrics for s, o in outcomes.items()}, timings, arrays)
    out = Path(out_dir) if out_dir is not None else default_run_dir(config)
    result.save(out)
    result.info["run_dir"] = str(out)
    log.info("saved %s", out)
    return result

