"""The range image OverlapTransformer reads: one scan projected onto rows x columns.

As in the authors' `range_projection` (OverlapNet's, with OverlapTransformer's 80 m), and computed
by the overlap rule's projection (lcdbench/truth/overlap.py, one place for it): column
u = floor((1 - atan2(y, x) / pi) / 2 * cols), so column 0 is straight behind and the columns
run clockwise seen from above; row v = floor((1 - (asin(z / r) - fov_down) / fov) * rows),
clamped to the edge rows; points with range outside (0, max_range) are dropped; where several
points meet one pixel the nearest wins. Pixels are ranges in metres, 0 where empty (the
authors' PNGs store -1 as 0 too). A turn of the scan about z by a multiple of 360 / cols
degrees is a circular shift of the columns.

Rows and the vertical field of view default to the simulated HDL-64E of lcdbench/sim/config.py
(64 beams, +2 to -24.8 degrees); 900 columns and 80 m are the authors' KITTI settings.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from lcdbench.errors import ConfigError
from lcdbench.sim.config import SENSOR

#: The authors' image width (OverlapNet's) and range limit (OverlapTransformer's projection).
COLS = 900
MAX_RANGE_M = 80.0


@dataclass(frozen=True)
class Projection:
    """Geometry of the range image: rows x cols over elevations fov_down_deg..fov_up_deg."""

    rows: int = 2 * SENSOR.beams_per_block
    cols: int = COLS
    fov_up_deg: float = float(SENSOR.upper_deg[0])
    fov_down_deg: float = float(SENSOR.lower_deg[1])
    max_range_m: float = MAX_RANGE_M

    def __post_init__(self) -> None:
        if self.rows < 1 or self.cols < 1 or not self.fov_up_deg > self.fov_down_deg or not self.max_range_m > 0:
            raise ConfigError(f"bad range-image projection {asdict(self)}")

    def as_dict(self) -> dict:
        """Plain data (weights metadata, identities)."""
        return asdict(self)


def range_image(points: np.ndarray, proj: Projection = Projection()) -> np.ndarray:
    """The (rows, cols) float32 range image of one scan (m, >=3) in its sensor frame (the
    projection of lcdbench.truth.overlap, compiled, with empty pixels 0)."""
    from lcdbench.truth.overlap import BeamModel
    from lcdbench.truth.overlap import range_image as project

    model = BeamModel("overlaptransformer", proj.fov_up_deg, proj.fov_down_deg, proj.rows, proj.cols, proj.max_range_m)
    img = project(np.asarray(points)[:, :3], model)[0]
    return np.maximum(img, np.float32(0.0))


def range_images(scans: list[np.ndarray], proj: Projection = Projection()) -> np.ndarray:
    """(n, rows, cols) float32 range images of n scans."""
    out = np.zeros((len(scans), proj.rows, proj.cols), np.float32)
    for k, s in enumerate(scans):
        out[k] = range_image(s, proj)
    return out
