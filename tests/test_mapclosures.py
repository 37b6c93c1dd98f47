"""MapClosures through its own package: the plugin finds the closures the package finds on the same maps."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("map_closures")

from lcdbench.datasets.sim import SimDataset  # noqa: E402
from lcdbench.descriptors.mapclosures import SKIPPED_IDS, MapClosures  # noqa: E402
from lcdbench.errors import ConfigError, LcdError  # noqa: E402
from lcdbench.frames import HeadSequence, pose_xy_yaw  # noqa: E402
from lcdbench.mapping.build import extract_maps  # noqa: E402

N = 8


@pytest.fixture(scope="module")
def maps():
    seq = HeadSequence(SimDataset().open("00"), N)
    return extract_maps(seq, {"ref": pose_xy_yaw(seq.poses)}, MapClosures.map_spec, ("points",))["ref"]


def _direct(maps, ids):
    """map_closures.MapClosures called directly: each map in turn, its closures and best closure."""
    from map_closures.map_closures import MapClosures as Package

    a, b = Package(), Package()
    out = []
    for i, k in enumerate(ids):
        cloud = np.asarray(maps.frame_points(i), np.float64)
        found = [(c.source_id, c.number_of_inliers) for c in a.get_closures(k, cloud)]
        best = b.get_best_closure(k, cloud)
        out.append((found, best.source_id, best.number_of_inliers))
    return out


def test_in_frame_order_the_plugin_finds_the_package_own_best_closures(maps) -> None:
    d = MapClosures()
    allowed = np.arange(N)[None, :] < np.arange(N)[:, None] - SKIPPED_IDS  # the package's own candidates
    m = d.match_maps(maps, None, allowed)
    direct = _direct(maps, range(N))
    assert sum(len(f) for f, _, _ in direct) > N  # the maps close on each other
    for i, (found, src, inliers) in enumerate(direct):
        assert m.score[i] == inliers  # the package's best closure, its inliers the score
        if inliers:
            assert (m.pred_ref[i], inliers) in found
            assert src in [r for r, k in found if k == inliers]
        else:
            assert src == -1 and (m.pred_ref[i] == (0 if allowed[i].any() else -1))
    # a stricter protocol keeps only what it allows
    strict = np.arange(N)[None, :] < np.arange(N)[:, None] - 5
    s = d.match_maps(maps, None, strict)
    assert all(strict[i, s.pred_ref[i]] for i in range(N) if s.pred_ref[i] >= 0)
    assert (s.pred_ref[:6] == -1).all()
    for i in range(6, N):
        want = max([k for r, k in direct[i][0] if r < i - 5], default=0)
        assert s.score[i] == want


def test_viewpoint_queries_match_only_references(maps) -> None:
    d = MapClosures()
    m = d.match_maps(maps, maps, None)  # queries = references: each finds its own map
    assert (m.pred_ref >= 0).all() and (m.pred_ref < N).all()
    assert (m.pred_ref == np.arange(N)).mean() >= 0.8
    assert (m.score[m.pred_ref == np.arange(N)] > MapClosures.default_conf["inliers_threshold"]).all()
    only_even = np.zeros((N, N), bool)
    only_even[:, ::2] = True
    e = d.match_maps(maps, maps, only_even)
    assert (e.pred_ref % 2 == 0).all()


def test_conf_is_checked_and_a_bad_match_is_refused(maps) -> None:
    with pytest.raises(ConfigError, match="hamming_distance_threshold"):
        MapClosures({"hamming_distance_threshold": -1})
    with pytest.raises(ConfigError, match="own matcher"):
        MapClosures().describe(maps)

    class Cheat(MapClosures):
        def _match_maps(self, query, ref, allowed):
            return np.zeros(len(query), np.int64), np.ones(len(query))

    with pytest.raises(LcdError, match="does not allow"):
        Cheat().match_maps(maps, None, np.zeros((N, N), bool))


def test_a_run_records_the_system_its_configuration_and_the_package_version(tmp_path) -> None:
    from importlib.metadata import version

    from lcdbench.pipeline import RunConfig, run
    from lcdbench.protocol import load_protocol

    # T0_R0: the queries' maps are the references' own, so the package finds each query's own frame
    res = run(RunConfig(descriptor="mapclosures", protocol=load_protocol("T0_R0"), sequences=("00",), frames=N,
                        matcher="seqslam", descriptor_conf={"inliers_threshold": 6}), tmp_path / "r")
    info = json.loads((tmp_path / "r" / "result.json").read_text())
    assert info["matched_by"] == {"descriptor": "mapclosures", "replaces_matcher": "seqslam"}
    assert info["versions"]["map-closures"] == version("map-closures")
    assert info["descriptor_conf"]["inliers_threshold"] == 6
    assert info["descriptor_conf"]["density_map_resolution"] == 0.5
    assert res.arrays["pred_ref"].shape == (N,) and (res.arrays["score"] >= 0).all()
    assert res.metrics["n_queries"] == N
    # matched against the reference maps, not in frame order
    assert (res.arrays["pred_ref"] == np.arange(N)).mean() >= 0.8
