"""Nearest-neighbour matcher: matches, both scores, candidate masks, configuration."""

from __future__ import annotations

import numpy as np
import pytest

from lcdbench import registry
from lcdbench.errors import ConfigError, LcdError
from lcdbench.matchers.nearest import Nearest


def test_nearest_and_distance_score() -> None:
    D = np.array([[0.5, 0.1, 0.3], [0.2, 0.2, 0.9]], np.float32)
    m = Nearest().match(D)
    np.testing.assert_array_equal(m.pred_ref, [1, 0])  # a tie goes to the lowest index
    np.testing.assert_allclose(m.score, [-0.1, -0.2], rtol=1e-6)


def test_ratio_score_excludes_the_window() -> None:
    D = np.array([[0.1, 0.15, 0.8, 0.4], [0.5, 0.5, 0.5, 0.5], [0.0, 1.0, 1.0, 1.0]], np.float32)
    m = Nearest({"score": "ratio", "rwindow": 2}).match(D)
    np.testing.assert_array_equal(m.pred_ref, [0, 0, 0])
    # Row 0: 0.15 is inside the +-1 window; the second best outside is 0.4.
    np.testing.assert_allclose(m.score, [1 - 0.1 / 0.4, 0.0, 1.0], rtol=1e-6)
    m = Nearest({"score": "ratio", "rwindow": 0}).match(D[:1])
    np.testing.assert_allclose(m.score, [1 - 0.1 / 0.15], rtol=1e-6)


def test_mask() -> None:
    D = np.array([[0.1, 0.5, 0.3], [0.1, 0.5, 0.3], [0.1, 0.2, 0.3]], np.float32)
    allowed = np.array([[False, True, True], [False, False, False], [False, False, True]])
    for conf in ({}, {"score": "ratio"}):
        m = Nearest(conf).match(D, allowed)
        np.testing.assert_array_equal(m.pred_ref, [2, -1, 2])
        assert m.score[1] == -np.inf
    # A single candidate: no second best, ratio score 0.
    assert Nearest({"score": "ratio"}).match(D, allowed).score[2] == 0.0


def test_recovers_identity_and_rejects_bad_input() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 8))
    D = ((x[:, None] - x[None]) ** 2).sum(-1)
    m = Nearest().match(D)
    np.testing.assert_array_equal(m.pred_ref, np.arange(50))
    assert np.all(m.score == 0.0)
    with pytest.raises(LcdError, match="NaN"):
        Nearest().match(np.array([[np.nan]]))
    with pytest.raises(LcdError, match="non-negative"):
        Nearest({"score": "ratio"}).match(np.array([[-1.0, 0.0]]))
    with pytest.raises(ConfigError, match="score"):
        Nearest({"score": "cosine"})
    with pytest.raises(ConfigError, match="rwindow"):
        Nearest({"rwindow": -2})
    assert Nearest().match(np.zeros((0, 3))).pred_ref.shape == (0,)
    assert np.all(Nearest().match(np.zeros((2, 0))).pred_ref == -1)


def test_registered() -> None:
    assert isinstance(registry.create("matcher", "nearest"), Nearest)
