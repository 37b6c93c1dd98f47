"""Example lcdbench descriptor plugin: per-ring histograms of the top-view image.

The top view is cut into `rings` concentric rings around the robot; each ring's pixel values
(0..255) are counted in `bins` bins and normalised to sum 1. The features are almost invariant
to the robot's heading (rings turn with it). Distance: lcdbench's default squared Euclidean.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from lcdbench.descriptor import Descriptor
from lcdbench.errors import ConfigError
from lcdbench.maps import MapBatch


class TopViewHistogram(Descriptor):
    """Ring histograms of the top view, (n, rings * bins) float32."""

    name: ClassVar[str] = "example-hist"
    inputs: ClassVar[tuple[str, ...]] = ("top_view",)
    default_conf: ClassVar[dict[str, Any]] = {"rings": 4, "bins": 8}
    param_docs: ClassVar[dict[str, str]] = {
        "rings": "concentric rings around the robot, one histogram each",
        "bins": "histogram bins per ring over the pixel values 0..255",
    }

    def _init(self, conf: dict[str, Any]) -> None:
        for key in ("rings", "bins"):
            if not isinstance(conf[key], int) or conf[key] < 1:
                raise ConfigError(f"descriptor {self.name!r}: {key} must be a positive integer, got {conf[key]!r}")
        h, w = self.map_spec.top_view_shape
        yy, xx = np.mgrid[0:h, 0:w]
        r = np.hypot(yy - (h - 1) / 2, xx - (w - 1) / 2) / (min(h, w) / 2)
        self._ring = np.minimum((r * conf["rings"]).astype(np.int64), conf["rings"])  # == rings: corners, unused

    def _describe(self, maps: MapBatch) -> np.ndarray:
        rings, bins = self.conf["rings"], self.conf["bins"]
        top = np.asarray(maps.top_view)
        value_bin = (top.astype(np.int64) * bins) // 256  # (n, H, W) in 0..bins-1
        index = (self._ring[None] * bins + value_bin).reshape(len(top), -1)
        counts = np.stack([np.bincount(row, minlength=(rings + 1) * bins) for row in index])[:, : rings * bins]
        per_ring = counts.reshape(len(top), rings, bins).sum(2, keepdims=True)
        return (counts.reshape(len(top), rings, bins) / np.maximum(per_ring, 1)).reshape(len(top), -1)
