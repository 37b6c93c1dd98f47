"""The engine scores a revisit protocol under its own ground-truth rule: a 3D radius keeps a pass
4 m above an earlier one from counting as a loop, where the ground-plane rule counts it."""

from __future__ import annotations

import numpy as np

from lcdbench import registry
from lcdbench.matchers.nearest import Nearest
from lcdbench.pipeline import match_sequence, sequence_distances
from lcdbench.protocol import Protocol
from recordings import Frames
from worlds import street_cloud, translations

N = 24


def _out_and_back_over() -> Frames:
    """12 frames east along y = 0 at z = 0, then 12 frames back west 4 m higher (a bridge)."""
    x = np.r_[np.arange(12) * 2.0, np.arange(11, -1, -1) * 2.0]
    z = np.r_[np.zeros(12), np.full(12, 4.0)]
    poses = translations(np.c_[x, np.zeros(N), z])
    scans = [street_cloud(i % 12) for i in range(N)]
    return Frames("bridge", scans, poses, np.arange(N) * 0.1)


def _arrays(protocol: Protocol) -> dict[str, np.ndarray]:
    seq = _out_and_back_over()
    sad = registry.create("descriptor", "sad")
    sd = sequence_distances(seq, protocol, sad)
    arrays, _ = match_sequence(sd, protocol, Nearest())
    return arrays


def test_a_3d_rule_is_scored_by_the_engine(monkeypatch) -> None:
    monkeypatch.setenv("LCDBENCH_FEATURE_CACHE", "0")
    plane = _arrays(Protocol(name="p2", mode="revisit", exclusion_frames=2, d_thresh_m=3.0))
    space = _arrays(Protocol(name="p3", mode="revisit", exclusion_frames=2, d_thresh_m=3.0, distance_dims=3))
    # on the ground plane the way back revisits the way out; 4 m higher it does not within 3 m in 3D
    assert plane["has_true_match"][13:].all() and not space["has_true_match"].any()
    assert plane["correct"].any() and not space["correct"].any()
    # the candidates are the same (the same frame exclusion), so the matches are too
    np.testing.assert_array_equal(plane["pred_ref"], space["pred_ref"])
    np.testing.assert_array_equal(plane["has_candidate"], space["has_candidate"])
    assert not space["top_correct"].any() if "top_correct" in space else True
