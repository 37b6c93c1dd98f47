"""The simulated Velodyne HDL-64E: the world as triangles in Open3D's RaycastingScene, the beam
pattern, and the return model (range noise, dropout, intensity).

open3d is imported when a LidarSim is built, never at module import.
"""

from __future__ import annotations

import numpy as np

from .config import SensorConfig
from .world import World, box_corners

#: Triangles of a box over its corners (bottom 0-3, top 4-7, counter-clockwise).
_BOX_TRIS = np.array(
    [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7]]
    + [t for k in range(4) for t in ([k, (k + 1) % 4, (k + 1) % 4 + 4], [k, (k + 1) % 4 + 4, k + 4])],
    dtype=np.int64,
)
#: Margin of ground around the built-up area (m): farther than the sensor's range.
GROUND_MARGIN_M = 200.0


def cylinder_sides(r: float) -> int:
    """Polygon sides used for a cylinder of radius r (keeps the facet error under ~2 cm)."""
    return 12 if r < 0.6 else 24


def _cylinder_mesh(cyl: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Prisms of n sides (vertices on a radius that halves the error against the true circle)."""
    a = 2 * np.pi * np.arange(n) / n
    rv = cyl[:, 2] * 2.0 / (1.0 + np.cos(np.pi / n))
    x = cyl[:, 0, None] + rv[:, None] * np.cos(a)
    y = cyl[:, 1, None] + rv[:, None] * np.sin(a)
    bottom = np.stack([x, y, np.broadcast_to(cyl[:, 3, None], x.shape)], axis=-1)
    top = np.stack([x, y, np.broadcast_to(cyl[:, 4, None], x.shape)], axis=-1)
    verts = np.concatenate([bottom, top], axis=1)  # (m, 2n, 3)
    k = np.arange(n)
    k1 = (k + 1) % n
    sides = np.concatenate([np.stack([k, k1, k1 + n], 1), np.stack([k, k1 + n, k + n], 1)])
    f = np.arange(1, n - 1)
    caps = np.concatenate([np.stack([np.zeros_like(f), f + 1, f], 1), np.stack([np.full_like(f, n), f + n, f + 1 + n], 1)])
    tris = np.concatenate([sides, caps])
    return verts, tris


def world_mesh(world: World) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All boxes and cylinders as one triangle mesh: vertices (V, 3), triangles (T, 3) and the
    reflectance of each triangle (T,)."""
    verts, tris, refl = [], [], []
    offset = 0

    def add(v: np.ndarray, t: np.ndarray, r: np.ndarray) -> None:
        nonlocal offset
        m, nv = v.shape[0], v.shape[1]
        verts.append(v.reshape(-1, 3))
        tris.append((t[None, :, :] + (offset + nv * np.arange(m))[:, None, None]).reshape(-1, 3))
        refl.append(np.repeat(r, len(t)))
        offset += m * nv

    if len(world.boxes):
        add(box_corners(world.boxes), _BOX_TRIS, world.boxes[:, 7])
    cyl = world.cylinders
    if len(cyl):
        sides = np.array([cylinder_sides(r) for r in cyl[:, 2]])
        for n in np.unique(sides):
            sel = cyl[sides == n]
            v, t = _cylinder_mesh(sel, int(n))
            add(v, t, sel[:, 5])
    if not verts:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32), np.zeros(0, np.float32)
    return (np.concatenate(verts).astype(np.float32), np.concatenate(tris).astype(np.uint32),
            np.concatenate(refl).astype(np.float32))


def ground_mesh(world: World) -> tuple[np.ndarray, np.ndarray]:
    """The ground plane as two triangles covering the built-up area plus GROUND_MARGIN_M."""
    x0, y0, x1, y1 = world.bounds
    m = GROUND_MARGIN_M
    xy = np.array([[x0 - m, y0 - m], [x1 + m, y0 - m], [x1 + m, y1 + m], [x0 - m, y1 + m]])
    v = np.column_stack([xy, world.ground_z(xy[:, 0], xy[:, 1])]).astype(np.float32)
    return v, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)


def beam_directions(sensor: SensorConfig) -> np.ndarray:
    """Unit ray directions (64 * n_azimuth, 3) float32 in the sensor frame, beam-major."""
    el = np.radians(sensor.elevations_deg())
    az = np.pi - 2 * np.pi * (np.arange(sensor.n_azimuth) + 0.5) / sensor.n_azimuth  # from behind, clockwise
    e, a = np.meshgrid(el, az, indexing="ij")
    d = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1)
    return d.reshape(-1, 3).astype(np.float32)


class LidarSim:
    """Casts the HDL-64E pattern into a world with Open3D's RaycastingScene."""

    def __init__(self, world: World, sensor: SensorConfig) -> None:
        import open3d as o3d

        self._o3c = o3d.core
        self.world, self.sensor = world, sensor
        self.scene = o3d.t.geometry.RaycastingScene()
        v, t, self.tri_refl = world_mesh(world)
        self.objects_id = self.scene.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(t)) if len(t) else -1
        gv, gt = ground_mesh(world)
        self.ground_id = self.scene.add_triangles(o3d.core.Tensor(gv), o3d.core.Tensor(gt))
        self.dirs = beam_directions(sensor)
        self._rays = np.empty((len(self.dirs), 6), dtype=np.float32)
        # Reflectance by primitive id; the last entry serves rays that hit nothing.
        self.tri_refl_ext = np.concatenate([self.tri_refl, np.zeros(1, np.float32)])
        self._refl_o = np.array(world.refl_origin, dtype=np.float32)
        self._refl_inv = np.float32(1.0 / world.refl_res)

    def cast(self, pose: np.ndarray) -> dict[str, np.ndarray]:
        """Noise-free cast from a sensor-to-world pose: t_hit (inf: no hit), geometry_ids,
        primitive_ids, primitive_normals (numpy arrays, one row per beam direction)."""
        rot = pose[:3, :3].astype(np.float32)
        self._rays[:, :3] = pose[:3, 3].astype(np.float32)
        self._rays[:, 3:] = self.dirs @ rot.T  # (a strided matmul output is 100x slower)
        out = self.scene.cast_rays(self._o3c.Tensor.from_numpy(self._rays))
        return {k: out[k].numpy() for k in ("t_hit", "geometry_ids", "primitive_ids", "primitive_normals")}

    def ranges(self, pose: np.ndarray) -> np.ndarray:
        """Noise-free range of every beam (inf where nothing is hit within range)."""
        t = self.cast(pose)["t_hit"].astype(np.float64)
        t[(t > self.sensor.max_range_m) | (t < self.sensor.min_range_m)] = np.inf
        return t

    def scan(self, pose: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One scan (N, 4) float32 x, y, z, intensity in the sensor frame, with range noise,
        dropout and intensity drawn from rng (a fixed number of draws per scan)."""
        sen = self.sensor
        out = self.cast(pose)
        n = len(self.dirs)
        t = out["t_hit"]
        valid = (t <= sen.max_range_m) & (t >= sen.min_range_m)
        t = np.where(valid, t, np.float32(1.0))
        d_world = self._rays[:, 3:]
        cos = np.abs(np.einsum("ij,ij->i", out["primitive_normals"], d_world))
        on_ground = out["geometry_ids"] == self.ground_id
        refl = self.tri_refl_ext[np.minimum(out["primitive_ids"], len(self.tri_refl_ext) - 1)]
        g = np.flatnonzero(on_ground & valid)
        o = pose[:3, 3].astype(np.float32)
        gx = o[0] + d_world[g, 0] * t[g]
        gy = o[1] + d_world[g, 1] * t[g]
        refl[g] = self._ground_refl(gx, gy)
        r = t + rng.standard_normal(n, dtype=np.float32) * np.float32(sen.range_noise_m)
        snr = refl * cos * (np.float32(50.0) / r) ** 2
        p_keep = np.float32(1.0 - sen.dropout) * (np.float32(1.0) - np.exp(np.float32(-sen.snr_gain) * snr))
        keep = valid & (rng.random(n, dtype=np.float32) < p_keep)
        inten = refl * (np.float32(0.75) + np.float32(0.25) * cos) / (np.float32(1.0) + (r * np.float32(1 / 45.0)) ** 3)
        inten *= np.float32(1.0) + rng.standard_normal(n, dtype=np.float32) * np.float32(sen.intensity_noise)
        pts = np.empty((n, 4), dtype=np.float32)
        np.multiply(self.dirs, r[:, None], out=pts[:, :3])
        pts[:, 3] = np.round(np.clip(inten, 0.0, 0.99) * np.float32(100)) / np.float32(100)
        return pts[keep]

    def _ground_refl(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        h, w = self.world.refl_map.shape
        i = ((x - self._refl_o[0]) * self._refl_inv).astype(np.int32)
        j = ((y - self._refl_o[1]) * self._refl_inv).astype(np.int32)
        np.clip(i, 0, h - 1, out=i)
        np.clip(j, 0, w - 1, out=j)
        return self.world.refl_map[i, j]
