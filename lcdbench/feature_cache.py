"""The feature cache: a viewpoint set's features, keyed by everything that determines them.

An entry is one descriptor's (n, dim) float32 features of one viewpoint set of one sequence. Its
key is the set's map cache key (itself covering the sequence's identity, the mapper, the map spec,
the viewpoints and the frame; for raw-scan descriptors the sequence identity, the viewpoints and
the frame instead), the descriptor's code (`provenance.plugin_code`), its parameters and map spec
and its `identity()` (the weights hash of a learned model). A warm run, and every bench cell after
the first that shares a reference set, reads features instead of describing.

`LCDBENCH_FEATURE_CACHE=0` turns it off; `lcdbench cache clear` empties it with the other caches.
Entries are written atomically and checked on reading (meta, shape, finite); a bad entry is
recomputed, never trusted.
"""

from __future__ import annotations

import json
import logging
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from .hashing import digest
from .storage import atomic_savez, cache_dir

log = logging.getLogger(__name__)

#: Bump when the layout of an entry changes.
FEATURES_VERSION = 1


def enabled() -> bool:
    """Whether the feature cache is on (LCDBENCH_FEATURE_CACHE not 0/false/no/off)."""
    return os.environ.get("LCDBENCH_FEATURE_CACHE", "1").strip().lower() not in ("0", "false", "no", "off")


def features_dir() -> Path:
    """Folder of the feature cache entries."""
    return cache_dir() / "features"


def entry_meta(set_key: str, descriptor_code: str, descriptor_hash: str) -> dict[str, Any]:
    """What determines one entry, as plain data."""
    return {"features_version": FEATURES_VERSION, "set": set_key, "descriptor_code": descriptor_code,
            "descriptor": descriptor_hash}


def _path(meta: dict[str, Any]) -> Path:
    return features_dir() / f"{digest(meta, 32)}.npz"


def load(meta: dict[str, Any], n: int) -> np.ndarray | None:
    """The cached features of an entry with `n` rows, or None (absent, unreadable or not this entry)."""
    path = _path(meta)
    try:
        with np.load(path, allow_pickle=False) as z:
            if json.loads(str(z["meta"])) != meta:
                return None
            feats = z["features"]
    except FileNotFoundError:
        return None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
        log.warning("feature cache entry %s is unreadable (%s); recomputing it", path, e)
        return None
    if feats.ndim != 2 or feats.shape[0] != n or feats.dtype != np.float32 or not np.isfinite(feats).all():
        log.warning("feature cache entry %s does not hold %d finite float32 rows; recomputing it", path, n)
        return None
    return feats


def save(meta: dict[str, Any], feats: np.ndarray) -> None:
    """Store an entry (a failure to write is logged, not fatal)."""
    path = _path(meta)
    try:
        atomic_savez(path, features=np.ascontiguousarray(feats, np.float32), meta=np.array(json.dumps(meta)))
    except OSError as e:
        log.warning("could not write feature cache entry %s (%s); continuing without it", path, e)
