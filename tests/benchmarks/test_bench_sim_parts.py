"""The parts of a simulated scan that sim-11 added (ms per frame of sim 00): the moving boxes
(analytic cast), the static surfaces with porous passes and relief, and the relief alone."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from lcdbench.datasets.sim import SimDataset, SimSequence


@pytest.fixture(scope="module")
def seq() -> SimSequence:
    s = SimDataset().open("00")
    s.lidar  # build the world and the scene
    return s


def test_sim_moving_boxes(benchmark, seq: SimSequence) -> None:
    """Boxes of the frame's moving objects and their analytic cast against the static hits."""
    from lcdbench.sim.boxcast import cast_boxes

    lidar = seq.lidar
    frames = list(range(0, len(seq), 7))
    static = {f: lidar.cast(seq.poses[f]) for f in frames[:40]}
    it = itertools.cycle(static)

    def step():
        f = next(it)
        out = static[f]
        return cast_boxes(seq.boxes(f), seq.poses[f], out["rays"][:, 3:], lidar._el, lidar.sensor.n_azimuth,
                          t_limit=out["t_hit"])

    t, _, _ = benchmark(step)
    assert np.isfinite(t).any()


def test_sim_static_surfaces(benchmark, seq: SimSequence) -> None:
    """The static cast with the porous passes and the relief (no moving boxes)."""
    frames = itertools.cycle(range(0, len(seq), 7))
    out = benchmark(lambda: seq.lidar._surfaces(seq.poses[(f := next(frames))], np.random.default_rng(f), None))
    assert np.isfinite(out[0]).mean() > 0.9


def test_sim_relief(benchmark, seq: SimSequence) -> None:
    """The relief's shift of the ground returns along their rays."""
    lidar = seq.lidar
    pose = seq.poses[100]
    out = lidar.cast(pose)
    ground = out["geometry_ids"] == lidar.ground_id
    o = pose[:3, 3].astype(np.float32)
    benchmark(lambda: lidar._relief(out["t_hit"].copy(), ground, o, out["rays"][:, 3:]))
    assert ground.mean() > 0.2
