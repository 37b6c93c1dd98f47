"""Bundled BiGAN weights: the file format, safe loading with fit checks, and export after training.

A weights file `<name>.pt` is a plain dict saved with torch.save and read with
torch.load(weights_only=True): {"format", "descriptor", "arch", and per part a state dict:
"encoder_2d", "encoder_3d", "decoder_2d"}. Floating tensors are stored as float16 (the bundled
files must stay small) and run as float32. `<name>.json` beside it holds the metadata (command,
seed, epochs, data hash, final losses, versions, wall time).

Only `file_hash` is torch-free; everything else imports torch lazily.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from lcdbench.errors import WeightsError
from lcdbench.hashing import weights_hash
from lcdbench.training import load_torch

#: Folder of the bundled weights (installed as package data).
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
FORMAT = "lcdbench-bigan-weights-1"
#: Parts exported for each trained descriptor (encoders for features, the decoders for recon).
EXPORT_PARTS = {
    "2d": ("encoder_2d", "decoder_2d"),
    "3d": ("encoder_3d", "decoder_3d"),
    "mix": ("encoder_2d", "encoder_3d", "decoder_2d", "decoder_3d"),
}


def bundled_path(name: str) -> Path:
    """Path of the bundled weights file of a trained descriptor ('2d', '3d' or 'mix')."""
    return WEIGHTS_DIR / f"{name}.pt"


def file_hash(path: str | Path) -> str:
    """sha256 (first 16 hex digits) of a weights file; WeightsError when it is missing."""
    return weights_hash(path, "train it with `lcdbench train` and --export")


def _build(part: str, width: float = 1.0):
    from .nets import Decoder, Encoder

    role, kind = part.split("_")
    return (Encoder if role == "encoder" else Decoder)(kind, width)


def _width(blob: dict, kind: str) -> float:
    arch = blob.get("arch")
    w = arch.get(kind, {}).get("width", 1.0) if isinstance(arch, dict) else 1.0
    return float(w) if isinstance(w, (int, float)) and w > 0 else 1.0


def load_parts(path: str | Path, parts: tuple[str, ...]) -> dict[str, Any]:
    """Networks (eval mode, float32) of the named parts from a weights file.

    Raises WeightsError naming the file when it is missing or unreadable, lacks a part, or a
    part's keys or tensor shapes do not fit the network of nets.ARCH.
    """
    import torch

    path = Path(path)
    file_hash(path)
    blob = load_torch(path, FORMAT, "BiGAN weights file")
    out = {}
    for part in parts:
        sd = blob.get(part)
        if not isinstance(sd, dict):
            raise WeightsError(f"{path}: no {part!r} weights in the file (has: {sorted(k for k in blob if '_' in k)})")
        net = _build(part, _width(blob, part.split("_")[1]))
        want = net.state_dict()
        missing = sorted(set(want) - set(sd))
        extra = sorted(set(sd) - set(want))
        if missing or extra:
            raise WeightsError(f"{path}: {part} keys do not fit the network: missing {missing[:3]}, unexpected {extra[:3]}")
        for key, t in want.items():
            if not isinstance(sd[key], torch.Tensor) or tuple(sd[key].shape) != tuple(t.shape):
                got = tuple(sd[key].shape) if isinstance(sd[key], torch.Tensor) else type(sd[key]).__name__
                raise WeightsError(f"{path}: {part}.{key} has shape {got}, the network needs {tuple(t.shape)}")
        net.load_state_dict({k: v.to(want[k].dtype) for k, v in sd.items()})
        net.eval()
        out[part] = net
    return out


def _half(sd: dict) -> dict:
    return {k: (v.detach().cpu().half() if v.is_floating_point() else v.detach().cpu()) for k, v in sd.items()}


def export_weights(trainer, out_dir: str | Path, metadata: dict[str, Any]) -> tuple[Path, Path]:
    """Write `<descriptor>.pt` (float16 parts) and `<descriptor>.json` into out_dir."""
    import torch

    from lcdbench.storage import atomic_write_bytes, atomic_write_json

    from .nets import ARCH

    name = trainer.cfg.descriptor
    out_dir = Path(out_dir)
    blob: dict[str, Any] = {"format": FORMAT, "descriptor": name, "arch": {}}
    for part in EXPORT_PARTS[name]:
        role, kind = part.split("_")
        m = trainer.models[kind]
        blob[part] = _half((m.encoder if role == "encoder" else m.decoder).state_dict())
        blob["arch"][kind] = {k: list(v) if isinstance(v, tuple) else v for k, v in ARCH[kind].items()}
        blob["arch"][kind]["width"] = float(m.width)
    buf = io.BytesIO()
    torch.save(blob, buf)
    pt = out_dir / f"{name}.pt"
    atomic_write_bytes(pt, buf.getvalue())
    meta = {**metadata, "weights_file": pt.name, "weights_sha256_16": file_hash(pt), "parts": list(EXPORT_PARTS[name]),
            "arch": blob["arch"], "stored_dtype": "float16"}
    js = out_dir / f"{name}.json"
    atomic_write_json(js, meta)
    return pt, js
