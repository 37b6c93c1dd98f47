"""The Result of a run: a JSON envelope (result.json) and per-query arrays (arrays.npz)."""

from __future__ import annotations

import datetime as _dt
import json
import platform
import subprocess
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .errors import DataError
from .storage import atomic_savez, atomic_write_json

#: 2: metrics gain recall_at_n, extended_precision, and max_f1 / average_precision become
#: {"paper", "strict"} (schema 1: paper floats; `metrics.metric_value` reads both); arrays.npz
#: gains has_candidate and, from a ranking matcher, top_refs / top_correct.
SCHEMA_VERSION = 2
#: The schema versions `Result.load` reads.
READABLE_SCHEMAS = (1, 2)
RESULT_FILE = "result.json"
ARRAYS_FILE = "arrays.npz"
#: The per-query arrays every run saves (besides query_viewpoint and true_xy_yaw; with a rotation
#: search, K > 1, also rotation_argmin: the heading index k of the query's maps that matched).
#: Schema 1 runs lack has_candidate (they took it as pred_ref >= 0).
ARRAY_KEYS = ("sequence", "query_index", "pred_ref", "score", "correct", "has_true_match", "has_candidate")
#: Saved when the matcher ranks references (Matches.top_refs): (n_query, metrics.TOP_K), best first,
#: top_refs -1 and top_correct False where a query had fewer candidates; top_correct[:, 0] == correct.
RANKED_KEYS = ("top_refs", "top_correct")


def machine_info() -> dict[str, Any]:
    """Machine description for the envelope (pytest-benchmark style)."""
    import os

    return {
        "node": platform.node(),
        "system": platform.system(),
        "release": platform.release(),
        "machine": platform.machine(),
        "processor": platform.processor(),
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
    }


def cpu_model() -> str:
    """The CPU's model name (Linux: /proc/cpuinfo's `model name`), else platform.processor()."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name") and ":" in line:
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def git_commit() -> str | None:
    """The commit of the lcdbench checkout, or None when not run from one."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()
        return out + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


def versions() -> dict[str, str]:
    """Versions of lcdbench and the libraries results depend on (only those installed)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {"lcdbench": __version__}
    for pkg in ("numpy", "scikit-learn", "torch", "open3d"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            pass
    return out


@dataclass
class Result:
    """A finished run: `info` (what ran, where), `metrics`, `per_sequence` metrics, `timings`,
    and the per-query `arrays` from which every figure can be recomputed."""

    info: dict[str, Any]
    metrics: dict[str, Any]
    per_sequence: dict[str, dict[str, Any]]
    timings: dict[str, float]
    arrays: dict[str, np.ndarray] = field(default_factory=dict)

    @staticmethod
    def make_info(**fields: Any) -> dict[str, Any]:
        """An info block with schema, versions, time, machine and commit, plus `fields`."""
        return {
            "schema_version": SCHEMA_VERSION,
            "lcdbench_version": __version__,
            "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "machine": machine_info(),
            "versions": versions(),
            "git_commit": git_commit(),
            **fields,
        }

    def to_json(self) -> dict[str, Any]:
        """The result.json envelope."""
        return {**self.info, "metrics": self.metrics, "per_sequence": self.per_sequence, "timings": self.timings}

    def save(self, folder: str | Path) -> Path:
        """Write arrays.npz then result.json (the latter last: its presence marks a finished run)."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        atomic_savez(folder / ARRAYS_FILE, **self.arrays)
        atomic_write_json(folder / RESULT_FILE, self.to_json())
        return folder

    @classmethod
    def load(cls, folder: str | Path, arrays: bool = True) -> "Result":
        """Read a saved run folder of any READABLE_SCHEMAS version, as stored (a schema 1 run
        keeps its schema_version and metric shapes); a missing or broken file raises DataError
        naming it."""
        folder = Path(folder)
        path = folder / RESULT_FILE
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise DataError(f"{path}: no result.json (not a finished run folder)") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise DataError(f"{path}: corrupt result file: {e}") from None
        if data.get("schema_version") not in READABLE_SCHEMAS:
            raise DataError(f"{path}: schema_version {data.get('schema_version')!r}, expected one of "
                            f"{', '.join(map(str, READABLE_SCHEMAS))}")
        metrics = data.pop("metrics", {})
        per_seq = data.pop("per_sequence", {})
        timings = data.pop("timings", {})
        arrs: dict[str, np.ndarray] = {}
        if arrays:
            apath = folder / ARRAYS_FILE
            try:
                with np.load(apath, allow_pickle=False) as z:
                    arrs = {k: z[k] for k in z.files}
            except FileNotFoundError:
                raise DataError(f"{apath}: missing per-query arrays") from None
            except (ValueError, OSError, zipfile.BadZipFile, KeyError) as e:
                raise DataError(f"{apath}: corrupt arrays file: {e}") from None
        return cls(data, metrics, per_seq, timings, arrs)
