"""Short stable digests: of plain data (configs, parameters), of bytes, of files."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any


def digest(obj: Any, length: int = 12) -> str:
    """Hex digest of the canonical JSON form of `obj`."""
    blob = json.dumps(obj, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:length]


def bytes_digest(*parts: bytes, length: int = 16) -> str:
    """Hex sha256 of the concatenated `parts`, cut to `length` digits."""
    h = hashlib.sha256()
    for p in parts:
        h.update(p)
    return h.hexdigest()[:length]


def file_digest(*paths: str | Path | None, length: int = 16) -> str:
    """Hex sha256 of the concatenated contents of the files (None entries skipped)."""
    return bytes_digest(*(Path(p).read_bytes() for p in paths if p is not None), length=length)


def weights_hash(path: str | Path, train_hint: str) -> str:
    """sha256 (first 16 hex digits) of a model's weights file; a WeightsError naming the file
    when it is missing (with `train_hint`, how to make it) or unreadable."""
    from .errors import WeightsError

    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise WeightsError(f"{path}: weights file missing ({train_hint})") from None
    except OSError as e:
        raise WeightsError(f"{path}: cannot read weights file: {e}") from e
    return bytes_digest(data)
