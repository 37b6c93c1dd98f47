"""What a descriptor sees: the map inputs it declares (MapSpec) and a batch of them (MapBatch)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from .errors import ConfigError

#: The inputs a descriptor may ask for.
INPUTS = ("top_view", "voxels", "points", "scan")
#: The inputs cut from the local map (and cached); `scan` is read from the sequence instead.
MAP_INPUTS = ("top_view", "voxels", "points")
#: The point-cloud inputs: the frame's raw scan, or the local map's occupied cells.
CLOUD_INPUTS = ("scan", "points")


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
    - scan: flat (s, 4) float32, the frame's own raw scan (x, y, z, intensity, every return) in
      the viewpoint's frame, with `scan_offsets` (n + 1,) int64 likewise
    """

    top_view: np.ndarray | None = None
    voxels: np.ndarray | None = None
    points: np.ndarray | None = None
    points_offsets: np.ndarray | None = None
    scan: np.ndarray | None = None
    scan_offsets: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    def __len__(self) -> int:
        for a in (self.top_view, self.voxels):
            if a is not None:
                return int(a.shape[0])
        for o in (self.points_offsets, self.scan_offsets):
            if o is not None:
                return int(o.shape[0] - 1)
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

    def frame_scan(self, k: int) -> np.ndarray:
        """Raw scan of frame k in its viewpoint frame, (s_k, 4) float32."""
        if self.scan is None or self.scan_offsets is None:
            raise ConfigError("this map batch holds no scan")
        return self.scan[self.scan_offsets[k] : self.scan_offsets[k + 1]]

    def frame_cloud(self, k: int, which: str) -> np.ndarray:
        """Frame k's cloud of input `which` ('points' or 'scan')."""
        if which not in ("points", "scan"):
            raise ConfigError(f"not a point-cloud input: {which!r}")
        return self.frame_points(k) if which == "points" else self.frame_scan(k)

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
        if self.scan is not None and self.scan_offsets is not None:
            parts = [self.frame_scan(int(k)) for k in idx]
            out.scan_offsets = np.concatenate([[0], np.cumsum([len(p) for p in parts])]).astype(np.int64)
            out.scan = np.concatenate(parts) if parts else np.zeros((0, 4), np.float32)
        return out

    @classmethod
    def from_scans(cls, *scans: np.ndarray) -> "MapBatch":
        """A batch holding only the scan input, one (s_k, 4) cloud per frame (x, y, z,
        intensity; a cloud of 3 columns gets intensity 0)."""
        sizes = [len(c) for c in scans]
        parts = []
        for c in scans:
            c = np.asarray(c, np.float32)
            part = np.zeros((len(c), 4), np.float32)
            part[:, : min(4, c.shape[1])] = c[:, :4]
            parts.append(part)
        return cls(scan=np.concatenate(parts) if parts else np.zeros((0, 4), np.float32),
                   scan_offsets=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64))
