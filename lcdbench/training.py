"""What the training of every learned plugin shares (the BiGANs, OverlapTransformer): the device,
checkpoint and weights files read safely, the per-epoch CSV, figures written atomically, the
provenance of a finished run, and the label that says whether its data was simulated.

torch and matplotlib are imported inside the functions, so that importing this stays light.
"""

from __future__ import annotations

import csv
import io
import logging
import platform
import re
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from .errors import ConfigError, PluginError, WeightsError
from .storage import atomic_write_bytes

log = logging.getLogger(__name__)


def resolve_device(device: str) -> Any:
    """'auto' -> cuda when available, else cpu; 'cuda' without a GPU is a ConfigError."""
    import torch

    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cuda" and not torch.cuda.is_available():
        raise ConfigError("--device cuda asked for, but torch sees no CUDA device")
    return torch.device(device)


def parse_sequences(text: str) -> list[str]:
    """'01-08' -> ['01', ..., '08']; '01,03' -> ['01', '03']; ranges keep the digit width."""
    out: list[str] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        m = re.fullmatch(r"(\d+)-(\d+)", part)
        if m:
            a, b = int(m.group(1)), int(m.group(2))
            if b < a:
                raise ConfigError(f"bad sequence range {part!r}")
            width = len(m.group(1))
            out += [str(i).zfill(width) for i in range(a, b + 1)]
        else:
            out.append(part)
    if not out:
        raise ConfigError(f"no sequences in {text!r}")
    return out


def dataset_is_simulated(spec: str | None) -> bool | None:
    """The `simulated` attribute of the dataset plugin named in `spec` (`name[:ARG]`); None,
    logged, when no such plugin is installed (e.g. a snapshot from elsewhere) or no spec is known."""
    from .registry import load

    if not spec:
        return None
    try:
        return bool(getattr(load("dataset", str(spec).partition(":")[0]), "simulated", False))
    except PluginError as e:
        log.warning("cannot tell whether the training data is simulated: %s", e)
        return None


def data_label(spec: str | None) -> str:
    """How a figure names its training data: 'SIMULATED training data' for a simulated dataset,
    else the dataset's name (or that its origin is unknown)."""
    simulated = dataset_is_simulated(spec)
    if simulated:
        return "SIMULATED training data"
    if simulated is None:
        return "training data of unknown origin"
    return f"training data: {str(spec).partition(':')[0]}"


def save_torch(path: Path, obj: Any) -> Path:
    """torch.save `obj` (tensors and plain data only) to `path` atomically."""
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write_bytes(path, buf.getvalue())
    return path


def load_torch(path: Path, fmt: str, what: str, device: Any = "cpu") -> dict[str, Any]:
    """A dict saved by save_torch, read with weights_only=True; WeightsError naming the file when
    it is unreadable or its "format" is not `fmt` (`what` names the expected kind of file)."""
    import torch

    try:
        blob = torch.load(path, map_location=device, weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is one clear error
        raise WeightsError(f"{path}: not a readable {what} ({type(e).__name__}: {e})") from e
    if not isinstance(blob, dict) or blob.get("format") != fmt:
        raise WeightsError(f"{path}: not an lcdbench {what} (format {fmt!r} expected)")
    return blob


def check_resumable(path: Path, state: dict[str, Any], config: dict[str, Any], data_hash: str) -> None:
    """ConfigError when a checkpoint was trained with another configuration or on other data."""
    if state.get("config") != config:
        raise ConfigError(f"{path}: checkpoint was trained with {state.get('config')}, not {config}; "
                          "use another --out folder or the same options")
    if state.get("data_hash") != data_hash:
        raise ConfigError(f"{path}: checkpoint's training data hash {state.get('data_hash')} differs from {data_hash}")


def write_history_csv(history: list[dict[str, Any]], path: Path) -> Path:
    """The per-epoch rows as CSV (every key any row has, in order of appearance; floats to 6 digits)."""
    keys: list[str] = []
    for row in history:
        keys += [k for k in row if k not in keys]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    for row in history:
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    atomic_write_bytes(path, buf.getvalue().encode())
    return path


def save_png(fig: Any, path: Path, dpi: int = 90) -> None:
    """Lay out a matplotlib figure, write it as PNG atomically and close it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def run_provenance(trainer: Any, data: Any, dataset: str, command: str, t_data: float) -> dict[str, Any]:
    """The metadata every finished training run records (a plugin adds its own): the command,
    seed, epochs, configuration, training data, wall times, device, versions and whether the
    data was simulated. `trainer` has cfg (a dataclass with `seed`), epoch, history, wall_s and
    device; `data` has data_hash and info."""
    from dataclasses import asdict

    import torch

    from . import __version__

    return {
        "command": command,
        "seed": trainer.cfg.seed,
        "epochs": trainer.epoch,
        "config": asdict(trainer.cfg),
        "training_data": {"hash": data.data_hash, **data.info},
        "training_wall_s": round(trainer.wall_s, 1),
        "data_extraction_s": round(t_data, 1),
        "device": str(trainer.device),
        "torch_threads": torch.get_num_threads(),
        "lcdbench_version": __version__,
        "torch_version": torch.__version__,
        "python": platform.python_version(),
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "simulated": dataset_is_simulated(dataset),
    }
