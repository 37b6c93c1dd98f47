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
from .frames import HeadSequence, Sequence, pose_xy_yaw
from .maps import MapBatch
from .matcher import MatchGeometry
from .protocol import Protocol
from .result import Result
from .threads import one_blas_thread

log = logging.getLogger(__name__)

#: Frames described per forward batch (bounds memory on long sequences).
DESCRIBE_BATCH = 512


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

    def resolved_sequences(self) -> tuple[str, ...]:
        """The sequences to run: the given ones, else the protocol's test sequences."""
        return tuple(self.sequences) or tuple(self.protocol.test_sequences)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form."""
        d = asdict(self)
        d["protocol"] = self.protocol.to_dict()
        d["sequences"] = list(self.resolved_sequences())
        return d


def dataset_tag(spec: str) -> str:
    """A folder-safe tag of a dataset spec: `sim`, `kitti-dataset`, ..."""
    name, _, arg = spec.partition(":")
    tail = Path(arg).name if arg else ""
    return re.sub(r"[^A-Za-z0-9._-]+", "-", f"{name}-{tail}" if tail else name)


def run_name(descriptor: str, protocol: Protocol, matcher: str = defaults.MATCHER) -> str:
    """The run folder name; it encodes what varies across a grid (hloc-style)."""
    return f"{descriptor}__{protocol.name}__{matcher}__seed{protocol.seed}"


def default_run_dir(config: RunConfig, root: str | Path = defaults.RESULTS_DIR) -> Path:
    """results/<dataset>/<descriptor>__<protocol>__<matcher>__seed<k>[__<conf digest>]: runs with
    non-default parameters get their own folder, named by a digest of those parameters."""
    name = run_name(config.descriptor, config.protocol, config.matcher)
    overrides = {k: v for k, v in (("descriptor", config.descriptor_conf), ("matcher", config.matcher_conf),
                                   ("mapper", config.mapper_conf), ("frames", config.frames)) if v}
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
    return {
        "config": config.to_dict(),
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


@dataclass
class SequenceDistances:
    """One sequence of a run up to the distance matrix: what every matcher needs."""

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


def sequence_distances(
    seq: Sequence, protocol: Protocol, descriptor: Descriptor, mapper_conf: dict[str, Any] | None = None
) -> SequenceDistances:
    """Maps (cached), features and the query x reference distance matrix of one sequence."""
    from .mapping import extract_maps

    xy_yaw = pose_xy_yaw(seq.poses)
    viewpoints = {"ref": xy_yaw}
    if protocol.is_noisy:
        viewpoints["query"] = protocol.query_viewpoints(xy_yaw, seq.id)
    with one_blas_thread():
        maps = extract_maps(seq, viewpoints, descriptor.map_spec, descriptor.inputs, mapper_conf or None)
    from_cache = all(bool(m.extra.get("from_cache", False)) for m in maps.values())
    # The pass that built the maps recorded its cost (scan reading apart), also for cached maps.
    mapping_s = max(float(m.extra.get("mapping_s", np.nan)) for m in maps.values())
    scan_s = max(float(m.extra.get("scan_s", np.nan)) for m in maps.values())
    sets_in_pass = max(int(m.extra.get("sets_in_pass", 0)) for m in maps.values())
    dropped = max(int(m.extra.get("dropped_points", 0) or 0) for m in maps.values())

    t0 = time.perf_counter()
    f_ref = describe_all(descriptor, maps["ref"])
    f_query = describe_all(descriptor, maps["query"]) if "query" in maps else f_ref
    describe_s = time.perf_counter() - t0
    n_described = len(maps["ref"]) + (len(maps["query"]) if "query" in maps else 0)

    t0 = time.perf_counter()
    dist = descriptor.distance(f_query, f_ref)
    distance_s = time.perf_counter() - t0
    query_vp = viewpoints.get("query", xy_yaw)
    geometry = MatchGeometry(xy_yaw[:, :2], query_vp[:, :2], protocol.d_thresh_m)
    return SequenceDistances(
        seq.id, len(seq), xy_yaw, query_vp, dist, protocol.candidates(len(seq)), geometry,
        scan_s, sets_in_pass, mapping_s, describe_s, n_described, distance_s, from_cache, dropped,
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


def match_sequence(sd: SequenceDistances, protocol: Protocol, matcher: Any) -> tuple[dict[str, np.ndarray], float]:
    """Per-query arrays of one sequence under one matcher, and the matching wall time."""
    t0 = time.perf_counter()
    matches = matcher.match(sd.dist, sd.allowed, sd.geometry)
    matching_s = time.perf_counter() - t0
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
    return arrays, matching_s


def _run_sequence(
    seq: Sequence, config: RunConfig, descriptor: Descriptor, matcher: Any
) -> _SequenceOutcome:
    sd = sequence_distances(seq, config.protocol, descriptor, config.mapper_conf)
    arrays, matching_s = match_sequence(sd, config.protocol, matcher)
    metrics = _metrics(f"sequence {sd.seq_id}", config.protocol, arrays)
    return _SequenceOutcome(
        arrays, metrics, sd.n_frames, sd.scan_s, sd.sets_in_pass, sd.mapping_s, sd.describe_s, sd.n_described,
        sd.distance_s + matching_s, sd.maps_from_cache, matcher.resolved(), sd.dropped_points,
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
    available = dataset.sequences()
    for s in sequences:
        if s not in available:
            raise ConfigError(f"dataset {config.dataset!r} has no sequence {s!r}; available: {', '.join(available)}")

    outcomes: dict[str, _SequenceOutcome] = {}
    for s in progress(sequences, desc=f"{config.descriptor} {config.protocol.name}", unit="seq"):
        seq = dataset.open(s)
        if config.frames is not None:
            seq = HeadSequence(seq, config.frames)
        log.info("sequence %s: %d frames", s, len(seq))
        outcomes[s] = _run_sequence(seq, config, descriptor, matcher)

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

