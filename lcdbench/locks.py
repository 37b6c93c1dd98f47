"""A claim on a run folder that holds across processes and hosts sharing a filesystem.

The claim is a lock file created with O_CREAT|O_EXCL (atomic on local filesystems and NFSv3+),
holding the owner's host, pid and a random token. While the claim is held a thread refreshes the
file's mtime (the heartbeat). A waiter takes a lock over when it is stale:

- its owner ran on this host and that pid no longer exists (immediately), or
- its heartbeat has not moved for `stale_after` seconds of the waiter's own monotonic clock
  (so clocks that differ between hosts do not matter).

Take-overs are serialised by a second O_EXCL file, so two waiters never both take over.
Two owners at once are only possible when a live owner stops heartbeating for longer than
`stale_after` (a suspended process, a frozen mount); writes are atomic, so the worst case is a
cell computed twice with the same result.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from .errors import LcdError

log = logging.getLogger(__name__)

#: Name of the lock file inside the claimed folder.
LOCK_NAME = ".lcdbench.lock"
#: Seconds between heartbeats of a held claim.
HEARTBEAT_S = 5.0
#: Seconds without a heartbeat after which a lock is taken over.
STALE_AFTER_S = 60.0
#: Seconds between checks while waiting for another owner.
POLL_S = 0.25


class ClaimTimeout(LcdError):
    """Waiting for another owner's claim took longer than the caller allowed."""


@dataclass(frozen=True)
class LockInfo:
    """What a lock file says about its owner."""

    host: str
    pid: int
    token: str
    created: float

    def is_dead_here(self) -> bool:
        """Whether the owner ran on this host and its process is gone."""
        return self.host == socket.gethostname() and not _pid_alive(self.pid)


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def read_lock(path: str | Path) -> LockInfo | None:
    """The owner recorded in a lock file; None when the file is gone or unreadable (half-written)."""
    try:
        d = json.loads(Path(path).read_text())
        return LockInfo(str(d["host"]), int(d["pid"]), str(d["token"]), float(d["created"]))
    except (FileNotFoundError, ValueError, KeyError, TypeError):
        return None


def _stat_key(path: Path) -> tuple[int, int, int] | None:
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return (st.st_ino, st.st_mtime_ns, st.st_size)


class _Heartbeat(threading.Thread):
    """Refreshes the lock file's mtime until stopped; notices when the lock was taken away."""

    def __init__(self, path: Path, token: str, every: float) -> None:
        super().__init__(name=f"lcdbench-heartbeat {path.parent.name}", daemon=True)
        self.path, self.token, self.every = path, token, every
        self.stop_event = threading.Event()

    def run(self) -> None:
        while not self.stop_event.wait(self.every):
            info = read_lock(self.path)
            if info is None or info.token != self.token:
                log.warning("claim on %s was taken over by another worker", self.path.parent)
                return
            try:
                os.utime(self.path)
            except FileNotFoundError:
                return


class Claim:
    """A held claim; `release()` (or leaving the `claim()` block) removes the lock file."""

    def __init__(self, path: Path, token: str, heartbeat_s: float) -> None:
        self.path, self.token = path, token
        self._beat = _Heartbeat(path, token, heartbeat_s)
        self._beat.start()

    def release(self) -> None:
        """Stop the heartbeat and remove the lock file if it is still ours."""
        self._beat.stop_event.set()
        self._beat.join()
        info = read_lock(self.path)
        if info is not None and info.token == self.token:
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass


def _try_create(path: Path, heartbeat_s: float) -> Claim | None:
    token = uuid.uuid4().hex
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        return None
    with os.fdopen(fd, "w") as f:
        json.dump({"host": socket.gethostname(), "pid": os.getpid(), "token": token, "created": time.time()}, f)
        f.flush()
        os.fsync(f.fileno())
    return Claim(path, token, heartbeat_s)


def _take_over(path: Path, seen: LockInfo | None, stale_after_s: float) -> bool:
    """Remove the stale lock at `path` if it is still the one judged stale; serialised among waiters."""
    guard = path.with_name(path.name + ".takeover")
    try:
        fd = os.open(guard, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        # A waiter that died inside the (very short) take-over leaves the guard behind.
        try:
            if time.time() - guard.stat().st_mtime > stale_after_s:
                guard.unlink()
        except FileNotFoundError:
            pass
        return False
    os.close(fd)
    try:
        now = read_lock(path)
        if now is not None and (seen is None or now.token != seen.token):
            return False  # written or replaced since it was judged stale
        log.warning("taking over the stale claim on %s (owner %s pid %s)", path.parent,
                    seen.host if seen else "?", seen.pid if seen else "?")
        try:
            path.unlink()
        except FileNotFoundError:
            pass
        return True
    finally:
        try:
            guard.unlink()
        except FileNotFoundError:
            pass


def _remove_if_empty(folder: Path) -> None:
    try:
        folder.rmdir()
    except OSError:
        pass


@contextmanager
def claim(
    folder: str | Path,
    is_done: Callable[[], bool],
    *,
    stale_after_s: float = STALE_AFTER_S,
    heartbeat_s: float = HEARTBEAT_S,
    poll_s: float = POLL_S,
    timeout_s: float | None = None,
) -> Iterator[bool]:
    """Claim `folder` for computing it; yields True when this process should compute it.

    Yields False when `is_done()` became true (another owner finished it) before or while
    waiting. When the other owner goes away without finishing, the claim passes to this process.
    `timeout_s` bounds the wait for a live owner (None waits as long as it keeps heartbeating).
    """
    if heartbeat_s >= stale_after_s:
        raise ValueError("heartbeat_s must be shorter than stale_after_s")
    folder = Path(folder)
    created_folder = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_NAME
    start = time.monotonic()
    seen_key: tuple[int, int, int] | None = None
    seen_since = start
    waited = False
    while True:
        if is_done():
            yield False
            return
        held = _try_create(path, heartbeat_s)
        if held is not None:
            try:
                # The previous owner may have finished between our check and our create.
                if is_done():
                    yield False
                else:
                    if waited:
                        log.info("claimed %s after waiting %.1f s", folder, time.monotonic() - start)
                    yield True
            finally:
                held.release()
                if created_folder:
                    _remove_if_empty(folder)
            return
        if not waited:
            log.info("%s is claimed by another worker; waiting for it", folder)
            waited = True
        key = _stat_key(path)
        now = time.monotonic()
        if key != seen_key:
            seen_key, seen_since = key, now
        if key is not None:
            info = read_lock(path)
            if (info is not None and info.is_dead_here()) or now - seen_since > stale_after_s:
                if _take_over(path, info, stale_after_s):
                    seen_key = None
                    continue
        if timeout_s is not None and now - start > timeout_s:
            raise ClaimTimeout(f"{folder}: still claimed by another worker after {timeout_s:g} s ({path})")
        time.sleep(poll_s)
