"""The timed stages of a run and whether each was measured in the run that recorded it.

A run records `timings["stages_cached"]`: the stages among STAGES whose figures were not
measured in the process that wrote the result (their outputs came from a cache, and the figure
is the one the filling run recorded). Runs from before that key are `unknown`, except that
`maps_from_cache` (recorded since the first runs) says the scan, mapping and cut figures are the
cache's.
"""

from __future__ import annotations

import math
from typing import Any

#: Timed stages in pipeline order, with the timings key of each figure (ms per frame).
STAGES = (
    ("scan", "scan_ms_per_frame"),
    ("mapping", "mapping_ms_per_frame"),
    ("cut", "cut_ms_per_frame"),
    ("describe", "descriptor_ms_per_frame"),
)
#: Other per-frame figures that belong to a stage.
STAGE_OF_KEY = {**{key: stage for stage, key in STAGES}, "query_describe_ms_per_frame": "describe"}
#: Stages whose figures come with the maps when `maps_from_cache` (runs without `stages_cached`).
MAP_STAGES = ("scan", "mapping", "cut")

MEASURED, CACHED, UNKNOWN = "measured", "cached", "unknown"


def stage_status(timings: dict[str, Any], stage: str) -> str:
    """MEASURED, CACHED or UNKNOWN (a run from before `stages_cached`) for one stage of a run."""
    cached = timings.get("stages_cached")
    if cached is None:
        return CACHED if timings.get("maps_from_cache") and stage in MAP_STAGES else UNKNOWN
    return CACHED if stage in cached else MEASURED


def measured_figure(timings: dict[str, Any], key: str) -> float:
    """The figure `timings[key]` as a float, NaN where it is missing or its stage was cached."""
    v = timings.get(key)
    stage = STAGE_OF_KEY.get(key)
    if v is None or (stage is not None and stage_status(timings, stage) == CACHED):
        return math.nan
    return float(v)
