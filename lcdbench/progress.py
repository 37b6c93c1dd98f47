"""Progress bars for long work (tqdm on stderr).

Shown only when stderr is a terminal (a log file or a pipe would fill with control
characters); LCDBENCH_PROGRESS=1 forces them on, LCDBENCH_PROGRESS=0 off.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")


def enabled() -> bool:
    """Whether progress bars are shown (module docstring)."""
    import sys

    env = os.environ.get("LCDBENCH_PROGRESS")
    if env is not None:
        return env != "0"
    return bool(getattr(sys.stderr, "isatty", lambda: False)())


def progress(iterable: Iterable[T], desc: str, total: int | None = None, unit: str = "it") -> Iterator[T]:
    """Wrap an iterable in a progress bar labelled `desc`."""
    from tqdm.auto import tqdm

    return iter(tqdm(iterable, desc=desc, total=total, unit=unit, disable=not enabled(), leave=False, dynamic_ncols=True))
