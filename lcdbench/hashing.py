"""Short stable digests of plain data (configs, parameters)."""

from __future__ import annotations

import hashlib
import json
from typing import Any


def digest(obj: Any, length: int = 12) -> str:
    """Hex digest of the canonical JSON form of `obj`."""
    blob = json.dumps(obj, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:length]
