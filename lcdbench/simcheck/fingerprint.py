"""Fingerprints of simulated sequences: digests of their poses, times and a few freshly simulated
scans, to show that a change of the simulator's code leaves its output alone (or does not).

The scans are ray-cast anew, never read from the scan cache: its keys hold SIM_VERSION, not the
code, so a cache filled before a change would hide what the change does. Run it on the commits
before and after a change, on the same machine (Open3D's ray caster and numba's kernels are
deterministic on one machine, not necessarily across processors):

    lcdbench simulate --fingerprint            # every sequence and a route scenario, about a minute
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Iterable

import numpy as np

log = logging.getLogger(__name__)

#: The route scenario's source: the first ROUTE_FRAMES poses of this sequence, driven anew.
ROUTE_SOURCE, ROUTE_FRAMES = "01", 120


def default_frames(n: int) -> list[int]:
    """The frames a fingerprint simulates of an n-frame sequence: first, middle and last."""
    return sorted({0, n // 2, n - 1})


def sequence_fingerprint(seq, frames: Iterable[int] | None = None) -> str:
    """16 hex digits over a SimSequence's poses, times and the scans of `frames` (default:
    default_frames()), each simulated now (SimSequence.simulate)."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(seq.poses, np.float64).tobytes())
    h.update(np.ascontiguousarray(seq.times, np.float64).tobytes())
    for i in default_frames(len(seq)) if frames is None else frames:
        points = np.ascontiguousarray(seq.simulate(i))
        h.update(f"{i}:{points.shape}:{points.dtype}".encode())
        h.update(points.tobytes())
    return h.hexdigest()[:16]


def fingerprints(sequences: Iterable[str] | None = None, route: bool = True) -> dict[str, str]:
    """Fingerprint of each sim sequence (default: all) and, with `route`, of a scenario driven
    along given poses (lcdbench.sim.scenario.along_route); "all" digests them together."""
    from ..datasets.sim import SimDataset, SimSequence
    from ..sim.scenario import along_route

    ds = SimDataset()
    out = {}
    for s in ds.sequences() if sequences is None else sequences:
        out[s] = sequence_fingerprint(ds.open(s))
        log.info("fingerprint of sim %s: %s", s, out[s])
    if route:
        source = ds.open(ROUTE_SOURCE).poses[:ROUTE_FRAMES]
        out["route"] = sequence_fingerprint(SimSequence("route", along_route(source, seq=ROUTE_SOURCE)))
    out["all"] = hashlib.sha256(repr(sorted(out.items())).encode()).hexdigest()[:16]
    return out
