"""The dask executor on loopback: same metrics as the local executor, killed workers, bad scheduler."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed")

import lcdbench.bench as bench  # noqa: E402
import lcdbench.executors_dask as executors_dask  # noqa: E402
from lcdbench.cli import cli  # noqa: E402
from lcdbench.errors import ConfigError, LcdError  # noqa: E402
from lcdbench.executors_dask import DaskExecutor  # noqa: E402
from lcdbench.locks import LOCK_NAME  # noqa: E402
from lcdbench.protocol import expand_protocols  # noqa: E402

FRAMES = 30
GRID_ARGS = ["--descriptors", "sad", "--protocols", "T1_R0.1,T1_R1", "--seeds", "2", "--sequence", "00",
             "--frames", str(FRAMES), "--matcher", "nearest"]


def _cells(out: Path) -> list[bench.Cell]:
    return bench.grid(["sad"], expand_protocols("T1_R0.1,T1_R1"), seeds=2, out=out, sequences=("00",),
                      frames=FRAMES, matcher="nearest")


def _comparable(run_dir: Path) -> tuple[dict, dict[str, np.ndarray]]:
    """The parts of a run that must not depend on where it ran: metrics and per-query arrays."""
    d = json.loads((run_dir / "result.json").read_text())
    with np.load(run_dir / "arrays.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    return {"metrics": d["metrics"], "per_sequence": d["per_sequence"], "config": d["config"]}, arrays


def _assert_same_runs(a: Path, b: Path) -> None:
    runs_a = sorted(p.parent.relative_to(a) for p in a.rglob("result.json"))
    runs_b = sorted(p.parent.relative_to(b) for p in b.rglob("result.json"))
    assert runs_a == runs_b and len(runs_a) == 4
    for r in runs_a:
        ja, xa = _comparable(a / r)
        jb, xb = _comparable(b / r)
        assert ja == jb, r
        assert xa.keys() == xb.keys()
        for k in xa:
            np.testing.assert_array_equal(xa[k], xb[k], err_msg=f"{r} {k}")


def test_executor_yields_every_outcome_including_errors(dask_executor: DaskExecutor) -> None:
    def work(x: int) -> int:
        if x == 3:
            raise ValueError("three")
        return x * x

    got = dict(dask_executor.run(work, list(range(6))))
    assert {k: v for k, v in got.items() if k != 3} == {0: 0, 1: 1, 2: 4, 4: 16, 5: 25}
    assert isinstance(got[3], ValueError) and str(got[3]) == "three"
    assert list(dask_executor.run(work, [])) == []


def test_tasks_see_this_processes_cache_folder(dask_executor: DaskExecutor, tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    from lcdbench.storage import cache_dir

    monkeypatch.setenv("LCDBENCH_CACHE", str(tmp_path / "shared-cache"))

    def where(_: int) -> tuple[str, str]:
        return str(cache_dir()), os.environ.get("LCDBENCH_PROGRESS", "")

    assert {o for _, o in dask_executor.run(where, [0, 1, 2, 3])} == {(str(tmp_path / "shared-cache"), "0")}


def test_task_on_a_killed_worker_runs_again(dask_executor: DaskExecutor, tmp_path: Path) -> None:
    marker = str(tmp_path / "killed")

    def work(x: int) -> tuple[int, int]:
        if x == 2 and not os.path.exists(marker):
            open(marker, "w").close()
            os._exit(1)  # the worker process dies in the middle of the task
        return x, os.getpid()

    got = dict(dask_executor.run(work, list(range(4))))
    assert os.path.exists(marker)
    assert sorted(got) == [0, 1, 2, 3] and all(v[0] == k for k, v in got.items())


def test_grid_on_dask_matches_local_executor(dask_cluster, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from click.testing import CliRunner

    runner = CliRunner()
    local = runner.invoke(cli, ["bench", *GRID_ARGS, "--out", str(tmp_path / "local")])
    assert local.exit_code == 0, local.output
    monkeypatch.setenv("LCDBENCH_PROGRESS", "1")  # the grid's bar, in this process only
    monkeypatch.setenv("LCDBENCH_CACHE", str(tmp_path / "dask-cache"))  # workers compute the maps themselves
    monkeypatch.chdir(tmp_path)  # a relative --out: with dask it is made absolute for the workers
    res = runner.invoke(cli, ["bench", *GRID_ARGS, "--executor", "dask", "-j", "2", "--out", "dask"])
    assert res.exit_code == 0, res.output
    assert "dask dashboard: http://" in res.output
    assert "4 cells: 0 finished before, 4 run now, 0 failed" in res.output
    assert "5/5" in res.output  # one map pass + four cells, on one progress bar
    assert any((tmp_path / "dask-cache").iterdir())
    _assert_same_runs(tmp_path / "local", tmp_path / "dask")

    # Resume on a running cluster: only the cell whose result is gone runs.
    redo = next((tmp_path / "dask").rglob("result.json"))
    redo.unlink()
    res = runner.invoke(cli, ["bench", *GRID_ARGS, "--scheduler", dask_cluster.scheduler_address, "--out", "dask"])
    assert res.exit_code == 0, res.output
    assert "4 cells: 3 finished before, 1 run now, 0 failed" in res.output
    assert json.loads(redo.read_text())["metrics"]
    _assert_same_runs(tmp_path / "local", tmp_path / "dask")


def test_grid_completes_when_a_worker_dies_in_a_cell(dask_executor: DaskExecutor, tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    ref = tmp_path / "ref"
    outcome = bench.run_grid(_cells(ref), dask_executor)
    assert len(outcome.ran) == 4 and not outcome.failed

    cells = _cells(tmp_path / "faulty")
    target, marker = cells[1].out_dir, str(tmp_path / "killed")

    def run_cell_dying_once(cell: bench.Cell) -> str:
        import os

        from lcdbench import bench as worker_bench
        from lcdbench.locks import claim

        if cell.out_dir == target and not os.path.exists(marker):
            open(marker, "w").close()
            with claim(cell.out_dir, lambda: False):
                os._exit(1)  # dies holding the cell's claim: the retry must take it over
        return worker_bench.run_cell(cell)

    monkeypatch.setattr(bench, "run_cell", run_cell_dying_once)
    outcome = bench.run_grid(cells, dask_executor)
    assert os.path.exists(marker)
    assert sorted(outcome.ran) == sorted(c.label for c in cells) and not outcome.failed
    assert not (Path(target) / LOCK_NAME).exists()
    _assert_same_runs(ref, tmp_path / "faulty")


def test_two_workers_racing_for_one_cell_compute_it_once(dask_executor: DaskExecutor, tmp_path: Path) -> None:
    cell = _cells(tmp_path / "out")[0]
    counter = str(tmp_path / "computed")

    def counted_run_cell(c: bench.Cell) -> str:
        import os

        from lcdbench import bench as worker_bench

        real_run = worker_bench.run

        def counting_run(config, out_dir, command=None):
            with open(counter, "a") as f:
                f.write(f"{os.getpid()}\n")
            return real_run(config, out_dir, command=command)

        worker_bench.run = counting_run
        try:
            return worker_bench.run_cell(c)
        finally:
            worker_bench.run = real_run

    outcomes = list(dask_executor.run(counted_run_cell, [cell, cell]))  # the same cell on both workers at once
    assert [o for _, o in outcomes] == [cell.out_dir, cell.out_dir]
    assert len(Path(counter).read_text().split()) == 1
    assert bench.is_finished(cell)


def test_unreachable_scheduler_is_a_one_line_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from click.testing import CliRunner

    monkeypatch.setattr(executors_dask, "CONNECT_TIMEOUT_S", 1.0)
    t0 = time.monotonic()
    res = CliRunner().invoke(cli, ["bench", *GRID_ARGS, "--scheduler", "tcp://127.0.0.1:1",
                                   "--out", str(tmp_path / "out")])
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lcdbench: error: cannot reach the dask scheduler at tcp://127.0.0.1:1")
    assert time.monotonic() - t0 < 15
    assert not (tmp_path / "out").exists()


def test_silent_scheduler_times_out_with_a_one_line_error() -> None:
    import socket

    with socket.socket() as srv:  # accepts connections but never speaks dask
        srv.bind(("127.0.0.1", 0))
        srv.listen()
        address = f"tcp://127.0.0.1:{srv.getsockname()[1]}"
        t0 = time.monotonic()
        with pytest.raises(LcdError, match=f"cannot reach the dask scheduler at {address}: ") as e:
            DaskExecutor(address, connect_timeout_s=1)
    assert "\n" not in str(e.value)
    assert time.monotonic() - t0 < 10


def test_scheduler_with_local_executor_is_an_error() -> None:
    from click.testing import CliRunner

    res = CliRunner().invoke(cli, ["bench", *GRID_ARGS, "--executor", "local", "--scheduler", "tcp://127.0.0.1:1"])
    assert res.exit_code == 2
    assert "--scheduler needs --executor dask" in res.output


def test_bad_scheduler_address_is_an_lcd_error() -> None:
    with pytest.raises(LcdError, match="cannot reach the dask scheduler at nonsense://x"):
        DaskExecutor("nonsense://x", connect_timeout_s=1)


def test_missing_dask_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(ConfigError, match=r'pip install "lcdbench\[dask\]"'):
        DaskExecutor()
