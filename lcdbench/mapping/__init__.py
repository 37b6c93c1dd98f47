"""lcdbench.mapping: the local occupancy map, viewpoint extraction and the map cache (Step 1)."""

from .build import extract_maps
from .cache import MAPS_VERSION
from .localmap import DEFAULT_CONF as MAPPER_DEFAULTS
from .localmap import LocalMapper

__all__ = ["extract_maps", "LocalMapper", "MAPPER_DEFAULTS", "MAPS_VERSION"]
