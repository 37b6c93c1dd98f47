"""`lcdbench --help`, `lcdbench list` and the core import neither torch nor open3d."""

from __future__ import annotations

import subprocess
import sys

import pytest

HEAVY = ("torch", "open3d", "numba")


def _imported_modules(code: str) -> set[str]:
    res = subprocess.run([sys.executable, "-X", "importtime", "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    mods = set()
    for line in res.stderr.splitlines():
        if line.startswith("import time:") and "|" in line:
            mods.add(line.rsplit("|", 1)[1].strip())
    return mods


@pytest.mark.parametrize(
    "code",
    [
        "import lcdbench.cli",
        "from lcdbench.cli import cli; cli(['--help'], standalone_mode=False)",
        "from lcdbench.cli import cli; cli(['list'], standalone_mode=False)",
        "import lcdbench.protocol, lcdbench.registry, lcdbench.result, lcdbench.descriptor, lcdbench.matcher",
    ],
)
def test_no_heavy_imports(code: str) -> None:
    mods = _imported_modules(code)
    assert mods, "importtime gave no output"
    top = {m.split(".")[0] for m in mods}
    assert not (top & set(HEAVY)), f"heavy modules imported: {sorted(top & set(HEAVY))}"
