"""A researcher's loop: an edited plugin is rerun, stale results are found, runs that cannot
measure are refused, a finished run is not overwritten, warm runs read their features back."""

from __future__ import annotations

import importlib
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import lcdbench
import lcdbench.bench as bench
from lcdbench import provenance
from lcdbench.cli import cli
from lcdbench.errors import ConfigError
from lcdbench.executors import InlineExecutor
from lcdbench.pipeline import run
from lcdbench.protocol import load_protocol
from lcdbench.result import Result
from lcdbench.runconfig import RunConfig, parse_frames, with_d_thresh

PLUGIN = Path(__file__).resolve().parent / "plugin_example"
NAME = "example-hist"


@pytest.fixture
def editable_plugin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A copy of the example plugin, registered as an installed distribution would be; returns
    its source file, which a test may edit (then `reload_plugin`)."""
    src = tmp_path / "plugin"
    shutil.copytree(PLUGIN / "lcdbench_example_hist", src / "lcdbench_example_hist")
    dist = tmp_path / "lcdbench_example_hist-0.1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: lcdbench-example-hist\nVersion: 0.1.0\n")
    (dist / "entry_points.txt").write_text(f"[lcdbench.descriptors]\n{NAME} = lcdbench_example_hist:TopViewHistogram\n")
    (dist / "top_level.txt").write_text("lcdbench_example_hist\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.syspath_prepend(str(src))
    reload_plugin()
    yield src / "lcdbench_example_hist" / "__init__.py"
    sys.modules.pop("lcdbench_example_hist", None)
    provenance._module_closure.cache_clear()


def reload_plugin() -> None:
    """What a new process sees after an edit of the plugin's source."""
    sys.modules.pop("lcdbench_example_hist", None)
    importlib.invalidate_caches()
    provenance._module_closure.cache_clear()
    provenance._distribution.cache_clear()


def test_plugin_code_digest_follows_its_own_folder(editable_plugin: Path) -> None:
    from lcdbench import registry

    code = provenance.plugin_code(registry.load("descriptor", NAME))
    assert code.endswith("@lcdbench-example-hist==0.1.0")
    helper = editable_plugin.parent / "helper.py"
    helper.write_text("SCALE = 1.0\n")  # a module of its folder that it does not import: not its code
    reload_plugin()
    assert provenance.plugin_code(registry.load("descriptor", NAME)) == code
    editable_plugin.write_text(editable_plugin.read_text() + "\nfrom .helper import SCALE  # noqa: E402,F401\n")
    reload_plugin()
    with_helper = provenance.plugin_code(registry.load("descriptor", NAME))
    assert with_helper != code
    helper.write_text("SCALE = 2.0\n")  # now it imports it: an edit there is an edit of the plugin
    reload_plugin()
    assert provenance.plugin_code(registry.load("descriptor", NAME)) != with_helper


def test_a_plugin_without_a_source_file_is_never_current() -> None:
    class Inline:  # defined in no importable module file
        __module__ = "not_a_module_anywhere"

    code = provenance.plugin_code(Inline)
    assert code.startswith("unhashable:not_a_module_anywhere:") and code.endswith(provenance._PROCESS)


def test_an_edited_plugin_is_rerun_by_bench(editable_plugin: Path, tmp_path: Path) -> None:
    """The issue's scenario: bench, edit `_describe` (same name, same parameters), bench again."""
    def cells() -> list[bench.Cell]:
        return bench.grid([NAME], [load_protocol("T1_R1")], 1, tmp_path / "out", sequences=("00",), frames=40,
                          matcher="nearest")

    first = bench.run_grid(cells(), InlineExecutor())
    assert len(first.ran) == 1
    before = Result.load(cells()[0].out_dir).arrays["score"]
    assert bench.run_grid(cells(), InlineExecutor()).ran == []  # unchanged code: finished
    text = editable_plugin.read_text()
    edited = text.replace("(counts.reshape(len(top), rings, bins) / np.maximum(per_ring, 1))",
                          "(np.sqrt(counts.reshape(len(top), rings, bins) / np.maximum(per_ring, 1)))")
    assert edited != text
    editable_plugin.write_text(edited)
    reload_plugin()
    second = bench.run_grid(cells(), InlineExecutor())
    assert len(second.ran) == 1 and "descriptor_code" in next(iter(second.stale.values()))
    rerun = Result.load(second.ran_folders[0]).arrays["score"]
    assert not np.array_equal(rerun, before)


def _finished_cell(tmp_path: Path) -> bench.Cell:
    cells = bench.grid(["sad"], [load_protocol("T1_R1")], 1, tmp_path, sequences=("00",), frames=30, matcher="nearest")
    bench.run_grid(cells, InlineExecutor())
    assert bench.staleness(cells[0]) is None
    return cells[0]


def test_staleness_on_weights_identity_version_and_missing_arrays(tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    import lcdbench.runconfig as runconfig
    from lcdbench import registry

    cell = _finished_cell(tmp_path)
    sad = registry.load("descriptor", "sad")
    with monkeypatch.context() as m:  # retrained weights change identity()
        m.setattr(sad, "identity", lambda self: "weights-sha-2")
        assert "descriptor" in bench.staleness(cell).split(": ")[1].split(", ")
    with monkeypatch.context() as m:  # another simulator version or recording
        m.setattr(runconfig, "sequence_identity", lambda dataset, seq: "sim-99:" + seq)
        assert "sequence_identities" in bench.staleness(cell)
    with monkeypatch.context() as m:
        m.setattr(lcdbench, "__version__", "9.9.9")
        assert "lcdbench_version" in bench.staleness(cell)
    with monkeypatch.context() as m:
        m.setattr(runconfig, "plugin_code", lambda cls, dist=None: "edited", raising=False)
        import lcdbench.provenance as prov

        m.setattr(prov, "plugin_code", lambda cls, dist=None: "edited")
        why = bench.staleness(cell)
        assert {"descriptor_code", "matcher_code", "dataset_code"} <= set(why.split(": ")[1].split(", "))
    assert bench.staleness(cell) is None
    result = json.loads((Path(cell.out_dir) / "result.json").read_text())
    (Path(cell.out_dir) / "result.json").write_text(json.dumps({**result, "schema_version": 1}))
    assert bench.staleness(cell) == "stale: schema_version 1 (now 2: metrics added since)"
    (Path(cell.out_dir) / "result.json").write_text(json.dumps(result))
    (Path(cell.out_dir) / "arrays.npz").unlink()
    assert bench.staleness(cell) == "missing"


def test_provenance_is_recorded_but_not_compared(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cell = _finished_cell(tmp_path)
    info = Result.load(cell.out_dir, arrays=False).info
    assert set(info["provenance"]) == {"lcdbench_code", "lcdbench_commit"}
    assert "lcdbench_code" not in info["fingerprint_fields"]
    monkeypatch.setattr(provenance, "lcdbench_code", lambda: "another-commit")
    assert bench.staleness(cell) is None


@pytest.mark.parametrize("args, message", [
    (["-p", "T1_R1", "-n", "4"], "4 frames: fewer than the"),  # SeqSLAM's window
    (["-p", "revisit", "-n", "4", "-m", "nearest"], "4 frames: fewer than the 50-frame revisit exclusion"),
    (["-p", "revisit", "-n", "50", "-m", "nearest"], "50 frames: fewer than the 50-frame revisit exclusion"),
    (["-p", "revisit", "-n", "51", "-m", "nearest"], "leaves no query with a true match"),  # 51: still no candidate
    (["-p", "revisit", "-n", "60", "-m", "nearest"], "leaves no query with a true match"),
])
def test_runs_that_cannot_measure_are_refused(tmp_path: Path, args: list[str], message: str) -> None:
    res = CliRunner().invoke(cli, ["run", "-d", "sad", "-s", "00", *args, "-o", str(tmp_path / "r")])
    assert res.exit_code == 2, res.output
    assert message in res.output and len(res.output.strip().splitlines()) == 1
    assert not (tmp_path / "r" / "result.json").exists()


def test_window_edge_is_accepted(tmp_path: Path) -> None:
    """Exactly the window's frames measure (the check is `<`, not `<=`): ds = 40 reads 41 frames."""
    res = run(RunConfig(descriptor="sad", protocol=load_protocol("T1_R1"), sequences=("00",), frames=41,
                        matcher_conf={"ds": 40}), tmp_path / "r")
    assert res.info["matcher_resolved"]["00"]["ds"] == 40
    with pytest.raises(ConfigError, match="40 frames: fewer than the 41-frame window"):
        run(RunConfig(descriptor="sad", protocol=load_protocol("T1_R1"), sequences=("00",), frames=40,
                      matcher_conf={"ds": 40}), tmp_path / "s")


def test_a_finished_run_is_not_overwritten(tmp_path: Path) -> None:
    args = ["run", "-d", "sad", "-p", "T1_R1", "-s", "00", "-n", "30", "-m", "nearest", "-o", str(tmp_path)]
    assert CliRunner().invoke(cli, args).exit_code == 0
    before = (tmp_path / "result.json").read_text()
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 2 and "--overwrite" in res.output and (tmp_path / "result.json").read_text() == before
    res = CliRunner().invoke(cli, [*args, "--overwrite"])
    assert res.exit_code == 0 and (tmp_path / "result.json").read_text() != before


def test_feature_cache_serves_a_warm_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from lcdbench import feature_cache

    monkeypatch.setenv("LCDBENCH_FEATURE_CACHE", "1")
    monkeypatch.setenv("LCDBENCH_CACHE", str(tmp_path / "cache"))
    cfg = RunConfig(descriptor="sad", protocol=load_protocol("T5_R1"), sequences=("00",), frames=30, matcher="nearest")
    cold = run(cfg, tmp_path / "a")
    assert cold.timings["features_from_cache"] is False and cold.timings["descriptor_ms_per_frame"] > 0
    entries = sorted(feature_cache.features_dir().glob("*.npz"))
    assert len(entries) == 2  # the reference and the query set
    warm = run(cfg, tmp_path / "b")
    assert warm.timings["features_from_cache"] is True and warm.timings["descriptor_ms_per_frame"] is None
    assert "describe" in warm.timings["stages_cached"]
    for k in cold.arrays:
        np.testing.assert_array_equal(cold.arrays[k], warm.arrays[k])
    # a broken entry is recomputed, never trusted
    entries[0].write_bytes(b"not an npz")
    again = run(cfg, tmp_path / "c")
    assert again.timings["features_from_cache"] is False
    np.testing.assert_array_equal(again.arrays["score"], cold.arrays["score"])
    # another descriptor code is another entry
    monkeypatch.setattr(provenance, "plugin_code", lambda cls, dist=None: "edited")
    assert run(cfg, tmp_path / "d").timings["features_from_cache"] is False
    # and the cache can be turned off
    monkeypatch.setenv("LCDBENCH_FEATURE_CACHE", "0")
    assert run(cfg, tmp_path / "e").timings["features_from_cache"] is False


def test_feature_cache_shares_the_reference_set_across_protocols(tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """A grid describes each reference set once per descriptor: the second protocol's cell reads it."""
    from lcdbench import feature_cache

    monkeypatch.setenv("LCDBENCH_FEATURE_CACHE", "1")
    monkeypatch.setenv("LCDBENCH_CACHE", str(tmp_path / "cache"))
    cells = bench.grid(["sad"], [load_protocol("T1_R1"), load_protocol("T5_R1")], 1, tmp_path / "out",
                       sequences=("00",), frames=30, matcher="nearest")
    bench.run_grid(cells, InlineExecutor())
    assert len(list(feature_cache.features_dir().glob("*.npz"))) == 3  # one ref, two query sets


def test_timings_keep_warm_ups_apart(tmp_path: Path) -> None:
    res = run(RunConfig(descriptor="sad", protocol=load_protocol("T1_R1"), sequences=("00",), frames=30,
                        matcher="nearest"), tmp_path / "r")
    t = res.timings
    assert {"describe", "distance"} <= set(t["compile_ms"]) and t["threads"] >= 1 and t["describe_batch"] == 512
    assert t["n_frames"] == 30


def test_timings_give_the_memory_of_a_frames_feature_row(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """feature_bytes_per_frame is the width of the rows the feature cache stores, times 4 (float32)."""
    import numpy as np

    from lcdbench import feature_cache

    monkeypatch.setenv("LCDBENCH_FEATURE_CACHE", "1")
    monkeypatch.setenv("LCDBENCH_CACHE", str(tmp_path / "cache"))
    res = run(RunConfig(descriptor="sad", protocol=load_protocol("T1_R1"), sequences=("00",), frames=30,
                        matcher="nearest"), tmp_path / "r")
    widths = set()
    for f in feature_cache.features_dir().glob("*.npz"):
        with np.load(f, allow_pickle=False) as z:
            widths.add(z["features"].shape[1] * z["features"].itemsize)
    assert len(widths) == 1 and res.timings["feature_bytes_per_frame"] == widths.pop()


def test_frames_slice_and_d_thresh(tmp_path: Path) -> None:
    assert parse_frames("0:40") == 40 and parse_frames(40) == 40 and parse_frames("10:50:2") == "10:50:2"
    assert parse_frames("5:") == "5::1" and parse_frames("0:40:2") == "0:40:2"  # a step is not a head
    for bad in ("1", "10:5", "a:b", "0:10:0", "3:4"):
        with pytest.raises(ConfigError):
            parse_frames(bad)
    res = CliRunner().invoke(cli, ["run", "-d", "sad", "-p", "T1_R1", "-s", "00", "-n", "10:70:2", "-m", "nearest",
                                   "--d-thresh", "3", "-o", str(tmp_path / "r")])
    assert res.exit_code == 0, res.output
    data = json.loads((tmp_path / "r" / "result.json").read_text())
    assert data["n_frames"] == {"00": 30} and data["config"]["frames"] == "10:70:2"
    assert data["protocol"] == "T1_R1@d3" and data["d_thresh_m"] == 3.0
    assert data["fingerprint_fields"]["config"]["protocol"]["d_thresh_m"] == 3.0
    row = next(line for line in res.output.splitlines() if "T1_R1@d3" in line)
    assert [c.strip() for c in row.strip("|").split("|")][5:7] == ["30", "3"]  # queries, d_thresh
    p = load_protocol("T1_R1")
    assert with_d_thresh(p, None) is p and with_d_thresh(p, 5.0) is p
    with pytest.raises(ConfigError):
        with_d_thresh(p, 0.0)


def test_bench_ends_with_every_cells_numbers(tmp_path: Path) -> None:
    args = ["bench", "--descriptors", "sad", "--protocols", "T1_R1,T5_R1", "-s", "00", "-n", "30", "-m", "nearest",
            "-o", str(tmp_path)]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0, res.output
    rows = [line for line in res.output.splitlines() if line.startswith("| sad__")]
    assert len(rows) == 2
    for row in rows:
        label, status, ap, strict, f1 = [c.strip() for c in row.strip("|").split("|")]
        (folder,) = (tmp_path / "sim").glob(label + "__*")  # the digest of -s / -n follows the label
        m = Result.load(folder, arrays=False).metrics
        assert status == "now" and ap == f"{m['average_precision']['paper']:.3f}"
        assert f1 == f"{m['max_f1']['paper']:.3f}"
        assert strict == f"{100 * m['recall_at_100p']['strict']:.1f}%"
    again = CliRunner().invoke(cli, args)
    assert again.output.count("| before ") == 2


def test_bench_warnings_name_their_cell(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    cells = bench.grid(["sad"], [load_protocol("T1_R1")], 1, tmp_path, sequences=("00",), frames=40,
                       matcher_conf={"ds": "20m"})
    with caplog.at_level("WARNING"):
        bench.run_grid(cells, InlineExecutor())
    warned = [r.getMessage() for r in caplog.records if "ROC AUC" in r.getMessage()]
    assert warned and all(w.startswith(cells[0].label + ": ") for w in warned)


def test_cache_info_and_clear(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("LCDBENCH_CACHE", str(tmp_path))
    for kind, size in (("maps", 3), ("features", 5), ("scans", 7)):
        (tmp_path / kind / "x").mkdir(parents=True)
        (tmp_path / kind / "x" / "e.npz").write_bytes(b"0" * size)
    res = CliRunner().invoke(cli, ["cache", "info"])
    assert res.exit_code == 0 and str(tmp_path) in res.output
    assert [line.split("|")[2].strip() for line in res.output.splitlines() if line.startswith("| features")] == ["1"]
    res = CliRunner().invoke(cli, ["cache", "clear", "features", "--yes"])
    assert res.exit_code == 0 and not (tmp_path / "features").exists()
    assert (tmp_path / "maps" / "x" / "e.npz").exists() and (tmp_path / "scans" / "x" / "e.npz").exists()
    assert CliRunner().invoke(cli, ["cache", "clear"], input="n\n").exit_code != 0  # asks first
    assert (tmp_path / "maps").exists()
    assert CliRunner().invoke(cli, ["cache", "clear", "all", "--yes"]).exit_code == 0
    assert not (tmp_path / "maps").exists() and not (tmp_path / "scans").exists()
