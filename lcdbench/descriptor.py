"""Descriptor plugins: maps in, (n, dim) float32 features out, and a distance between features."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np

from .errors import ConfigError, LcdError, PluginError
from .hashing import digest
from .maps import INPUTS, MapBatch, MapSpec


def _guarded(name: str, what: str, fn, *args):
    """Call a plugin method; anything but an LcdError becomes a one-line PluginError naming it."""
    try:
        return fn(*args)
    except LcdError:
        raise
    except Exception as e:  # noqa: BLE001 - plugin code: any failure is one clear error
        raise PluginError(f"descriptor {name!r} failed in {what}: {type(e).__name__}: {e}") from e


class Descriptor(ABC):
    """Base class of descriptor plugins (hloc style: `_init` / `_describe` behind validation).

    Subclasses set `name`, `inputs` (a subset of `top_view`, `voxels`, `points`),
    `default_conf` (every parameter's one default), `param_docs` (a one-line meaning, with units,
    of every `default_conf` key; `lcdbench list NAME` shows them) and optionally `map_spec`, and implement
    `_describe`. `distance` defaults to squared Euclidean (eq. 6 of the paper); a descriptor
    with its own metric overrides `_distance`.

    Test-time rotation search (`--rotations K`): the query maps are described at K headings and
    `rotation_distance` reduces the K distance matrices, by default to their minimum (a
    descriptor may override `_rotation_distance`). A descriptor invariant to rotations about z
    by construction sets `rotation_invariant = True` and the search is skipped for it.

    A whole loop-closure system (its own database, matching and verification, e.g. MapClosures)
    is no feature vector with a distance: it sets `own_matcher = True` and implements
    `_match_maps` (and a `_describe` that raises). The engine then hands it the maps of the
    queries and of the references, with the candidates the protocol allows, and scores the
    per-query matches it returns; the run's matcher is not used, and result.json says so
    (`matched_by`: the descriptor and the matcher it replaced). Libraries whose version
    determines such a system's output go in `versions()` (recorded in result.json `versions`).
    """

    name: ClassVar[str] = ""
    inputs: ClassVar[tuple[str, ...]] = ()
    default_conf: ClassVar[dict[str, Any]] = {}
    param_docs: ClassVar[dict[str, str]] = {}
    map_spec: ClassVar[MapSpec] = MapSpec()
    rotation_invariant: ClassVar[bool] = False
    #: A descriptor that is its own matcher (see `match_maps`).
    own_matcher: ClassVar[bool] = False

    def __init__(self, conf: dict[str, Any] | None = None) -> None:
        conf = dict(conf or {})
        unknown = set(conf) - set(self.default_conf)
        if unknown:
            raise ConfigError(
                f"descriptor {self.name!r}: unknown parameter(s) {sorted(unknown)}; "
                f"known: {sorted(self.default_conf)}"
            )
        self.conf = {**self.default_conf, **conf}
        self.inputs = self.inputs_for(self.conf)
        bad = set(self.inputs) - set(INPUTS)
        if bad:
            raise ConfigError(f"descriptor {self.name!r} declares unknown inputs {sorted(bad)}")
        self._init(self.conf)

    @classmethod
    def inputs_for(cls, conf: dict[str, Any]) -> tuple[str, ...]:
        """The inputs the descriptor needs under `conf` (a descriptor whose input is a parameter
        overrides this; the default is the class's `inputs`)."""
        return tuple(cls.inputs)

    def _init(self, conf: dict[str, Any]) -> None:
        """Set up models or tables; called once with the resolved conf."""

    @abstractmethod
    def _describe(self, maps: MapBatch) -> np.ndarray:
        """Features of every map in the batch, (n, dim)."""

    def describe(self, maps: MapBatch) -> np.ndarray:
        """Validated features (n, dim) float32 of a batch of maps."""
        for key in self.inputs:
            if getattr(maps, key) is None:
                raise ConfigError(f"descriptor {self.name!r} needs input {key!r}, absent from the maps")
        n = len(maps)
        feats = np.asarray(_guarded(self.name, "describe", self._describe, maps))
        if feats.ndim != 2 or feats.shape[0] != n:
            raise LcdError(f"descriptor {self.name!r} returned shape {feats.shape} for {n} maps")
        feats = feats.astype(np.float32, copy=False)
        if not np.isfinite(feats).all():
            raise LcdError(f"descriptor {self.name!r} returned non-finite features")
        return feats

    def _distance(self, query: np.ndarray, ref: np.ndarray) -> np.ndarray:
        q = query.astype(np.float64)
        r = ref.astype(np.float64)
        d = (q * q).sum(1)[:, None] + (r * r).sum(1)[None, :] - 2.0 * q @ r.T
        return np.maximum(d, 0.0)

    def distance(self, query: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """Distance matrix (n_query, n_ref) float32 between features; lower = more similar."""
        if query.ndim != 2 or ref.ndim != 2 or query.shape[1] != ref.shape[1]:
            raise LcdError(f"feature shapes do not match: {query.shape} vs {ref.shape}")
        d = np.asarray(_guarded(self.name, "distance", self._distance, query, ref), dtype=np.float32)
        if d.shape != (query.shape[0], ref.shape[0]):
            raise LcdError(f"descriptor {self.name!r} distance has shape {d.shape}")
        return d

    def row_distances(self, ref: np.ndarray) -> Callable[[np.ndarray, int], np.ndarray]:
        """For blockwise callers (the streaming matcher): a function (query rows, n) ->
        distance(query rows, ref[:n]), entry for entry what `distance` gives. With the default
        distance the references are converted and their squared norms taken once."""
        if type(self)._distance is not Descriptor._distance:
            return lambda query, n: self.distance(query, ref[:n])
        r = ref.astype(np.float64)
        rr = (r * r).sum(1)

        def rows(query: np.ndarray, n: int) -> np.ndarray:
            q = query.astype(np.float64)
            d = (q * q).sum(1)[:, None] + rr[None, :n] - 2.0 * q @ r[:n].T
            return np.maximum(d, 0.0).astype(np.float32)

        return rows

    def _rotation_distance(self, query: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Minimum over the K headings (ties to the lowest k) and its arg-min."""
        best = self.distance(query[0], ref)
        arg = np.zeros(best.shape, np.int16)
        for k in range(1, len(query)):
            d = self.distance(query[k], ref)
            better = d < best
            np.copyto(best, d, where=better)
            arg[better] = k
        return best, arg

    def rotation_distance(self, query: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance (n_query, n_ref) float32 of queries described at K headings, query
        (K, n_query, dim), to references (n_ref, dim), and the heading index k (n_query, n_ref)
        int that gives it."""
        if query.ndim != 3 or len(query) < 1 or ref.ndim != 2 or query.shape[2] != ref.shape[1]:
            raise LcdError(f"rotated feature shapes do not match: {query.shape} vs {ref.shape}")
        d, arg = _guarded(self.name, "rotation_distance", self._rotation_distance, query, ref)
        d, arg = np.asarray(d, np.float32), np.asarray(arg)
        want = (query.shape[1], ref.shape[0])
        if d.shape != want or arg.shape != want or arg.dtype.kind not in "iu":
            raise LcdError(f"descriptor {self.name!r} rotation distance has shapes {d.shape}, {arg.shape} ({arg.dtype})")
        return d, arg

    def _match_maps(self, query: MapBatch, ref: MapBatch | None,
                    allowed: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """An own matcher's per-query best reference (n_query,) int (-1: no candidate at all)
        and score (n_query,) float, higher = more confident; see `match_maps`."""
        raise PluginError(f"descriptor {self.name!r} sets own_matcher but implements no _match_maps")

    def match_maps(self, query: MapBatch, ref: MapBatch | None, allowed: np.ndarray | None) -> Any:
        """Matches (lcdbench.matcher.Matches) of an own matcher: `query` the queries' maps,
        `ref` the references' (None: the queries are the references, one sequence in frame order,
        as in a revisit protocol), `allowed` (n_query, n_ref) bool, the references each query may
        match (None: all). Validated: a match the protocol does not allow is an error."""
        from .matcher import Matches

        for key in self.inputs:
            if getattr(query, key) is None or (ref is not None and getattr(ref, key) is None):
                raise ConfigError(f"descriptor {self.name!r} needs input {key!r}, absent from the maps")
        nq = len(query)
        nr = nq if ref is None else len(ref)
        pred, score = _guarded(self.name, "match_maps", self._match_maps, query, ref, allowed)
        pred, score = np.asarray(pred), np.asarray(score, np.float64)
        if pred.shape != (nq,) or score.shape != (nq,) or pred.dtype.kind not in "iu":
            raise LcdError(f"descriptor {self.name!r} match_maps returned shapes {pred.shape}, {score.shape} "
                           f"({pred.dtype}) for {nq} queries")
        pred = pred.astype(np.int64)
        if ((pred < -1) | (pred >= nr)).any() or not np.isfinite(score).all():
            raise LcdError(f"descriptor {self.name!r} match_maps returned references outside 0..{nr - 1} "
                           "or non-finite scores")
        if allowed is not None:
            hit = pred >= 0
            if not np.asarray(allowed, bool)[np.flatnonzero(hit), pred[hit]].all():
                raise LcdError(f"descriptor {self.name!r} matched a reference the protocol does not allow")
        return Matches(pred, score)

    def versions(self) -> dict[str, str]:
        """Versions of the libraries that determine this descriptor's output (result.json)."""
        return {}

    def _int_param(self, key: str, minimum: int = 1) -> int:
        """conf[key] checked to be an integer >= minimum (ConfigError naming the parameter)."""
        v = self.conf[key]
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < minimum:
            what = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
            raise ConfigError(f"descriptor {self.name!r}: {key} must be {what}, got {v!r}")
        return int(v)

    def _number_param(self, key: str, ok: Callable[[float], bool] = lambda v: True) -> float:
        """conf[key] checked to be a finite number for which `ok` holds (ConfigError naming it)."""
        try:
            v = float(self.conf[key])
        except (TypeError, ValueError):
            raise ConfigError(f"descriptor {self.name!r}: {key} must be a number, got {self.conf[key]!r}") from None
        if not np.isfinite(v) or not ok(v):
            raise ConfigError(f"descriptor {self.name!r}: bad {key} {self.conf[key]!r}")
        return v

    def param_hash(self) -> str:
        """Digest of name, conf and map spec: what determines the features (plus weights)."""
        return digest({"name": self.name, "conf": self.conf, "spec": self.map_spec.to_dict(), "extra": self.identity()})

    def identity(self) -> str:
        """Anything beyond conf that determines the features (e.g. a weights hash)."""
        return ""
