"""MapClosures (Gupta et al., "Effectively Detecting Loop Closures using Point Cloud Density
Maps", ICRA 2024) through its own package `map-closures` (`pip install "lcdbench[mapclosures]"`),
not a re-implementation.

A whole loop-closure system, so a descriptor that is its own matcher (lcdbench.descriptor,
`own_matcher`): each viewpoint's local map (the `points` input: the occupied cells of the
local map around the viewpoint) is handed to `map_closures.MapClosures` as its input point
cloud; the package aligns it to the ground, makes its density map, extracts ORB features, looks
them up in its HBST database of the maps before it and verifies each candidate with RANSAC.
The score of a query is the number of RANSAC inliers of its best closure among the references
the protocol allows; the package's `inliers_threshold` is not applied (the PR curve sweeps the
score, as the paper's curves do).

- Revisit protocols: the maps enter the package in frame order with their frame index as id,
  as in MapClosures' own pipeline; a query keeps the closures to earlier frames outside the
  exclusion (the package itself skips only the 3 maps before a query).
- Viewpoint protocols: the reference maps enter first, with decreasing ids, so that the package
  validates no reference against another; each query then enters with an id above every
  reference (and below the queries before it, so no query is validated against another). The
  queries stay in the package's database, as they would in its own pipeline, so a later query's
  ORB matches are looked up in a tree that holds the earlier queries' descriptors too; only
  closures to references are kept.

A query with no closure to an allowed reference scores 0 inliers and names the first allowed
reference (it is never above any threshold that a closure reaches).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lcdbench.descriptor import Descriptor
from lcdbench.errors import ConfigError
from lcdbench.maps import MapBatch

#: The package's own defaults (map_closures.config.MapClosuresConfig), the one place they are kept here.
PACKAGE_DEFAULTS = {"density_map_resolution": 0.5, "density_threshold": 0.05,
                    "hamming_distance_threshold": 50, "inliers_threshold": 5}
#: The package validates a closure only to maps more than this many ids before the query.
SKIPPED_IDS = 3


def _package() -> Any:
    try:
        import map_closures.map_closures as mc
        from map_closures.config import MapClosuresConfig
    except ImportError as e:
        raise ConfigError('descriptor "mapclosures" needs the map-closures package: '
                          'pip install "lcdbench[mapclosures]"') from e
    return mc.MapClosures, MapClosuresConfig


def closures(system: Any, map_id: int, cloud: np.ndarray) -> list[tuple[int, int]]:
    """(reference id, inliers) of every closure the package finds for a map entering with `map_id`."""
    pts = np.ascontiguousarray(np.asarray(cloud, np.float64)[:, :3])
    return [(int(c.source_id), int(c.number_of_inliers)) for c in system.get_closures(int(map_id), pts)]


def best_allowed(found: list[tuple[int, int]], allowed: np.ndarray) -> tuple[int, int]:
    """The closure with the most inliers among the allowed references (ties: the earliest
    reference), or (-1, 0)."""
    best = (-1, 0)
    for ref, inliers in found:
        if 0 <= ref < len(allowed) and allowed[ref] and (inliers > best[1] or (inliers == best[1] and 0 <= ref < best[0])):
            best = (ref, inliers)
    return best


class MapClosures(Descriptor):
    """MapClosures: density maps of the local map, ORB + HBST matching, RANSAC; its own matcher."""

    name = "mapclosures"
    inputs = ("points",)
    own_matcher = True
    rotation_invariant = True
    default_conf = dict(PACKAGE_DEFAULTS)
    param_docs = {
        "density_map_resolution": "density map cell size (m), the package's density_map_resolution",
        "density_threshold": "density below which a cell is empty (fraction of the maximum), the package's",
        "hamming_distance_threshold": "ORB descriptor matching threshold in HBST (bits), the package's",
        "inliers_threshold": "the package's closure threshold; recorded, not applied (the score is swept)",
    }

    def _init(self, conf: dict[str, Any]) -> None:
        for key in ("hamming_distance_threshold", "inliers_threshold"):
            if isinstance(conf[key], bool) or not isinstance(conf[key], int) or conf[key] < 0:
                raise ConfigError(f"descriptor 'mapclosures': {key} must be an integer >= 0, got {conf[key]!r}")
        for key in ("density_map_resolution", "density_threshold"):
            if isinstance(conf[key], bool) or not isinstance(conf[key], (int, float)) or not conf[key] > 0:
                raise ConfigError(f"descriptor 'mapclosures': {key} must be a number > 0, got {conf[key]!r}")

    def system(self) -> Any:
        """A fresh map_closures.MapClosures with this descriptor's configuration."""
        system, config = _package()
        return system(config(**self.conf))

    def _describe(self, maps: MapBatch) -> np.ndarray:
        raise ConfigError("descriptor 'mapclosures' is its own matcher: it has no feature vector")

    def _match_maps(self, query: MapBatch, ref: MapBatch | None,
                    allowed: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        nq = len(query)
        nr = nq if ref is None else len(ref)
        mask = np.ones((nq, nr), bool) if allowed is None else np.asarray(allowed, bool)
        system = self.system()
        found: list[list[tuple[int, int]]] = []
        if ref is None:
            found = [closures(system, i, query.frame_points(i)) for i in range(nq)]
        else:
            for j in reversed(range(nr)):
                closures(system, j, ref.frame_points(j))
            top = nr + SKIPPED_IDS + nq
            found = [closures(system, top - i, query.frame_points(i)) for i in range(nq)]
        pred = np.full(nq, -1, np.int64)
        score = np.zeros(nq, np.float64)
        for i in range(nq):
            r, inliers = best_allowed(found[i], mask[i])
            if r < 0 and mask[i].any():
                r = int(np.argmax(mask[i]))
            pred[i], score[i] = r, inliers
        return pred, score

    def versions(self) -> dict[str, str]:
        from importlib.metadata import PackageNotFoundError, version

        try:
            return {"map-closures": version("map-closures")}
        except PackageNotFoundError:
            return {}

    def identity(self) -> str:
        return " ".join(f"{k} {v}" for k, v in self.versions().items())
