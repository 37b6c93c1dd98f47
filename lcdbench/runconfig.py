"""The run configuration: what a user asked for (`RunConfig`), resolved once (`resolve`) into what
a run does (`ResolvedRun`), and what follows from it: the run folder's name, the fingerprint that
decides whether a stored result is still current, and the difference between two fingerprints.

`pipeline` (the engine), `bench`, `score` and `reporting` all take these from here; none of them
works out the effective rotation count, the map frame or the sequences on its own.
"""

from __future__ import annotations

import dataclasses
import functools
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from . import defaults, registry
from .errors import ConfigError
from .hashing import digest
from .protocol import Protocol

#: The `--frames` forms: N (the first N frames) or START:STOP[:STEP].
_FRAMES = re.compile(r"(\d*):(\d*)(?::(\d+))?")


def parse_frames(value: int | str | None) -> int | str | None:
    """A `--frames` value checked: None, an integer N >= 2 (the first N frames), or
    `START:STOP[:STEP]` (a Python slice of the frames; STOP may be empty) kept as its canonical
    text. Raises ConfigError naming the option."""
    if value is None:
        return None
    if isinstance(value, str) and value.strip().isdigit():
        value = int(value)
    if isinstance(value, bool):
        raise ConfigError(f"--frames must be N or START:STOP[:STEP], got {value!r}")
    if isinstance(value, int):
        if value < 2:
            raise ConfigError(f"--frames must be >= 2, got {value}")
        return value
    m = _FRAMES.fullmatch(str(value).strip())
    if not m:
        raise ConfigError(f"--frames must be N or START:STOP[:STEP] (non-negative integers), got {value!r}")
    start, stop, step = int(m.group(1) or 0), (int(m.group(2)) if m.group(2) else None), int(m.group(3) or 1)
    if step < 1:
        raise ConfigError(f"--frames: STEP must be >= 1, got {value!r}")
    if stop is not None and stop <= start:
        raise ConfigError(f"--frames: STOP must be greater than START, got {value!r}")
    if stop is not None and len(range(start, stop, step)) < 2:
        raise ConfigError(f"--frames {value!r} selects fewer than 2 frames")
    if start == 0 and step == 1 and stop is not None:
        return stop  # the head form: the same run as --frames STOP
    return f"{start}:{'' if stop is None else stop}:{step}"


def frames_slice(frames: int | str | None) -> slice | None:
    """The frames a run uses as a slice (None: all of them)."""
    if frames is None:
        return None
    if isinstance(frames, int):
        return slice(0, frames, 1)
    start, stop, step = frames.split(":")
    return slice(int(start), int(stop) if stop else None, int(step))


def check_rotations(rotations: Any) -> int:
    """K of a rotation search, checked (an integer >= 1)."""
    import numpy as np

    if isinstance(rotations, bool) or not isinstance(rotations, (int, np.integer)) or rotations < 1:
        raise ConfigError(f"--rotations: K must be an integer >= 1, got {rotations!r}")
    return int(rotations)


@dataclass
class RunConfig:
    """Everything a user chose for a run; each option is checked here, once, when the
    configuration is made. Written resolved into result.json."""

    descriptor: str
    protocol: Protocol
    dataset: str = defaults.DATASET
    sequences: tuple[str, ...] = ()
    matcher: str = defaults.MATCHER
    descriptor_conf: dict[str, Any] = field(default_factory=dict)
    matcher_conf: dict[str, Any] = field(default_factory=dict)
    #: Mapper options; the map frame rides here as `frame` (absent: defaults.MAP_FRAME).
    mapper_conf: dict[str, Any] = field(default_factory=dict)
    frames: int | str | None = None
    rotations: int = defaults.ROTATIONS

    def __post_init__(self) -> None:
        from .mapping.build import map_frame

        self.sequences = tuple(self.sequences)
        self.frames = parse_frames(self.frames)
        self.rotations = check_rotations(self.rotations)
        self.mapper_conf = dict(self.mapper_conf)
        try:
            map_frame(self.mapper_conf)
        except ConfigError as e:
            raise ConfigError(f"--map-frame: {e}") from None
        if not isinstance(self.protocol, Protocol):
            raise ConfigError(f"protocol must be a Protocol, got {type(self.protocol).__name__}")

    @property
    def map_frame(self) -> str:
        """The map frame asked for (`heading` or `world`)."""
        return str(self.mapper_conf.get("frame", defaults.MAP_FRAME))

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


@dataclass(frozen=True)
class ResolvedRun:
    """A configuration resolved once: the K actually searched (1 for a rotation-invariant
    descriptor), the map frame and the sequences. Everything downstream reads these."""

    config: RunConfig
    rotations: int
    map_frame: str
    sequences: tuple[str, ...]

    @property
    def name(self) -> str:
        """The run folder's base name (see run_name)."""
        return run_name(self.config.descriptor, self.config.protocol, self.config.matcher, self.rotations,
                        self.map_frame)

    def run_dir(self, root: str | Path = defaults.RESULTS_DIR) -> Path:
        """results/<dataset>/<name>[__<digest of non-default parameters>] (see default_run_dir)."""
        c = self.config
        name = self.name
        mapper = {k: v for k, v in c.mapper_conf.items() if k != "frame"}
        overrides = {k: v for k, v in (("descriptor", c.descriptor_conf), ("matcher", c.matcher_conf),
                                       ("mapper", mapper), ("frames", c.frames)) if v}
        if overrides or c.sequences:
            name += "__" + digest({**overrides, "sequences": list(c.sequences)}, 8)
        return Path(root) / dataset_tag(c.dataset) / name


def resolve(config: RunConfig) -> ResolvedRun:
    """Work out once what the configuration means for a run."""
    k = effective_rotations(config.descriptor, config.rotations)
    return ResolvedRun(config, k, config.map_frame, config.resolved_sequences())


def effective_rotations(descriptor: Any, rotations: int) -> int:
    """The K a run of this descriptor (name, class or instance) searches: 1 for a
    rotation-invariant one."""
    cls = registry.load("descriptor", descriptor) if isinstance(descriptor, str) else descriptor
    return 1 if getattr(cls, "rotation_invariant", False) else check_rotations(rotations)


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


def default_run_dir(config: RunConfig, root: str | Path = defaults.RESULTS_DIR) -> Path:
    """results/<dataset>/<descriptor>__<protocol>__<matcher>__seed<k>[__rot<K>][__world][__<conf
    digest>]: runs with non-default parameters get their own folder, named by a digest of those
    parameters (the map frame and the effective rotation count are named in full instead)."""
    return resolve(config).run_dir(root)


def fingerprint_fields(run: RunConfig | ResolvedRun, descriptor: Any = None, matcher: Any = None) -> dict[str, Any]:
    """Everything that determines a run's numbers: the resolved config, the plugins' parameter
    hashes (weights hashes included), the plugins' code (`descriptor_code`, `matcher_code`,
    `dataset_code`: a digest of their source and their distribution's version), the identity of
    every sequence, the lcdbench version. Two runs with equal fields give the same numbers.
    lcdbench's own source and commit are provenance, not fields (see `provenance`)."""
    from . import __version__
    from .provenance import plugin_code

    resolved = run if isinstance(run, ResolvedRun) else resolve(run)
    config = resolved.config
    descriptor = descriptor or registry.create("descriptor", config.descriptor, config.descriptor_conf)
    matcher = matcher or registry.create("matcher", config.matcher, config.matcher_conf)
    dataset_name = config.dataset.partition(":")[0]
    cfg = config.to_dict()
    # the K actually searched; keys added later enter only when not at their default
    cfg["rotations"] = resolved.rotations
    if cfg["rotations"] == defaults.ROTATIONS:
        del cfg["rotations"]
    if cfg.get("frames") is None:
        del cfg["frames"]
    return {
        "config": cfg,
        "descriptor": descriptor.param_hash(),
        "matcher": matcher.param_hash(),
        "descriptor_code": plugin_code(type(descriptor), registry.distribution("descriptor", config.descriptor)),
        "matcher_code": plugin_code(type(matcher), registry.distribution("matcher", config.matcher)),
        "dataset_code": plugin_code(registry.load("dataset", dataset_name),
                                    registry.distribution("dataset", dataset_name)),
        "sequence_identities": {s: sequence_identity(config.dataset, s) for s in resolved.sequences},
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


def with_d_thresh(protocol: Protocol, d_thresh_m: float | None) -> Protocol:
    """The protocol with its match radius overridden (`--d-thresh`); the name gains `@d<m>` so
    that runs with another radius never share a folder. None: unchanged."""
    if d_thresh_m is None:
        return protocol
    from .protocol import format_number

    if isinstance(d_thresh_m, bool) or not isinstance(d_thresh_m, (int, float)) or not d_thresh_m > 0:
        raise ConfigError(f"--d-thresh must be a number of metres > 0, got {d_thresh_m!r}")
    if float(d_thresh_m) == protocol.d_thresh_m:
        return protocol
    base = protocol.name.split("@d")[0]
    return dataclasses.replace(protocol, d_thresh_m=float(d_thresh_m), name=f"{base}@d{format_number(d_thresh_m)}")


@functools.lru_cache(maxsize=None)
def _dataset_default_sequences(spec: str) -> tuple[str, ...]:
    # only datasets that define default_sequences (folder, rosbag) are opened for it
    if not hasattr(registry.load("dataset", spec.partition(":")[0]), "default_sequences"):
        return ()
    return tuple(registry.create_dataset(spec).default_sequences() or ())


@functools.lru_cache(maxsize=None)
def sequence_identity(dataset: str, sequence: str) -> str:
    """A sequence's identity, looked up once per process (a bench asks for it for every cell)."""
    return registry.create_dataset(dataset).open(sequence).identity()
