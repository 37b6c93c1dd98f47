"""The streaming matcher's query blocks on dask.distributed (loopback): the same matches as
on local threads, a worker killed in the middle of a block, `lcdbench score --executor dask`."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed")

from lcdbench.cli import cli  # noqa: E402
from lcdbench.executors_dask import DaskExecutor  # noqa: E402
from lcdbench.matcher import MatchGeometry  # noqa: E402
from lcdbench.matchers.nearest import Nearest  # noqa: E402
from lcdbench.matchers.seqslam import SeqSLAM  # noqa: E402
from lcdbench.matchers.streaming import FeatureRows, MatrixRows, stream_match  # noqa: E402
from lcdbench.score import ExternalFeatures  # noqa: E402

N = 500


def _problem(seed: int = 0) -> tuple[np.ndarray, MatchGeometry]:
    rng = np.random.default_rng(seed)
    feats = rng.standard_normal((N, 24)).astype(np.float32)
    xy = np.cumsum(rng.uniform(0.5, 1.5, (N, 2)), axis=0)
    return feats, MatchGeometry(xy, xy, 3.0)


def _same(a, b) -> None:
    np.testing.assert_array_equal(a.pred_ref, b.pred_ref)
    np.testing.assert_array_equal(a.score, b.score)


@pytest.mark.parametrize("exclusion", [None, 40])
@pytest.mark.parametrize("make", [lambda: SeqSLAM(), lambda: Nearest({"score": "ratio"})])
def test_dask_equals_local_threads(dask_executor: DaskExecutor, make, exclusion) -> None:
    feats, geometry = _problem()
    src = FeatureRows(ExternalFeatures(), feats, feats, exclusion)
    _same(stream_match(make(), src, geometry), stream_match(make(), src, geometry, executor=dask_executor))


def test_block_on_a_killed_worker_is_computed_again(dask_executor: DaskExecutor, tmp_path: Path) -> None:
    marker = str(tmp_path / "killed")
    rng = np.random.default_rng(1)
    dist = rng.gamma(2.0, 1.0, (N, N)).astype(np.float32)
    allowed = np.arange(N)[None, :] < np.arange(N)[:, None] - 10

    class DyingOnce(MatrixRows):
        """Rows of the matrix; the worker that first reads a row past N/2 dies."""

        def reader(self):
            read = super().reader()

            def dying(lo: int, hi: int, n: int):
                if hi > N // 2 and not os.path.exists(marker):
                    open(marker, "w").close()
                    os._exit(1)
                return read(lo, hi, n)

            return dying

    m = SeqSLAM({"ds": 8, "rwindow": 4, "score": "ratio"})
    got = stream_match(m, DyingOnce(dist, allowed), None, executor=dask_executor)
    assert os.path.exists(marker)
    _same(SeqSLAM({"ds": 8, "rwindow": 4, "score": "ratio"}).match(dist, allowed), got)


def test_score_on_dask_writes_the_local_result(dask_cluster, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from click.testing import CliRunner
    from synthetic_route import route

    from lcdbench.datasets.poses import write_tum

    feats, poses = route(400, dim=32, seed=2, segment=50)
    np.save(tmp_path / "f.npy", feats)
    write_tum(tmp_path / "p.txt", np.arange(400) / 10.0, poses)
    args = ["score", "-f", str(tmp_path / "f.npy"), "-P", str(tmp_path / "p.txt"), "--streaming", "on"]
    runner = CliRunner()
    outs = {}
    for name, extra in [("local", []), ("cluster", ["--scheduler", dask_cluster.scheduler_address]),
                        ("localcluster", ["--executor", "dask", "-j", "2"])]:
        res = runner.invoke(cli, [*args, *extra, "--out", str(tmp_path / name)])
        assert res.exit_code == 0, res.output
        d = json.loads((tmp_path / name / "result.json").read_text())
        with np.load(tmp_path / name / "arrays.npz", allow_pickle=False) as z:
            outs[name] = (d["metrics"], z["pred_ref"], z["score"], d["external"]["executor"])
    for name in ("cluster", "localcluster"):
        assert outs[name][0] == outs["local"][0]
        np.testing.assert_array_equal(outs[name][1], outs["local"][1])
        np.testing.assert_array_equal(outs[name][2], outs["local"][2])
        assert outs[name][3] == "dask"
    assert outs["local"][3] is None


def test_dask_with_streaming_off_is_an_error(tmp_path: Path) -> None:
    from click.testing import CliRunner

    res = CliRunner().invoke(cli, ["score", "-f", "x.npy", "-P", "p.txt", "--executor", "local",
                                   "--scheduler", "tcp://127.0.0.1:1"])
    assert res.exit_code == 2 and "--scheduler needs --executor dask" in res.output
