"""The scan cache: a second access reads the scan instead of simulating it, the bytes are the
simulator's, a corrupt entry is simulated again with a warning, `lcdbench simulate` shares it."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from click.testing import CliRunner

from lcdbench.datasets import scan_cache
from lcdbench.cli import cli
from lcdbench.datasets.kitti import KittiDataset
from lcdbench.datasets.sim import SimDataset
from lcdbench.sim.sensor import LidarSim


@pytest.fixture
def calls(monkeypatch: pytest.MonkeyPatch, tmp_path) -> list[int]:
    """A fresh cache folder and a record of every simulated scan."""
    monkeypatch.setenv("LCDBENCH_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv(scan_cache.ENV_SWITCH, raising=False)
    made: list[int] = []
    real = LidarSim.scan

    def counting(self, *args, **kwargs):
        made.append(1)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(LidarSim, "scan", counting)
    return made


def test_second_access_reads_the_cache(calls: list[int]) -> None:
    first = SimDataset("frames=3").open("10").points(2)
    assert len(calls) == 1
    again = SimDataset("frames=3").open("10").points(2)
    assert len(calls) == 1  # not simulated again
    assert again.dtype == first.dtype and np.array_equal(again, first)
    # the first frames of the full sequence are the same frames: same entries
    assert np.array_equal(SimDataset().open("10").points(2), first)
    assert len(calls) == 1
    # another frame or sequence is another entry
    SimDataset("frames=3").open("10").points(1)
    SimDataset("frames=3").open("09").points(2)
    assert len(calls) == 3


def test_cached_bytes_are_the_simulators(calls: list[int], monkeypatch: pytest.MonkeyPatch) -> None:
    cached = SimDataset("frames=2").open("09").points(1)
    cached = SimDataset("frames=2").open("09").points(1)  # read back
    monkeypatch.setenv(scan_cache.ENV_SWITCH, "0")
    fresh = SimDataset("frames=2").open("09").points(1)
    assert len(calls) == 2  # the switch simulates without reading
    assert fresh.tobytes() == cached.tobytes()


@pytest.mark.parametrize("damage", ["truncate", "garbage", "other_key"])
def test_corrupt_entry_is_simulated_again(calls: list[int], caplog: pytest.LogCaptureFixture, damage: str) -> None:
    seq = SimDataset("frames=2").open("10")
    good = seq.points(1)
    path = scan_cache.entry_path(scan_cache.sequence_meta(seq.scenario, seq.sensor), 1)
    assert path.is_file()
    data = path.read_bytes()
    if damage == "truncate":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "garbage":
        path.write_bytes(data[:200] + bytes(len(data) - 400) + data[-200:])
    else:  # a sound entry, but of another frame
        seq.points(0)
        path.write_bytes(path.with_name("000000.npz").read_bytes())
    n = len(calls)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="lcdbench.datasets.scan_cache"):
        again = SimDataset("frames=2").open("10").points(1)
    assert np.array_equal(again, good)
    assert len(calls) == n + 1
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "corrupt" in warnings[0].getMessage() and "\n" not in warnings[0].getMessage()
    # the entry was replaced: the next access reads it
    SimDataset("frames=2").open("10").points(1)
    assert len(calls) == n + 1


def test_simulate_command_shares_the_cache(calls: list[int], tmp_path) -> None:
    r = CliRunner().invoke(cli, ["simulate", "--sequence", "09", "--frames", "2", "--out", str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    assert len(calls) == 2
    again = SimDataset("frames=2").open("09")
    written = KittiDataset(str(tmp_path / "out")).open("09")
    for i in range(2):
        assert np.array_equal(again.points(i), written.points(i))
    assert len(calls) == 2


def test_unwritable_cache_costs_only_the_cache(calls: list[int], monkeypatch: pytest.MonkeyPatch,
                                               caplog: pytest.LogCaptureFixture) -> None:
    def full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(scan_cache, "atomic_write_bytes", full)
    monkeypatch.setattr(scan_cache, "_unwritable", set())
    seq = SimDataset("frames=3").open("10")
    with caplog.at_level(logging.WARNING, logger="lcdbench.datasets.scan_cache"):
        a, b = seq.points(1), seq.points(2)
    assert len(calls) == 2 and len(a) and len(b)
    assert len([r for r in caplog.records if r.levelno == logging.WARNING]) == 1  # once, not per frame


def test_scans_read_ahead_on_threads_are_the_sequential_ones(monkeypatch) -> None:
    """iter_points with threads gives the same scans, in order, as reading them one by one, and
    charges a TimedSequence no more than the wall time it waited."""
    import time

    from lcdbench.datasets.sim import SimDataset
    from lcdbench.frames import HeadSequence, TimedSequence, iter_points

    monkeypatch.setenv("LCDBENCH_SCAN_CACHE", "0")
    seq = HeadSequence(SimDataset().open("09"), 9)
    assert seq.concurrent_points
    one = [seq.points(i) for i in range(9)]
    timed = TimedSequence(seq)
    t0 = time.perf_counter()
    many = list(iter_points(timed, range(9), threads=2, ahead=3))
    wall = time.perf_counter() - t0
    assert len(many) == 9 and all(np.array_equal(a, b) for a, b in zip(one, many))
    assert 0 < timed.read_s <= wall
