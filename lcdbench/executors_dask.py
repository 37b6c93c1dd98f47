"""The dask.distributed executor: each bench task (a map pass, a cell) is a task on a cluster.

Without a scheduler address a LocalCluster of worker processes starts on this machine; with one,
the executor connects to a running cluster (`tcp://host:port`, e.g. a dask-jobqueue SLURMCluster).
Every worker must have lcdbench (and the plugins the grid uses) installed and must see the results
folder and the map cache at the same paths. A worker killed in the middle of a task makes the
scheduler run the task again on another worker (up to `distributed.scheduler.allowed-failures`
times); the claim on the cell folder (lcdbench.locks) makes sure a cell is computed once.

dask is an optional extra (`pip install "lcdbench[dask]"`): only this module imports it.
"""

from __future__ import annotations

import importlib.util
import logging
import os
import uuid
import warnings
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from .errors import ConfigError, LcdError
from .executors import Executor

log = logging.getLogger(__name__)

#: Seconds to wait for a scheduler before giving up with a one-line error.
CONNECT_TIMEOUT_S = 5.0
#: How many workers may die running one task before it is reported failed (LocalCluster only;
#: a running cluster uses its scheduler's `distributed.scheduler.allowed-failures`, default 3).
ALLOWED_FAILURES = 3
#: Dashboard port of a LocalCluster; dask moves to a free port when it is taken.
DASHBOARD_ADDRESS = ":8787"
#: Environment variables passed from this process to every task, so workers use the same cache.
FORWARDED_ENV = ("LCDBENCH_CACHE",)


def _import_distributed() -> Any:
    try:
        import distributed
    except ImportError:
        raise ConfigError('the dask executor needs dask.distributed: pip install "lcdbench[dask]"') from None
    return distributed


class _InWorker:
    """Runs `fn(task)` on a worker with this process's cache settings and no progress bars."""

    def __init__(self, fn: Callable[[Any], Any], env: dict[str, str]) -> None:
        self.fn, self.env = fn, env

    def __call__(self, task: Any) -> Any:
        os.environ.update(self.env)
        os.environ.setdefault("LCDBENCH_PROGRESS", "0")
        return self.fn(task)


def _forwarded_env() -> dict[str, str]:
    return {k: os.path.abspath(os.environ[k]) for k in FORWARDED_ENV if os.environ.get(k)}


def _one_line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__


def _dask_log_level() -> int:
    """dask's own log level: quiet (the bench reports failures itself) unless lcdbench logs debug."""
    return logging.WARNING if logging.getLogger("lcdbench").getEffectiveLevel() <= logging.DEBUG else logging.CRITICAL


def _probe_tcp(address: str, timeout: float) -> None:
    """Raise OSError unless a dask scheduler answers at the tcp `address` within `timeout` s.

    A refused port fails at once (not after dask's connect retries), and a peer that accepts
    but never answers (dask's handshake waits for it without a bound) fails after `timeout`.
    """
    import asyncio
    import socket
    from concurrent.futures import ThreadPoolExecutor

    from distributed.comm import parse_address
    from distributed.comm.addressing import parse_host_port
    from distributed.core import rpc

    socket.create_connection(parse_host_port(parse_address(address)[1]), timeout=timeout).close()

    async def identity() -> None:
        async with rpc(address, timeout=timeout) as r:
            await r.identity()

    async def bounded() -> None:
        try:
            await asyncio.wait_for(identity(), timeout)
        except asyncio.TimeoutError:
            raise OSError(f"no answer from a dask scheduler within {timeout:g} s") from None

    # In a thread of its own, so this works whether or not the caller runs an event loop.
    with ThreadPoolExecutor(1) as pool:
        pool.submit(asyncio.run, bounded()).result()


def _connect(distributed: Any, address: str, timeout: float) -> Any:
    """A Client of the scheduler at `address`, or a one-line LcdError within about `timeout` s."""
    import gc

    from distributed.comm import parse_address

    error = None
    try:
        if parse_address(address)[0] == "tcp":
            _probe_tcp(address, timeout)
        return distributed.Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError, TypeError) as e:
        error = f"cannot reach the dask scheduler at {address}: {_one_line(e)}"
    # A Client that failed to connect is only closed when collected: do it now, while its
    # event loop still runs, not at interpreter exit (where it stalls and prints a traceback).
    gc.collect()
    raise LcdError(error)


class DaskExecutor(Executor):
    """Runs tasks on a dask.distributed cluster: the one at `scheduler`, else a new LocalCluster
    of `jobs` single-threaded worker processes on this machine."""

    name = "dask"

    def __init__(
        self,
        scheduler: str | None = None,
        jobs: int = 1,
        *,
        connect_timeout_s: float | None = None,
        allowed_failures: int = ALLOWED_FAILURES,
        dashboard_address: str = DASHBOARD_ADDRESS,
    ) -> None:
        distributed = _import_distributed()

        self._cluster: Any = None
        # dask logs at INFO through the root handler: quiet it in this process while the executor
        # lives, and in LocalCluster workers through the dask config they inherit.
        level = _dask_log_level()
        self._dask_logger = logging.getLogger("distributed")
        self._old_level = self._dask_logger.level
        self._dask_logger.setLevel(level)
        timeout = CONNECT_TIMEOUT_S if connect_timeout_s is None else connect_timeout_s
        try:
            if scheduler:
                self._client = _connect(distributed, scheduler, timeout)
                log.info("connected to the dask scheduler at %s (%d workers)", scheduler,
                         len(self._client.scheduler_info().get("workers", {})))
            else:
                self._start_local(distributed, jobs, allowed_failures, dashboard_address, level)
        except BaseException:
            if self._cluster is not None:
                self._cluster.close()
            self._dask_logger.setLevel(self._old_level)
            raise
        link = self.dashboard_link
        if link:
            log.info("dask dashboard: %s", link)

    def _start_local(self, distributed: Any, jobs: int, allowed_failures: int, dashboard_address: str,
                     level: int) -> None:
        import dask

        if jobs < 1:
            raise ConfigError(f"--jobs must be >= 1, got {jobs}")
        worker_config = {"distributed.scheduler.allowed-failures": allowed_failures,
                         "logging.distributed": logging.getLevelName(level).lower()}
        with dask.config.set(worker_config), warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=r"Port \d+ is already in use")
            self._cluster = distributed.LocalCluster(
                n_workers=jobs, threads_per_worker=1, processes=True,
                dashboard_address=dashboard_address, silence_logs=level,
                env={"LCDBENCH_PROGRESS": "0"},
            )
        self._client = distributed.Client(self._cluster, set_as_default=False)
        log.info("started a dask LocalCluster of %d worker processes at %s", jobs, self._cluster.scheduler_address)

    @property
    def dashboard_link(self) -> str | None:
        """The scheduler's dashboard URL, or None when it serves none."""
        try:
            return self._client.dashboard_link
        except (KeyError, AttributeError):
            return None

    @property
    def dashboard_note(self) -> str:
        """One line for the user: where the dashboard is (and whether bokeh is needed to see it)."""
        link = self.dashboard_link
        if not link:
            return "dask dashboard: not served by this scheduler"
        if self._cluster is not None and importlib.util.find_spec("bokeh") is None:
            return f"dask dashboard: {link} (install bokeh>=3.1 to see it)"
        return f"dask dashboard: {link}"

    @property
    def client(self) -> Any:
        """The dask.distributed Client (for callers that need the cluster itself)."""
        return self._client

    def run(self, fn: Callable[[Any], Any], tasks: Sequence[Any]) -> Iterator[tuple[Any, Any]]:
        from distributed import as_completed

        if not tasks:
            return
        wrapped = _InWorker(fn, _forwarded_env())
        prefix = getattr(fn, "__name__", "task")
        futures = {
            self._client.submit(wrapped, t, key=f"{prefix}-{uuid.uuid4().hex}", pure=False): t for t in tasks
        }
        pending = set(futures)
        try:
            for fut in as_completed(futures, loop=self._client.loop):
                pending.discard(fut)
                try:
                    outcome = fut.result()
                except BaseException as e:  # noqa: BLE001 - a task's error (or KilledWorker) is its outcome
                    if isinstance(e, (KeyboardInterrupt, SystemExit)):
                        raise
                    outcome = e
                fut.release()
                yield futures[fut], outcome
        finally:
            if pending:
                self._client.cancel(list(pending))

    def close(self) -> None:
        """Disconnect; a LocalCluster this executor started is shut down."""
        try:
            self._client.close()
        finally:
            try:
                if self._cluster is not None:
                    self._cluster.close()
            finally:
                self._dask_logger.setLevel(self._old_level)
