"""The bench grid resumes: only unfinished cells run again, half-written cells are not finished."""

from __future__ import annotations

from pathlib import Path

import pytest

import lcdbench.bench as bench
from lcdbench.executors import InlineExecutor
from lcdbench.protocol import expand_protocols

FRAMES = 30


def _cells(out: Path) -> list[bench.Cell]:
    return bench.grid(["sad"], expand_protocols("T1_R0.1,T1_R1"), seeds=2, out=out, sequences=("00",),
                      frames=FRAMES, matcher="nearest")


def test_grid_shape(tmp_path: Path) -> None:
    cells = _cells(tmp_path)
    assert len(cells) == 4
    assert len({c.out_dir for c in cells}) == 4
    assert {c.protocol.seed for c in cells} == {0, 1}
    # a protocol without noise has nothing for a seed to change: one cell; matchers multiply
    two = bench.grid(["sad"], expand_protocols("T0_R0"), seeds=3, out=tmp_path, matcher=["seqslam", "nearest"])
    assert [(c.protocol.seed, c.matcher) for c in two] == [(0, "seqslam"), (0, "nearest")]


def test_stale_cells_rerun_with_the_reason(tmp_path: Path) -> None:
    """`bench -n 30` then `bench -n 40` must not keep the 30-frame result (issue 15)."""
    cells = bench.grid(["sad"], expand_protocols("T1_R1"), 1, tmp_path, sequences=("00",), frames=FRAMES, matcher="nearest")
    bench.run_grid(cells, InlineExecutor())
    longer = bench.grid(["sad"], expand_protocols("T1_R1"), 1, tmp_path, sequences=("00",), frames=FRAMES + 10,
                        matcher="nearest")
    # --frames is part of the folder name (like `run`); the same folder with other frames is stale
    stale = [bench.Cell(**{**c.__dict__, "out_dir": cells[0].out_dir}) for c in longer]
    why = bench.staleness(stale[0])
    assert why is not None and "config.frames" in why
    from lcdbench.result import Result

    # by default the stale cell reruns into a folder of its own; the old result is kept
    outcome = bench.run_grid(stale, InlineExecutor())
    assert list(outcome.stale) == [stale[0].label] and "kept" in outcome.stale[stale[0].label]
    own = bench.own_folder(stale[0])
    assert outcome.ran == [own.label]
    assert Result.load(cells[0].out_dir, arrays=False).info["n_frames"] == {"00": FRAMES}
    assert Result.load(own.out_dir, arrays=False).info["n_frames"] == {"00": FRAMES + 10}
    again = bench.run_grid(stale, InlineExecutor())  # and is found there next time
    assert again.ran == [] and again.finished_before == [own.label]
    # with replace_stale it is rerun in place
    outcome = bench.run_grid(stale, InlineExecutor(), replace_stale=True)
    assert "replaced" in outcome.stale[stale[0].label]
    assert Result.load(cells[0].out_dir, arrays=False).info["n_frames"] == {"00": FRAMES + 10}
    assert bench.is_finished(stale[0])


def test_resume_after_interruption(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cells = _cells(tmp_path)
    real_run = bench.run
    calls: list[str] = []
    interrupt = [True]

    def flaky(config, out_dir, command=None):
        calls.append(str(out_dir))
        if len(calls) == 3 and interrupt.pop():
            raise KeyboardInterrupt  # the user pressed Ctrl-C in the third cell
        return real_run(config, out_dir, command=command)

    monkeypatch.setattr(bench, "run", flaky)
    with pytest.raises(KeyboardInterrupt):
        bench.run_grid(cells, InlineExecutor())
    finished = [c for c in cells if bench.is_finished(c)]
    assert len(finished) == 2

    # A half-written cell (truncated result.json) is not taken as finished.
    broken = finished[1]
    (Path(broken.out_dir) / "result.json").write_text('{"schema_version": 1, "metr')
    assert not bench.is_finished(broken)

    calls.clear()
    interrupt.append(False)
    outcome = bench.run_grid(cells, InlineExecutor())
    assert sorted(outcome.finished_before) == [finished[0].label]
    assert len(outcome.ran) == 3 and not outcome.failed
    assert sorted(calls) == sorted(c.out_dir for c in cells if c is not finished[0])
    assert all(bench.is_finished(c) for c in cells)

    calls.clear()
    outcome = bench.run_grid(cells, InlineExecutor())
    assert calls == [] and len(outcome.finished_before) == 4


def test_failed_cell_is_reported_not_fatal(tmp_path: Path) -> None:
    cells = bench.grid(["sad"], expand_protocols("T0_R0"), 1, tmp_path, sequences=("77",), frames=FRAMES)
    outcome = bench.run_grid(cells, InlineExecutor(), precompute_maps=False)
    assert list(outcome.failed) == [cells[0].label]
    assert "no sequence '77'" in outcome.failed[cells[0].label]
    import json

    listed = json.loads((tmp_path / "bench_failures.json").read_text())["failed"]
    assert listed == [{"cell": cells[0].label, "error": outcome.failed[cells[0].label]}]


def test_a_descriptor_that_is_its_own_matcher_gets_one_cell(tmp_path: Path) -> None:
    from lcdbench import registry

    if "mapclosures" not in registry.names("descriptor"):
        pytest.skip("mapclosures is not registered")
    cells = bench.grid(["mapclosures", "sad"], expand_protocols("T1_R1"), 1, tmp_path, matcher=["seqslam", "nearest"])
    assert [(c.descriptor, c.matcher) for c in cells] == [("mapclosures", "seqslam"), ("sad", "seqslam"),
                                                          ("sad", "nearest")]
