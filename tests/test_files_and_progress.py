"""Written files respect the umask (shared file systems); progress bars only on a terminal."""

from __future__ import annotations

import io
import os
import stat
import sys

import numpy as np

from lcdbench import progress
from lcdbench.storage import atomic_savez, atomic_write_json


def test_atomic_writes_respect_the_umask(tmp_path) -> None:
    old = os.umask(0o022)
    try:
        atomic_write_json(tmp_path / "result.json", {"a": 1})
        atomic_savez(tmp_path / "arrays.npz", x=np.arange(3))
        for name in ("result.json", "arrays.npz"):
            assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o644, name
        os.umask(0o077)
        atomic_write_json(tmp_path / "private.json", {})
        assert stat.S_IMODE((tmp_path / "private.json").stat().st_mode) == 0o600
    finally:
        os.umask(old)


def test_progress_only_on_a_terminal(monkeypatch) -> None:
    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    monkeypatch.delenv("LCDBENCH_PROGRESS", raising=False)
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    assert not progress.enabled()
    monkeypatch.setattr(sys, "stderr", Tty())
    assert progress.enabled()
    monkeypatch.setenv("LCDBENCH_PROGRESS", "0")
    assert not progress.enabled()
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    monkeypatch.setenv("LCDBENCH_PROGRESS", "1")
    assert progress.enabled()
