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


def _builtin_matchers() -> list[str]:
    return [p.name for p in registry.list_plugins() if p.kind == "matcher" and p.target.startswith("lcdbench.")]


def test_builtin_matchers_are_found() -> None:
    assert {"seqslam", "openseqslam", "nearest", "oracle"} <= set(_builtin_matchers())


@pytest.mark.parametrize("name", _builtin_matchers())
def test_every_parameter_of_a_builtin_matcher_is_documented(name: str) -> None:
    cls = registry.load("matcher", name)
    assert set(cls.param_docs) == set(cls.default_conf), name
    for key, doc in cls.param_docs.items():
        assert isinstance(doc, str) and doc.strip() and "\n" not in doc, (name, key)
