"""Smoke tests of commands not exercised elsewhere through the CLI: show maps, bench (local)."""

from __future__ import annotations

import json
from pathlib import Path

from click.testing import CliRunner

from lcdbench.cli import cli


def test_show_maps(tmp_path: Path) -> None:
    out = tmp_path / "maps.png"
    res = CliRunner().invoke(cli, ["show", "maps", "--dataset", "sim:frames=30", "--sequence", "00",
                                   "--frames", "0,15,29", "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert out.stat().st_size > 10_000 and out.read_bytes()[:4] == b"\x89PNG"


def test_show_maps_bad_frames(tmp_path: Path) -> None:
    res = CliRunner().invoke(cli, ["show", "maps", "--dataset", "sim:frames=30", "--frames", "0,99",
                                   "-o", str(tmp_path / "m.png")])
    assert res.exit_code == 2 and "out of range" in res.output


def test_bench_local_and_resume(tmp_path: Path) -> None:
    args = ["bench", "--descriptors", "sad", "--protocols", "T0_R0,T1_R0.1", "--seeds", "1", "-s", "00",
            "-n", "30", "-m", "nearest", "-o", str(tmp_path)]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0, res.output
    assert "2 cells: 0 finished before, 2 run now, 0 failed" in res.output
    runs = sorted((tmp_path / "sim").iterdir())
    # named as `lcdbench run -s 00 -n 30` names them (the digest encodes the sequences and frames)
    assert [r.name.rsplit("__", 1)[0] for r in runs] == ["sad__T0_R0__nearest__seed0", "sad__T1_R0.1__nearest__seed0"]
    assert len({r.name.rsplit("__", 1)[1] for r in runs}) == 1
    assert json.loads((runs[0] / "result.json").read_text())["metrics"]["recall_at_100p"]["paper"] == 1.0
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0 and "2 finished before, 0 run now" in res.output


def test_run_on_kitti_layout_and_truncated_scan(tmp_path: Path) -> None:
    runner = CliRunner()
    res = runner.invoke(cli, ["simulate", "--sequence", "09", "--frames", "12", "--out", str(tmp_path / "k")])
    assert res.exit_code == 0, res.output
    args = ["run", "-d", "sad", "-p", "T0_R0", "--dataset", f"kitti:{tmp_path / 'k'}", "-s", "09", "-m", "nearest"]
    res = runner.invoke(cli, [*args, "-o", str(tmp_path / "ok")])
    assert res.exit_code == 0, res.output
    bad = tmp_path / "k" / "sequences" / "09" / "velodyne" / "000007.bin"
    bad.write_bytes(bad.read_bytes()[:-5])
    res = runner.invoke(cli, [*args, "-o", str(tmp_path / "bad")])
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "000007.bin" in lines[0] and "16" in lines[0], res.output
    assert (tmp_path / "ok" / "result.json").exists() and not (tmp_path / "bad" / "result.json").exists()


def test_study_matchers_on_chosen_sequences(tmp_path: Path) -> None:
    """--sequence picks the sequences (e.g. training ones, to choose settings off the test set);
    an unknown one is a one-line error; the tables say SIMULATED only for simulated data."""
    from lcdbench.study import study_markdown

    out = tmp_path / "study"
    args = ["study-matchers", "--descriptors", "sad", "--protocols", "T1_R0.1", "-s", "02", "-n", "30", "-o", str(out)]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0, res.output
    data = json.loads((out / "study.json").read_text())
    assert data["sequences"] == ["02"] and data["simulated"] is True
    assert all(row["sequences"] == ["02"] for row in data["rows"])
    assert "(sequences 02; SIMULATED)" in (out / "study.md").read_text()
    assert "SIMULATED" not in study_markdown(data["rows"], simulated=False)
    bad = CliRunner().invoke(cli, ["study-matchers", "--descriptors", "sad", "-s", "99", "-n", "30", "-o", str(tmp_path / "x")])
    assert bad.exit_code == 2 and "99" in bad.output and len(bad.output.strip().splitlines()) == 1


def test_study_matchers_equals_the_runs_it_stands_for(tmp_path: Path) -> None:
    """The study's nearest and openseqslam rows are exactly what `run` gives with those matchers."""
    from lcdbench.study import default_variants

    out = tmp_path / "study"
    args = ["study-matchers", "--descriptors", "sad", "--protocols", "T1_R0.1", "-n", "40", "-o", str(out)]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0, res.output
    rows = json.loads((out / "study.json").read_text())["rows"]
    assert len(rows) == len(default_variants()) and (out / "study.png").stat().st_size > 1000
    for matcher in ("nearest", "openseqslam"):
        run_out = tmp_path / matcher
        r = CliRunner().invoke(cli, ["run", "-d", "sad", "-p", "T1_R0.1", "-n", "40", "-m", matcher, "-o", str(run_out)])
        assert r.exit_code == 0, r.output
        want = json.loads((run_out / "result.json").read_text())["metrics"]
        got = next(row for row in rows if row["matcher"] == matcher and not row["conf"])["metrics"]
        assert got["recall_at_100p"] == want["recall_at_100p"] and got["n_correct"] == want["n_correct"]
