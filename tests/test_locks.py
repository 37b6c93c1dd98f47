"""The cell claim: racing processes compute a folder once; stale locks are taken over, live ones not."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from lcdbench.locks import LOCK_NAME, ClaimTimeout, claim, read_lock

RACER = r"""
import os, sys, time
from pathlib import Path
from lcdbench.locks import claim

folder = Path(sys.argv[1])
base = folder.parent
(base / f"ready.{os.getpid()}").touch()
while not (base / "go").exists():
    time.sleep(0.002)
done = folder / "done"
with claim(folder, done.exists, heartbeat_s=0.1, stale_after_s=10, poll_s=0.02) as mine:
    if mine:
        with open(base / "computed", "a") as f:
            f.write(f"{os.getpid()}\n")
        time.sleep(0.5)
        done.write_text("x")
print("mine" if mine else "waited")
"""


def _write_lock(folder: Path, host: str, pid: int) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_NAME
    path.write_text(json.dumps({"host": host, "pid": pid, "token": "old", "created": time.time() - 1e4}))
    return path


def test_racing_processes_compute_once(tmp_path: Path) -> None:
    folder = tmp_path / "cell"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    procs = [subprocess.Popen([sys.executable, "-c", RACER, str(folder)], stdout=subprocess.PIPE, text=True, env=env)
             for _ in range(3)]
    deadline = time.monotonic() + 30
    while len(list(tmp_path.glob("ready.*"))) < len(procs):
        assert time.monotonic() < deadline, "racers did not start"
        time.sleep(0.01)
    (tmp_path / "go").touch()
    outs = [p.communicate(timeout=30)[0].strip() for p in procs]
    assert all(p.returncode == 0 for p in procs)
    assert sorted(outs) == ["mine", "waited", "waited"]
    assert len((tmp_path / "computed").read_text().split()) == 1
    assert not (folder / LOCK_NAME).exists()


def test_lock_of_dead_local_process_is_taken_over_at_once(tmp_path: Path) -> None:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    _write_lock(tmp_path / "cell", socket.gethostname(), p.pid)
    t0 = time.monotonic()
    with claim(tmp_path / "cell", lambda: False, stale_after_s=30, heartbeat_s=1, poll_s=0.01) as mine:
        assert mine
        assert read_lock(tmp_path / "cell" / LOCK_NAME).token != "old"
    assert time.monotonic() - t0 < 5
    assert not (tmp_path / "cell" / LOCK_NAME).exists()


def test_lock_without_heartbeat_from_other_host_is_taken_over_after_timeout(tmp_path: Path) -> None:
    _write_lock(tmp_path / "cell", "elsewhere.invalid", 1)
    t0 = time.monotonic()
    with claim(tmp_path / "cell", lambda: False, stale_after_s=0.5, heartbeat_s=0.1, poll_s=0.01) as mine:
        assert mine
    assert 0.5 <= time.monotonic() - t0 < 5


def test_half_written_lock_is_taken_over_after_timeout(tmp_path: Path) -> None:
    (tmp_path / "cell").mkdir()
    (tmp_path / "cell" / LOCK_NAME).write_text('{"host": "x", "pi')
    with claim(tmp_path / "cell", lambda: False, stale_after_s=0.3, heartbeat_s=0.1, poll_s=0.01) as mine:
        assert mine


def test_live_owner_keeps_its_claim_and_waiter_sees_its_result(tmp_path: Path) -> None:
    folder = tmp_path / "cell"
    done = folder / "done"
    holding = threading.Event()
    computed: list[str] = []

    def owner() -> None:
        with claim(folder, done.exists, stale_after_s=0.3, heartbeat_s=0.05, poll_s=0.01) as mine:
            assert mine
            holding.set()
            time.sleep(1.2)  # four times stale_after: only the heartbeat keeps the claim
            computed.append("owner")
            done.write_text("x")

    t = threading.Thread(target=owner)
    t.start()
    holding.wait(5)
    with pytest.raises(ClaimTimeout, match="still claimed"):
        with claim(folder, done.exists, stale_after_s=0.3, heartbeat_s=0.05, poll_s=0.01, timeout_s=0.6):
            pass
    with claim(folder, done.exists, stale_after_s=0.3, heartbeat_s=0.05, poll_s=0.01) as mine:
        assert not mine
    t.join()
    assert computed == ["owner"]


def test_owner_that_fails_passes_the_claim_on(tmp_path: Path) -> None:
    folder = tmp_path / "cell"
    with pytest.raises(RuntimeError):
        with claim(folder, lambda: False, heartbeat_s=0.1, stale_after_s=1) as mine:
            assert mine
            raise RuntimeError("cell crashed")
    assert not (folder / LOCK_NAME).exists()
    with claim(folder, lambda: False, heartbeat_s=0.1, stale_after_s=1) as mine:
        assert mine


def test_release_leaves_a_take_over_alone(tmp_path: Path) -> None:
    folder = tmp_path / "cell"
    with claim(folder, lambda: False, heartbeat_s=0.05, stale_after_s=1) as mine:
        assert mine
        _write_lock(folder, "elsewhere.invalid", 1)  # taken over while we were suspended
        time.sleep(0.15)
    assert read_lock(folder / LOCK_NAME).host == "elsewhere.invalid"


def test_done_folder_is_not_claimed(tmp_path: Path) -> None:
    with claim(tmp_path / "cell", lambda: True) as mine:
        assert not mine
    assert not (tmp_path / "cell" / LOCK_NAME).exists()


def test_folder_created_for_a_claim_that_wrote_nothing_is_removed(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError):
        with claim(tmp_path / "a" / "cell", lambda: False):
            raise RuntimeError("failed before writing anything")
    assert not (tmp_path / "a" / "cell").exists()
    with claim(tmp_path / "b", lambda: False):
        (tmp_path / "b" / "result.json").write_text("{}")
    assert (tmp_path / "b" / "result.json").exists()
