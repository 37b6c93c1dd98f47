"""The static simulated world: z-up boxes and vertical cylinders standing on a sloped ground plane.

Every solid is one of two analytic primitives so that an independent numpy caster (oracle.py)
can check the triangle-mesh ray caster (sensor.py):

- box: centre (cx, cy), yaw about z, half extents (hx along yaw, hy across), z0..z1, reflectance,
  material;
- cylinder: axis (cx, cy), radius r, z0..z1, reflectance, material;
- ground: the plane z = gx x + gy y + c, with a reflectance raster (asphalt, sidewalk, verge) and
  a relief raster (road camber, uneven verges) that the sensor's return model applies as a
  displacement along each ground ray (the casters, and the oracle, see the plane).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Column layout of World.boxes and World.cylinders.
BOX_COLS = ("cx", "cy", "yaw", "hx", "hy", "z0", "z1", "refl", "mat")
CYL_COLS = ("cx", "cy", "r", "z0", "z1", "refl", "mat")

#: Materials (how the sensor model treats returns; geometry is the same for all):
#: solid, vegetation (porous: a ray stops at a surface with some probability, scattered in depth,
#: or passes on into and through the foliage), facade (windows: glass bands that return little),
#: fence (porous like foliage, mostly passed through).
MAT_SOLID, MAT_VEGETATION, MAT_FACADE, MAT_FENCE = 0, 1, 2, 3
POROUS = (MAT_VEGETATION, MAT_FENCE)


@dataclass(frozen=True)
class World:
    """Boxes (nb, 9), cylinders (nc, 7), the ground plane (gx, gy, c) and its reflectance raster;
    slots (ns, 6) are the places of the objects that come and go (dynamics.SLOT_COLS), not
    solids of the static world."""

    boxes: np.ndarray
    cylinders: np.ndarray
    plane: np.ndarray
    refl_map: np.ndarray  # (H, W) float32 ground reflectance; row = x, column = y
    refl_origin: tuple[float, float]
    refl_res: float
    slots: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    relief_map: np.ndarray | None = None  # (H, W) float32 height above the plane (m), same raster

    def ground_relief(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Height of the ground's relief above the plane at (x, y) (0 without a relief map)."""
        if self.relief_map is None:
            return np.zeros(np.shape(x), np.float32)
        h, w = self.relief_map.shape
        i = np.clip(((np.asarray(x) - self.refl_origin[0]) / self.refl_res).astype(np.int64), 0, h - 1)
        j = np.clip(((np.asarray(y) - self.refl_origin[1]) / self.refl_res).astype(np.int64), 0, w - 1)
        return self.relief_map[i, j]

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """xmin, ymin, xmax, ymax of the reflectance raster (the built-up area)."""
        x0, y0 = self.refl_origin
        h, w = self.refl_map.shape
        return x0, y0, x0 + h * self.refl_res, y0 + w * self.refl_res

    def ground_z(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Height of the ground plane at (x, y)."""
        gx, gy, c = self.plane
        return gx * np.asarray(x) + gy * np.asarray(y) + c

    def ground_reflectance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Ground reflectance at (x, y) (nearest raster cell; the edge value outside)."""
        h, w = self.refl_map.shape
        i = np.clip(((np.asarray(x) - self.refl_origin[0]) / self.refl_res).astype(np.int64), 0, h - 1)
        j = np.clip(((np.asarray(y) - self.refl_origin[1]) / self.refl_res).astype(np.int64), 0, w - 1)
        return self.refl_map[i, j]

    def summary(self) -> str:
        """A one-line description for logs."""
        x0, y0, x1, y1 = self.bounds
        return (f"{len(self.boxes)} boxes, {len(self.cylinders)} cylinders, {len(self.slots)} slots, "
                f"{x1 - x0:.0f} x {y1 - y0:.0f} m")


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """The 8 corners (nb, 8, 3) of boxes: bottom 4 then top 4, counter-clockwise."""
    cx, cy, yaw, hx, hy, z0, z1 = (boxes[:, k] for k in range(7))
    c, s = np.cos(yaw), np.sin(yaw)
    su = np.array([-1, 1, 1, -1], dtype=np.float64)
    sv = np.array([-1, -1, 1, 1], dtype=np.float64)
    u = su[None, :] * hx[:, None]
    v = sv[None, :] * hy[:, None]
    x = cx[:, None] + c[:, None] * u - s[:, None] * v
    y = cy[:, None] + s[:, None] * u + c[:, None] * v
    bottom = np.stack([x, y, np.broadcast_to(z0[:, None], x.shape)], axis=-1)
    top = np.stack([x, y, np.broadcast_to(z1[:, None], x.shape)], axis=-1)
    return np.concatenate([bottom, top], axis=1)
