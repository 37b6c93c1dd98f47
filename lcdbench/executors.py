"""Executors that run independent tasks: in this process, or in local worker processes.

An executor yields `(task, outcome)` pairs as tasks finish, where outcome is the function's
return value or the exception it raised; one failed task never stops the others.
"""

from __future__ import annotations

import os
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from typing import Any


class Executor(ABC):
    """Runs `fn(task)` for every task and yields `(task, result or exception)` as they finish."""

    name: str = ""

    @abstractmethod
    def run(self, fn: Callable[[Any], Any], tasks: Sequence[Any]) -> Iterator[tuple[Any, Any]]:
        """Yield (task, outcome) pairs in completion order."""

    def close(self) -> None:
        """Release workers."""

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class InlineExecutor(Executor):
    """Runs tasks one after the other in this process."""

    name = "inline"

    def run(self, fn: Callable[[Any], Any], tasks: Sequence[Any]) -> Iterator[tuple[Any, Any]]:
        for t in tasks:
            try:
                yield t, fn(t)
            except Exception as e:  # noqa: BLE001 - reported per task by the caller
                yield t, e


def _worker_init(threads: int) -> None:
    os.environ["OMP_NUM_THREADS"] = str(threads)
    os.environ["MKL_NUM_THREADS"] = str(threads)
    os.environ.setdefault("LCDBENCH_PROGRESS", "0")


class ProcessExecutor(Executor):
    """Runs tasks in `jobs` local worker processes (spawned, so torch and open3d start clean)."""

    name = "local"

    def __init__(self, jobs: int) -> None:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        threads = max(1, (os.cpu_count() or 1) // jobs)
        self._pool = ProcessPoolExecutor(
            max_workers=jobs, mp_context=mp.get_context("spawn"), initializer=_worker_init, initargs=(threads,)
        )

    def run(self, fn: Callable[[Any], Any], tasks: Sequence[Any]) -> Iterator[tuple[Any, Any]]:
        from concurrent.futures import as_completed

        futures = {self._pool.submit(fn, t): t for t in tasks}
        for fut in as_completed(futures):
            exc = fut.exception()
            yield futures[fut], exc if exc is not None else fut.result()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def local_executor(jobs: int) -> Executor:
    """Inline for one job, worker processes for more."""
    return InlineExecutor() if jobs <= 1 else ProcessExecutor(jobs)
