"""MapBatch helpers."""

from __future__ import annotations

import numpy as np

from lcdbench.maps import MapBatch


def test_map_batch_from_clouds() -> None:
    b = MapBatch.from_clouds(np.ones((3, 4)), np.zeros((0, 3)), np.full((2, 3), 2.0))
    assert len(b) == 3 and b.points.dtype == np.float32 and b.points.shape == (5, 3)
    assert b.frame_points(1).shape == (0, 3) and (b.frame_points(2) == 2).all()
