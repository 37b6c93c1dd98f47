"""Evaluation protocols: how query viewpoints are perturbed and what counts as a true match.

Protocols are TOML files (the installed `lcdbench/protocols/` folder, folders named in
`LCDBENCH_PROTOCOL_PATH`, or a path given directly); any name `T{t}_R{r}` parses to a
viewpoint protocol, `revisit_d{d}` to a revisit protocol with that distance threshold and
`revisit_T{t}_R{r}` (or `revisit_d{d}_T{t}_R{r}`) to a revisit protocol whose queries are seen
from perturbed viewpoints, and `revisit_ov{o}` (`revisit_ov{o}_T{t}_R{r}`) to a revisit protocol
whose loops are the pairs whose scans overlap by at least o (OverlapNet's rule).

Ground truth (revisit mode; lcdbench.truth computes it): a reference is a candidate when it lies
more than `exclusion_frames` frames before the query (and, when set, more than `exclusion_s`
seconds and `exclusion_m` metres travelled); under `truth = "distance"` a candidate within
`d_thresh_m` (<=) on the ground plane (`distance_dims = 2`) or in 3D (3) is a loop; under
`truth = "overlap"` a candidate within `overlap_radius_m` whose scans overlap by at least
`overlap_threshold` (range tolerance `overlap_tolerance_m`) is. The rules beyond the ground plane
and frames need the sequence itself: `Protocol.ground_truth(seq)`.

Protocol families (`ProtocolFamily`) are named lists of protocols runnable as one name in
`lcdbench bench --protocols`: `paper` (the six of the paper's tables) and the TOML files in the
`families/` subfolder of every protocol folder (`sweep-heading`, `sweep-translation`,
`revisit-grid`, ...). A family with an `axis` is a noise sweep: its members differ only in that
amplitude, and `lcdbench report` draws robustness curves against it.
"""

from __future__ import annotations

import dataclasses
import os
import re
import tomllib
import zlib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from .errors import ConfigError
from .registry import closest

#: The paper's six noise settings, in the order of its tables.
PAPER_PROTOCOLS = ("T1_R1", "T5_R1", "T10_R1", "T1_R1.5", "T5_R1.5", "T10_R1.5")

_NUM = r"(\d+(?:\.\d+)?)"
# fullmatch only: `$` alone would also accept a trailing newline.
_VIEWPOINT_NAME = re.compile(rf"T{_NUM}_R{_NUM}")
_REVISIT_NAME = re.compile(rf"revisit(?:_d{_NUM})?(?:_ov{_NUM})?(?:_T{_NUM}_R{_NUM})?")
_MODES = ("viewpoint", "revisit")
_NOISES = ("uniform", "gaussian")
_TRUTHS = ("distance", "overlap")
#: Ground-truth fields and their defaults (the rule every protocol had before them): a field at
#: its default is left out of to_dict(), so runs of older protocols keep their fingerprints.
TRUTH_DEFAULTS = {"truth": "distance", "distance_dims": 2, "exclusion_s": 0.0, "exclusion_m": 0.0,
                  "overlap_threshold": 0.3, "overlap_tolerance_m": 1.0, "overlap_radius_m": 25.0}


def format_number(x: float) -> str:
    """The shortest positional form of a number that round-trips (10.0 -> "10", 1.5 -> "1.5"),
    as protocol names write it."""
    # `:g` would round to 6 digits and switch to exponents, which the name pattern does not accept.
    return np.format_float_positional(float(x), trim="-")


_fmt = format_number


@dataclass(frozen=True)
class Protocol:
    """One evaluation protocol (docs/design.md, "Protocols").

    viewpoint mode: reference = the sequence at its true poses, query = the same frames seen from
    perturbed viewpoints (dx, dy ~ U(-t, t), dtheta ~ U(-r, r) per frame for `uniform`; for
    `gaussian` the same amplitudes are standard deviations). revisit mode: queries are matched
    to earlier frames outside `exclusion_frames`. A match is correct when the matched reference
    lies within `d_thresh_m` of the query's true position on the ground plane (in 3D with
    `distance_dims` 3), or under `truth` overlap when it is a loop pair (module doc).
    """

    name: str
    mode: str = "viewpoint"
    translation_m: float = 0.0
    heading_rad: float = 0.0
    noise: str = "uniform"
    seed: int = 0
    d_thresh_m: float = 5.0
    exclusion_frames: int = 50
    test_sequences: tuple[str, ...] = ("00", "09", "10")
    description: str = ""
    truth: str = "distance"
    distance_dims: int = 2
    exclusion_s: float = 0.0
    exclusion_m: float = 0.0
    overlap_threshold: float = 0.3
    overlap_tolerance_m: float = 1.0
    overlap_radius_m: float = 25.0

    def __post_init__(self) -> None:
        where = f"protocol {self.name!r}"
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"{where}: name must be a non-empty string")
        if self.mode not in _MODES:
            raise ConfigError(f"{where}: mode must be one of {_MODES}, got {self.mode!r}")
        if self.noise not in _NOISES:
            raise ConfigError(f"{where}: noise must be one of {_NOISES}, got {self.noise!r}")
        for key in ("translation_m", "heading_rad", "d_thresh_m"):
            v = getattr(self, key)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not np.isfinite(v) or v < 0:
                raise ConfigError(f"{where}: {key} must be a finite number >= 0, got {v!r}")
        if self.d_thresh_m <= 0:
            raise ConfigError(f"{where}: d_thresh_m must be > 0")
        for key in ("exclusion_frames", "seed"):
            v = getattr(self, key)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ConfigError(f"{where}: {key} must be an integer >= 0, got {v!r}")
        if not self.test_sequences or not all(isinstance(s, str) for s in self.test_sequences):
            raise ConfigError(f"{where}: test_sequences must be a non-empty list of strings")
        if not isinstance(self.description, str):
            raise ConfigError(f"{where}: description must be a string")
        self._check_truth(where)

    def _check_truth(self, where: str) -> None:
        if self.truth not in _TRUTHS:
            raise ConfigError(f"{where}: truth must be one of {_TRUTHS}, got {self.truth!r}")
        if not isinstance(self.distance_dims, int) or isinstance(self.distance_dims, bool) or self.distance_dims not in (2, 3):
            raise ConfigError(f"{where}: distance_dims must be 2 (ground plane) or 3, got {self.distance_dims!r}")
        for key in ("exclusion_s", "exclusion_m", "overlap_threshold", "overlap_tolerance_m", "overlap_radius_m"):
            v = getattr(self, key)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not np.isfinite(v) or v < 0:
                raise ConfigError(f"{where}: {key} must be a finite number >= 0, got {v!r}")
        if not 0 < self.overlap_threshold <= 1:
            raise ConfigError(f"{where}: overlap_threshold must be in (0, 1], got {self.overlap_threshold!r}")
        if self.overlap_tolerance_m <= 0 or self.overlap_radius_m <= 0:
            raise ConfigError(f"{where}: overlap_tolerance_m and overlap_radius_m must be > 0")
        changed = sorted(k for k, v in TRUTH_DEFAULTS.items() if getattr(self, k) != v)
        if changed and self.mode != "revisit":
            raise ConfigError(f"{where}: ground-truth option(s) {changed} apply to revisit protocols only")

    def __str__(self) -> str:
        return self.name

    @property
    def is_noisy(self) -> bool:
        """Whether query viewpoints differ from the true poses."""
        return self.translation_m > 0 or self.heading_rad > 0

    @property
    def exclusion(self) -> int | None:
        """The revisit exclusion in frames (a query's candidates lie more than this many frames
        before it), or None in viewpoint mode, where every frame is a candidate."""
        return self.exclusion_frames if self.mode == "revisit" else None

    def with_seed(self, seed: int) -> "Protocol":
        """The same protocol with another noise seed."""
        return dataclasses.replace(self, seed=int(seed))

    def to_dict(self) -> dict:
        """Plain-data form, as written in a run's config."""
        d = dataclasses.asdict(self)
        d["test_sequences"] = list(self.test_sequences)
        for k, v in TRUTH_DEFAULTS.items():
            if d[k] == v:
                del d[k]
        return d

    # -- viewpoints -------------------------------------------------------------------------
    def query_viewpoints(self, xy_yaw: np.ndarray, sequence: str) -> np.ndarray:
        """Perturbed query viewpoints (n, 3) world x, y, heading from the true ones (n, 3)."""
        xy_yaw = np.asarray(xy_yaw, dtype=np.float64)
        n = xy_yaw.shape[0]
        rng = np.random.default_rng([self.seed, zlib.crc32(sequence.encode())])
        # One (dx, dy, dtheta) row per frame, in frame order: frame i's noise does not depend
        # on how many frames follow it (a prefix of the sequence sees the same perturbation).
        if self.noise == "uniform":
            unit = rng.uniform(-1.0, 1.0, size=(n, 3))
        else:
            unit = rng.standard_normal(size=(n, 3))
        noise = unit * np.array([self.translation_m, self.translation_m, self.heading_rad])
        out = xy_yaw.copy()
        out[:, :2] += noise[:, :2]
        th = out[:, 2] + noise[:, 2]
        out[:, 2] = np.arctan2(np.sin(th), np.cos(th))
        return out

    # -- ground truth -----------------------------------------------------------------------
    @property
    def truth_rule(self):  # -> lcdbench.truth.ground_truth.TruthRule
        """The ground-truth rule of this revisit protocol (lcdbench.truth)."""
        from .truth.ground_truth import TruthRule
        from .truth.rules import Exclusion

        overlap = self.truth == "overlap"
        return TruthRule(self.truth, self.overlap_radius_m if overlap else self.d_thresh_m, self.distance_dims,
                         Exclusion(self.exclusion_frames, self.exclusion_s, self.exclusion_m),
                         self.overlap_threshold, self.overlap_tolerance_m)

    @property
    def needs_sequence(self) -> bool:
        """Whether the ground truth needs more than ground-plane positions and frame indices (3D
        distance, a seconds or metres exclusion, the overlap rule): then only
        ground_truth(seq) gives it, and candidates / true_matches / is_correct refuse."""
        return self.mode == "revisit" and any(getattr(self, k) != TRUTH_DEFAULTS[k] for k in
                                              ("truth", "distance_dims", "exclusion_s", "exclusion_m"))

    def _ground_plane_only(self, what: str) -> None:
        if self.needs_sequence:
            raise ConfigError(f"protocol {self.name}: {what} from ground-plane positions alone cannot honour its "
                              f"ground truth ({self.truth_rule.describe()}); it needs the sequence: "
                              "Protocol.ground_truth(seq)")

    def ground_truth(self, seq):  # -> lcdbench.truth.ground_truth.GroundTruth
        """The GroundTruth of a sequence (its poses, times, and under the overlap rule its scans,
        whose overlaps are cached) in revisit mode; ConfigError in viewpoint mode."""
        from .truth.overlap import beam_model_of, cached_pair_overlaps

        model = beam_model_of(seq)
        return self.ground_truth_of(seq.poses, seq.times,
                                    lambda pairs: cached_pair_overlaps(seq, pairs, model, self.overlap_tolerance_m))

    def ground_truth_of(self, poses: np.ndarray, times: np.ndarray | None = None, overlaps=None):
        """The GroundTruth of a trajectory (poses (n, 4, 4) z-up sensor-to-world, times (n,)
        seconds); `overlaps(pairs)` gives candidate pairs' overlaps under the overlap rule."""
        from .truth.ground_truth import build

        if self.mode != "revisit":
            raise ConfigError(f"protocol {self.name}: viewpoint protocols have no loop ground truth (every frame "
                              "is its own match)")
        rule = self.truth_rule
        if rule.needs_times and times is None:
            raise ConfigError(f"protocol {self.name}: its {self.exclusion_s:g} s exclusion needs frame times, and "
                              "these poses carry none (KITTI poses: give their times.txt, `lcdbench truth --times`)")
        if rule.needs_scans and overlaps is None:
            raise ConfigError(f"protocol {self.name}: the overlap rule needs the scans: give a dataset, not poses alone")
        return build(rule, poses, times, overlaps)

    def candidates(self, n: int) -> np.ndarray | None:
        """Candidate mask (n, n) of references per query: None (all) in viewpoint mode;
        in revisit mode only earlier frames outside the exclusion window."""
        if self.mode == "viewpoint":
            return None
        if self.exclusion_s or self.exclusion_m:
            self._ground_plane_only("candidates")
        from .truth.rules import Exclusion, candidate_mask

        return candidate_mask(n, Exclusion(self.exclusion_frames))

    def true_matches(self, xy: np.ndarray) -> np.ndarray:
        """has_true_match (n,) bool: whether some candidate reference lies within d_thresh_m
        of each query's true ground-plane position `xy` (n, 2)."""
        xy = np.asarray(xy, dtype=np.float64)[:, :2]
        n = xy.shape[0]
        if self.mode == "viewpoint":
            return np.ones(n, dtype=bool)
        self._ground_plane_only("true matches")
        poses = np.tile(np.eye(4), (n, 1, 1))
        poses[:, :2, 3] = xy
        return self.ground_truth_of(poses).has_true_match

    def is_correct(self, xy: np.ndarray, pred_ref: np.ndarray) -> np.ndarray:
        """correct (n,) bool: whether each query's predicted reference (-1: none) lies within
        d_thresh_m of its true position."""
        if self.truth == "overlap" or self.distance_dims != 2:
            self._ground_plane_only("correct matches")
        xy = np.asarray(xy, dtype=np.float64)[:, :2]
        pred_ref = np.asarray(pred_ref)
        ok = pred_ref >= 0
        out = np.zeros(len(pred_ref), dtype=bool)
        q = np.nonzero(ok)[0]
        d = np.linalg.norm(xy[q] - xy[pred_ref[q]], axis=1)
        out[q] = d <= self.d_thresh_m
        return out


# -- loading ---------------------------------------------------------------------------------
def _from_mapping(data: dict, name: str, source: str) -> Protocol:
    fields = {f.name for f in dataclasses.fields(Protocol)}
    unknown = set(data) - fields
    if unknown:
        raise ConfigError(f"{source}: unknown protocol field(s) {sorted(unknown)}; known: {sorted(fields)}")
    data = dict(data)
    data.setdefault("name", name)
    if data["name"] != name:
        raise ConfigError(f"{source}: name {data['name']!r} differs from the file name {name!r}")
    if "test_sequences" in data:
        seqs = data["test_sequences"]
        if not isinstance(seqs, list):
            raise ConfigError(f"{source}: test_sequences must be a list of strings")
        data["test_sequences"] = tuple(seqs)
    for key in ("translation_m", "heading_rad", "d_thresh_m", "exclusion_s", "exclusion_m", "overlap_threshold",
                "overlap_tolerance_m", "overlap_radius_m"):
        if isinstance(data.get(key), int) and not isinstance(data.get(key), bool):
            data[key] = float(data[key])
    try:
        proto = Protocol(**data)
    except ConfigError as e:
        raise ConfigError(f"{source}: {e}") from None
    parsed = parse_protocol_name(name)
    if parsed is not None and (parsed.mode, parsed.translation_m, parsed.heading_rad) != (
        proto.mode,
        proto.translation_m,
        proto.heading_rad,
    ):
        raise ConfigError(
            f"{source}: values (mode {proto.mode}, translation_m {proto.translation_m}, "
            f"heading_rad {proto.heading_rad}) contradict the name {name!r}"
        )
    if parsed is not None and parsed.truth == "overlap" and (proto.truth, proto.overlap_threshold) != (
            parsed.truth, parsed.overlap_threshold):
        raise ConfigError(f"{source}: values (truth {proto.truth}, overlap_threshold {proto.overlap_threshold}) "
                          f"contradict the name {name!r}")
    return proto


def load_protocol_file(path: str | Path) -> Protocol:
    """Read one protocol TOML file; bad TOML or values raise a one-line ConfigError."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: protocol file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: invalid TOML: {e}") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read protocol file: {e.strerror or e}") from None
    return _from_mapping(data, path.stem, str(path))


def parse_protocol_name(name: str) -> Protocol | None:
    """The protocol a `T{t}_R{r}`, `revisit_d{d}`, `revisit_ov{o}`, `revisit_T{t}_R{r}` or
    `revisit_d{d}[_ov{o}]_T{t}_R{r}` name stands for, or None."""
    m = _VIEWPOINT_NAME.fullmatch(name)
    if m:
        t, r = float(m.group(1)), float(m.group(2))
        return Protocol(name=f"T{_fmt(t)}_R{_fmt(r)}", translation_m=t, heading_rad=r)
    m = _REVISIT_NAME.fullmatch(name)
    if m and any(g is not None for g in m.groups()):
        fields: dict = {"mode": "revisit"}
        canonical = "revisit"
        if m.group(1) is not None:
            fields["d_thresh_m"] = float(m.group(1))
            canonical += f"_d{_fmt(fields['d_thresh_m'])}"
        if m.group(2) is not None:
            fields["truth"], fields["overlap_threshold"] = "overlap", float(m.group(2))
            canonical += f"_ov{_fmt(fields['overlap_threshold'])}"
        if m.group(3) is not None:
            fields["translation_m"], fields["heading_rad"] = float(m.group(3)), float(m.group(4))
            canonical += f"_T{_fmt(fields['translation_m'])}_R{_fmt(fields['heading_rad'])}"
        return Protocol(name=canonical, **fields)
    return None


def protocol_dirs(extra: tuple[str | Path, ...] = ()) -> list[Path]:
    """Folders searched for `NAME.toml`: given ones, LCDBENCH_PROTOCOL_PATH, the installed set."""
    dirs = [Path(p) for p in extra]
    env = os.environ.get("LCDBENCH_PROTOCOL_PATH", "")
    dirs += [Path(p) for p in env.split(os.pathsep) if p]
    dirs.append(Path(str(resources.files("lcdbench.protocols"))))
    return dirs


def available_protocols(extra: tuple[str | Path, ...] = ()) -> dict[str, Path]:
    """Every protocol file found, name -> path (earlier folders win)."""
    found: dict[str, Path] = {}
    for d in protocol_dirs(extra):
        if d.is_dir():
            for p in sorted(d.glob("*.toml")):
                found.setdefault(p.stem, p)
    return found


def load_protocol(name: str, extra: tuple[str | Path, ...] = ()) -> Protocol:
    """A protocol by file path, by name in the protocol folders, or parsed from its name."""
    if name.endswith(".toml") or os.sep in name:
        return load_protocol_file(name)
    files = available_protocols(extra)
    if name in files:
        return load_protocol_file(files[name])
    parsed = parse_protocol_name(name)
    if parsed is not None:
        return parsed
    if name in available_families(extra):
        raise ConfigError(f"{name!r} is a protocol family, not one protocol: run its members with "
                          f"`lcdbench bench --protocols {name}` (lcdbench list shows them)")
    known = sorted(files)
    raise ConfigError(
        f"unknown protocol {name!r}{closest(name, known)}; known: {', '.join(known)} "
        "(or any T{t}_R{r} / revisit_d{d} / revisit_ov{o} / revisit_T{t}_R{r} name, or a .toml path)"
    )


# -- families ---------------------------------------------------------------------------------
#: Protocol fields a sweep may vary, with the unit of its axis.
SWEEP_AXES = {"translation_m": "m", "heading_rad": "rad"}
_FAMILY_FIELDS = ("name", "members", "axis", "description")


@dataclass(frozen=True)
class ProtocolFamily:
    """A named list of protocols run together (`bench --protocols NAME`). With `axis` (a key of
    SWEEP_AXES) it is a noise sweep: every member equals the first except in that amplitude
    (and its name), and the amplitudes are distinct."""

    name: str
    members: tuple[str, ...]
    axis: str | None = None
    description: str = ""
    source: str = ""

    def protocols(self, extra: tuple[str | Path, ...] = ()) -> list[Protocol]:
        """The member protocols, in the family's order."""
        return [load_protocol(n, extra) for n in self.members]

    def amplitudes(self, extra: tuple[str | Path, ...] = ()) -> list[float]:
        """The swept amplitude of every member (ConfigError for a family without an axis)."""
        if self.axis is None:
            raise ConfigError(f"protocol family {self.name!r} is not a sweep (no axis)")
        return [float(getattr(p, self.axis)) for p in self.protocols(extra)]

    @property
    def unit(self) -> str:
        """The unit of the swept amplitude ('' without an axis)."""
        return SWEEP_AXES.get(self.axis or "", "")

    def check(self, extra: tuple[str | Path, ...] = ()) -> "ProtocolFamily":
        """ConfigError (naming the source) unless every member loads and a sweep's members
        differ only in the axis; returns self."""
        where = self.source or f"protocol family {self.name!r}"
        protos = self.protocols(extra)
        if self.axis is not None:
            if self.axis not in SWEEP_AXES:
                raise ConfigError(f"{where}: axis must be one of {sorted(SWEEP_AXES)}, got {self.axis!r}")
            base = dataclasses.replace(protos[0], name="_", description="", **{self.axis: 0.0})
            for p in protos[1:]:
                if dataclasses.replace(p, name="_", description="", **{self.axis: 0.0}) != base:
                    raise ConfigError(f"{where}: member {p.name!r} differs from {protos[0].name!r} in more than "
                                      f"{self.axis}")
            amps = [getattr(p, self.axis) for p in protos]
            if len(set(amps)) != len(amps):
                raise ConfigError(f"{where}: members repeat an amplitude of {self.axis}: {amps}")
        return self


def _family_from_mapping(data: dict, name: str, source: str) -> ProtocolFamily:
    unknown = set(data) - set(_FAMILY_FIELDS)
    if unknown:
        raise ConfigError(f"{source}: unknown family field(s) {sorted(unknown)}; known: {list(_FAMILY_FIELDS)}")
    if data.get("name", name) != name:
        raise ConfigError(f"{source}: name {data['name']!r} differs from the file name {name!r}")
    members = data.get("members")
    if not isinstance(members, list) or not members or not all(isinstance(m, str) and m for m in members):
        raise ConfigError(f"{source}: members must be a non-empty list of protocol names")
    if len(set(members)) != len(members):
        raise ConfigError(f"{source}: members repeat a protocol")
    axis = data.get("axis")
    if axis is not None and not isinstance(axis, str):
        raise ConfigError(f"{source}: axis must be a string")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ConfigError(f"{source}: description must be a string")
    return ProtocolFamily(name, tuple(members), axis, description, source)


def load_family_file(path: str | Path) -> ProtocolFamily:
    """Read one family TOML file (fields `members`, optional `axis`, `description`)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: invalid TOML: {e}") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read family file: {e.strerror or e}") from None
    return _family_from_mapping(data, path.stem, str(path))


def available_families(extra: tuple[str | Path, ...] = ()) -> dict[str, ProtocolFamily]:
    """Every protocol family, name -> family: `paper`, then `families/*.toml` of each protocol
    folder (earlier folders win)."""
    found: dict[str, ProtocolFamily] = {
        "paper": ProtocolFamily("paper", PAPER_PROTOCOLS, None, "the paper's six viewpoint protocols (Table I)",
                                "built in"),
    }
    for d in protocol_dirs(extra):
        if (d / "families").is_dir():
            for p in sorted((d / "families").glob("*.toml")):
                if p.stem not in found:
                    found[p.stem] = load_family_file(p)
    return found


def expand_protocols(spec: str, extra: tuple[str | Path, ...] = ()) -> list[Protocol]:
    """A comma-separated list of protocol names, family names (`paper`, `sweep-heading`, ...)
    and `all` (every protocol file) into protocols, each once, in order."""
    families = available_families(extra)
    out: dict[str, Protocol] = {}
    for item in (s.strip() for s in spec.split(",")):
        if not item:
            continue
        if item == "all":
            protos = [load_protocol(n, extra) for n in available_protocols(extra)]
        elif item in families:
            protos = families[item].check(extra).protocols(extra)
        else:
            protos = [load_protocol(item, extra)]
        for p in protos:
            out.setdefault(p.name, p)
    if not out:
        raise ConfigError("no protocols given")
    return list(out.values())
