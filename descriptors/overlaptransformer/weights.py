"""OverlapTransformer weights: the file format, safe loading with fit checks, export after training.

`overlaptransformer.pt` is a plain dict saved with torch.save and read with
torch.load(weights_only=True): {"format", "descriptor", "arch" (nets.Arch as a dict),
"projection" (range_image.Projection as a dict), "model" (the state dict, floating tensors as
float16, run as float32)}. `overlaptransformer.json` beside it holds the metadata (command,
seed, epochs, data hash, held-out quality, versions, wall time).

Only `file_hash`, `bundled_path` and `bundled_arch` are torch-free; the rest imports torch lazily.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from lcdbench.errors import ConfigError, WeightsError
from lcdbench.hashing import weights_hash
from lcdbench.training import load_torch

#: Folder of the bundled weights (installed as package data).
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
FORMAT = "lcdbench-overlaptransformer-weights-1"
NAME = "overlaptransformer"


def bundled_path() -> Path:
    """Path of the bundled weights file."""
    return WEIGHTS_DIR / f"{NAME}.pt"


def bundled_arch() -> dict[str, Any]:
    """The network sizes of the bundled weights (their JSON's `arch`; {} = the authors' when none
    are bundled)."""
    import json

    js = WEIGHTS_DIR / f"{NAME}.json"
    if not js.exists():
        return {}
    try:
        return dict(json.loads(js.read_text())["arch"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise WeightsError(f"{js}: no readable 'arch' in the bundled weights' metadata ({e})") from e


def file_hash(path: str | Path) -> str:
    """sha256 (first 16 hex digits) of a weights file; WeightsError when it is missing."""
    return weights_hash(path, f"train it with `lcdbench train --descriptor {NAME} --export DIR`")


def load_network(path: str | Path) -> tuple[Any, Any]:
    """The network (eval mode, float32) and its range-image Projection from a weights file.

    WeightsError naming the file when it is missing or unreadable, is not this format, its
    arch or projection is invalid, or the state dict's keys or tensor shapes do not fit the
    network that arch builds.
    """
    import torch

    from .nets import Arch, OverlapTransformer
    from .range_image import Projection

    path = Path(path)
    file_hash(path)
    blob = load_torch(path, FORMAT, "OverlapTransformer weights file")
    try:
        arch = Arch.from_dict(dict(blob.get("arch") or {}))
        proj = Projection(**dict(blob.get("projection") or {}))
    except (ConfigError, TypeError, ValueError) as e:
        raise WeightsError(f"{path}: bad arch or projection in the weights file: {e}") from e
    if (proj.rows, proj.cols) != (arch.rows, arch.cols):
        raise WeightsError(f"{path}: projection {proj.rows} x {proj.cols} does not fit the network's {arch.rows} x {arch.cols}")
    sd = blob.get("model")
    if not isinstance(sd, dict):
        raise WeightsError(f"{path}: no 'model' weights in the file")
    net = OverlapTransformer(arch)
    want = net.state_dict()
    missing, extra = sorted(set(want) - set(sd)), sorted(set(sd) - set(want))
    if missing or extra:
        raise WeightsError(f"{path}: keys do not fit the network: missing {missing[:3]}, unexpected {extra[:3]}")
    for key, t in want.items():
        v = sd[key]
        if not isinstance(v, torch.Tensor) or tuple(v.shape) != tuple(t.shape):
            got = tuple(v.shape) if isinstance(v, torch.Tensor) else type(v).__name__
            raise WeightsError(f"{path}: {key} has shape {got}, the network needs {tuple(t.shape)}")
    net.load_state_dict({k: v.to(want[k].dtype) for k, v in sd.items()})
    return net.eval(), proj


def export_weights(net: Any, proj: Any, out_dir: str | Path, metadata: dict[str, Any]) -> tuple[Path, Path]:
    """Write overlaptransformer.pt (float16) and overlaptransformer.json into out_dir."""
    import torch

    from lcdbench.storage import atomic_write_bytes, atomic_write_json

    out_dir = Path(out_dir)
    sd = {k: (v.detach().cpu().half() if v.is_floating_point() else v.detach().cpu()) for k, v in net.state_dict().items()}
    blob = {"format": FORMAT, "descriptor": NAME, "arch": net.arch.as_dict(), "projection": proj.as_dict(), "model": sd}
    buf = io.BytesIO()
    torch.save(blob, buf)
    pt = out_dir / f"{NAME}.pt"
    atomic_write_bytes(pt, buf.getvalue())
    meta = {**metadata, "weights_file": pt.name, "weights_sha256_16": file_hash(pt), "arch": blob["arch"],
            "projection": blob["projection"], "stored_dtype": "float16"}
    js = out_dir / f"{NAME}.json"
    atomic_write_json(js, meta)
    return pt, js
