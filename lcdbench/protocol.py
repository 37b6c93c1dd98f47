"""Evaluation protocols: how query viewpoints are perturbed and what counts as a true match.

Protocols are TOML files (the installed `lcdbench/protocols/` folder, folders named in
`LCDBENCH_PROTOCOL_PATH`, or a path given directly); any name `T{t}_R{r}` parses to a
viewpoint protocol and `revisit_d{d}` to a revisit protocol with that distance threshold.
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
_VIEWPOINT_NAME = re.compile(rf"^T{_NUM}_R{_NUM}$")
_REVISIT_NAME = re.compile(rf"^revisit_d{_NUM}$")
_MODES = ("viewpoint", "revisit")
_NOISES = ("uniform", "gaussian")


def _fmt(x: float) -> str:
    return f"{x:g}"


@dataclass(frozen=True)
class Protocol:
    """One evaluation protocol (DESIGN.md, Protocol).

    viewpoint mode: reference = the sequence at its true poses, query = the same frames seen from
    perturbed viewpoints (dx, dy ~ U(-t, t), dtheta ~ U(-r, r) per frame for `uniform`; for
    `gaussian` the same amplitudes are standard deviations). revisit mode: queries are matched
    to earlier frames outside `exclusion_frames`. A match is correct when the matched reference
    lies within `d_thresh_m` of the query's true position on the ground plane.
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

    def __post_init__(self) -> None:
        where = f"protocol {self.name!r}"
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
        if not isinstance(self.exclusion_frames, int) or self.exclusion_frames < 0:
            raise ConfigError(f"{where}: exclusion_frames must be an integer >= 0")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise ConfigError(f"{where}: seed must be an integer, got {self.seed!r}")
        if not self.test_sequences or not all(isinstance(s, str) for s in self.test_sequences):
            raise ConfigError(f"{where}: test_sequences must be a non-empty list of strings")

    def __str__(self) -> str:
        return self.name

    @property
    def is_noisy(self) -> bool:
        """Whether query viewpoints differ from the true poses."""
        return self.translation_m > 0 or self.heading_rad > 0

    def with_seed(self, seed: int) -> "Protocol":
        """The same protocol with another noise seed."""
        return dataclasses.replace(self, seed=int(seed))

    def to_dict(self) -> dict:
        """Plain-data form, as written in a run's config."""
        d = dataclasses.asdict(self)
        d["test_sequences"] = list(self.test_sequences)
        return d

    # -- viewpoints -------------------------------------------------------------------------
    def query_viewpoints(self, xy_yaw: np.ndarray, sequence: str) -> np.ndarray:
        """Perturbed query viewpoints (n, 3) world x, y, heading from the true ones (n, 3)."""
        xy_yaw = np.asarray(xy_yaw, dtype=np.float64)
        n = xy_yaw.shape[0]
        rng = np.random.default_rng([self.seed, zlib.crc32(sequence.encode())])
        t, r = float(self.translation_m), float(self.heading_rad)
        if self.noise == "uniform":
            dxy = rng.uniform(-t, t, size=(n, 2)) if t > 0 else np.zeros((n, 2))
            dth = rng.uniform(-r, r, size=n) if r > 0 else np.zeros(n)
        else:
            dxy = rng.normal(0.0, t, size=(n, 2)) if t > 0 else np.zeros((n, 2))
            dth = rng.normal(0.0, r, size=n) if r > 0 else np.zeros(n)
        out = xy_yaw.copy()
        out[:, :2] += dxy
        out[:, 2] = np.arctan2(np.sin(out[:, 2] + dth), np.cos(out[:, 2] + dth))
        return out

    # -- ground truth -----------------------------------------------------------------------
    def candidates(self, n: int) -> np.ndarray | None:
        """Candidate mask (n, n) of references per query: None (all) in viewpoint mode;
        in revisit mode only earlier frames outside the exclusion window."""
        if self.mode == "viewpoint":
            return None
        q = np.arange(n)[:, None]
        r = np.arange(n)[None, :]
        return r < q - self.exclusion_frames

    def true_matches(self, xy: np.ndarray) -> np.ndarray:
        """has_true_match (n,) bool: whether some candidate reference lies within d_thresh_m
        of each query's true ground-plane position `xy` (n, 2)."""
        from scipy.spatial import cKDTree

        xy = np.asarray(xy, dtype=np.float64)[:, :2]
        n = xy.shape[0]
        if self.mode == "viewpoint":
            return np.ones(n, dtype=bool)
        pairs = cKDTree(xy).query_pairs(self.d_thresh_m, output_type="ndarray")
        out = np.zeros(n, dtype=bool)
        if len(pairs):
            lo, hi = pairs.min(1), pairs.max(1)
            ok = lo < hi - self.exclusion_frames
            out[hi[ok]] = True
        return out

    def is_correct(self, xy: np.ndarray, pred_ref: np.ndarray) -> np.ndarray:
        """correct (n,) bool: whether each query's predicted reference (-1: none) lies within
        d_thresh_m of its true position."""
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
    if "test_sequences" in data:
        seqs = data["test_sequences"]
        if not isinstance(seqs, list):
            raise ConfigError(f"{source}: test_sequences must be a list of strings")
        data["test_sequences"] = tuple(seqs)
    for key in ("translation_m", "heading_rad", "d_thresh_m"):
        if isinstance(data.get(key), int) and not isinstance(data.get(key), bool):
            data[key] = float(data[key])
    try:
        return Protocol(**data)
    except ConfigError as e:
        raise ConfigError(f"{source}: {e}") from None


def load_protocol_file(path: str | Path) -> Protocol:
    """Read one protocol TOML file; bad TOML or values raise a one-line ConfigError."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: protocol file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: invalid TOML: {e}") from None
    return _from_mapping(data, path.stem, str(path))


def parse_protocol_name(name: str) -> Protocol | None:
    """The protocol a `T{t}_R{r}` or `revisit_d{d}` name stands for, or None."""
    m = _VIEWPOINT_NAME.match(name)
    if m:
        t, r = float(m.group(1)), float(m.group(2))
        return Protocol(name=f"T{_fmt(t)}_R{_fmt(r)}", translation_m=t, heading_rad=r)
    m = _REVISIT_NAME.match(name)
    if m:
        d = float(m.group(1))
        return Protocol(name=f"revisit_d{_fmt(d)}", mode="revisit", d_thresh_m=d)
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
    known = sorted(files)
    raise ConfigError(
        f"unknown protocol {name!r}{closest(name, known)}; known: {', '.join(known)} "
        "(or any T{t}_R{r} / revisit_d{d} name, or a .toml path)"
    )


def expand_protocols(spec: str, extra: tuple[str | Path, ...] = ()) -> list[Protocol]:
    """`paper`, `all` or a comma-separated list of names into protocols."""
    if spec == "paper":
        names: list[str] = list(PAPER_PROTOCOLS)
    elif spec == "all":
        names = list(available_protocols(extra))
    else:
        names = [s.strip() for s in spec.split(",") if s.strip()]
    return [load_protocol(n, extra) for n in names]
