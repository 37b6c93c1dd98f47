"""What the Matcher base class checks for every matcher."""

from __future__ import annotations

import numpy as np
import pytest

from lcdbench import registry
from lcdbench.errors import LcdError


@pytest.mark.parametrize("name", ["seqslam", "nearest"])
def test_nan_distance_is_an_error(name: str) -> None:
    d = np.random.default_rng(0).random((20, 20))
    d[3, 4] = np.nan
    with pytest.raises(LcdError, match="NaN"):
        registry.create("matcher", name).match(d)


@pytest.mark.parametrize("name", ["seqslam", "nearest"])
def test_no_references_gives_no_match(name: str) -> None:
    m = registry.create("matcher", name).match(np.zeros((5, 0)))
    assert (m.pred_ref == -1).all() and np.isneginf(m.score).all()


def test_mask_shape_checked() -> None:
    with pytest.raises(LcdError, match="mask shape"):
        registry.create("matcher", "nearest").match(np.zeros((4, 4)), np.ones((4, 3), bool))
