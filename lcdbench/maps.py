"""What a descriptor sees: the map inputs it declares (MapSpec) and a batch of them (MapBatch)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from .errors import ConfigError

#: The inputs a descriptor may ask for.
INPUTS = ("top_view", "voxels", "points")


@dataclass(frozen=True)
class MapSpec:
    """Geometry of the robot-centric, heading-aligned maps cut from the local map.

    The voxel grid spans +-extent_xy_m horizontally (x forward, y left) and z_range_m vertically
    around the sensor; the top view covers the same square on the ground plane.
    """

    voxel_shape: tuple[int, int, int] = (32, 32, 16)
    top_view_shape: tuple[int, int] = (64, 64)
    extent_xy_m: float = 30.0
    z_range_m: tuple[float, float] = (-3.0, 5.0)

    def __post_init__(self) -> None:
        if any(int(s) <= 0 for s in (*self.voxel_shape, *self.top_view_shape)):
            raise ConfigError(f"map shapes must be positive: {self}")
        if self.extent_xy_m <= 0 or self.z_range_m[1] <= self.z_range_m[0]:
            raise ConfigError(f"bad map extent: {self}")

    def to_dict(self) -> dict:
        """Plain-data form (for configs and cache keys)."""
        return asdict(self)


@dataclass
class MapBatch:
    """Maps of n viewpoints. Absent inputs are None.

    - top_view: (n, H, W) uint8, 0 = empty .. 255 = full column
    - voxels: (n, X, Y, Z) bool occupancy
    - points: flat (m, 3) float32 occupied-cell centres in each viewpoint's frame, with
      `points_offsets` (n + 1,) int64 so frame k owns points[offsets[k]:offsets[k + 1]]
    """

    top_view: np.ndarray | None = None
    voxels: np.ndarray | None = None
    points: np.ndarray | None = None
    points_offsets: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    def __len__(self) -> int:
        for a in (self.top_view, self.voxels):
            if a is not None:
                return int(a.shape[0])
        if self.points_offsets is not None:
            return int(self.points_offsets.shape[0] - 1)
        return 0

    @classmethod
    def from_clouds(cls, *clouds: np.ndarray) -> "MapBatch":
        """A batch holding only the points input, one (m_k, >=3) cloud per frame (extra columns
        such as intensity are dropped)."""
        sizes = [len(c) for c in clouds]
        parts = [np.asarray(c, np.float32)[:, :3] for c in clouds]
        return cls(points=np.concatenate(parts) if parts else np.zeros((0, 3), np.float32),
                   points_offsets=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64))

    def frame_points(self, k: int) -> np.ndarray:
        """Points of frame k, (m_k, 3) float32."""
        if self.points is None or self.points_offsets is None:
            raise ConfigError("this map batch holds no points")
        return self.points[self.points_offsets[k] : self.points_offsets[k + 1]]

    def select(self, idx: np.ndarray | slice) -> "MapBatch":
        """A sub-batch of the given frames."""
        idx = np.arange(len(self))[idx] if isinstance(idx, slice) else np.asarray(idx)
        out = MapBatch(
            top_view=None if self.top_view is None else self.top_view[idx],
            voxels=None if self.voxels is None else self.voxels[idx],
        )
        if self.points is not None and self.points_offsets is not None:
            parts = [self.frame_points(int(k)) for k in idx]
            out.points_offsets = np.concatenate([[0], np.cumsum([len(p) for p in parts])]).astype(np.int64)
            out.points = np.concatenate(parts) if parts else np.zeros((0, 3), np.float32)
        return out
