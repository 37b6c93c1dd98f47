"""The descriptors' shared parameter checks (Descriptor._int_param, _number_param) at their edges."""

from __future__ import annotations

import pytest

from lcdbench import registry
from lcdbench.errors import ConfigError


@pytest.mark.parametrize("name, conf", [
    ("scancontext-pp", {"max_range": 0.0}), ("scancontext-pp", {"lateral_augment": -1.0}),
    ("scancontext-pp", {"ring_key_candidates": -1}), ("scancontext-pp", {"num_rings": 0}),
    ("scancontext-pp", {"num_sectors": True}), ("scancontext-pp", {"lidar_height": float("nan")}),
    ("scancontext-pp-cc", {"y_range": 0.0}), ("scancontext-pp-cc", {"num_x": 2.5}),
    ("lidar-iris", {"shift_window": -1}), ("lidar-iris", {"sigma_onf": 1.0}), ("lidar-iris", {"mult": "x"}),
    ("scancontext", {"ring_key_candidates": -1}), ("m2dp", {"num_angle_bins": 0}),
])
def test_bad_values_are_refused(name: str, conf: dict) -> None:
    with pytest.raises(ConfigError, match=f"descriptor {name!r}: (bad )?{next(iter(conf))}"):
        registry.create("descriptor", name, conf)


@pytest.mark.parametrize("name, conf", [
    ("scancontext-pp", {"lateral_augment": 0.0, "ring_key_candidates": 0, "lidar_height": -1.0}),
    ("lidar-iris", {"shift_window": 0}), ("scancontext", {"ring_key_candidates": 0}), ("m2dp", {"num_angle_bins": 1}),
])
def test_edge_values_are_accepted(name: str, conf: dict) -> None:
    assert registry.create("descriptor", name, conf).conf.items() >= conf.items()
