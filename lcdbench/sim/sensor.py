"""The simulated Velodyne HDL-64E: the world as triangles in Open3D's RaycastingScene, the beam
pattern, and the return model (range noise, dropout, intensity). The per-ray work after the casts
runs in compiled loops (kernels.py) equal bit for bit to the numpy formulation.

open3d and numba are imported when a LidarSim is built, never at module import.
"""

from __future__ import annotations

import numpy as np

from .config import SensorConfig
from .boxcast import cast_boxes
from .world import MAT_FACADE, MAT_SOLID, MAT_VEGETATION, POROUS, World, box_corners

#: Triangles of a box over its corners (bottom 0-3, top 4-7, counter-clockwise).
_BOX_TRIS = np.array(
    [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7]]
    + [t for k in range(4) for t in ([k, (k + 1) % 4, (k + 1) % 4 + 4], [k, (k + 1) % 4 + 4, k + 4])],
    dtype=np.int64,
)
#: Margin of ground around the built-up area (m): farther than the sensor's range.
GROUND_MARGIN_M = 200.0
#: Largest shift of a ground return along its ray by the relief (m; grazing rays).
RELIEF_MAX_SHIFT_M = 1.5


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


def world_mesh(world: World) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """All boxes and cylinders as one triangle mesh: vertices (V, 3), triangles (T, 3) and per
    triangle: reflectance "refl" (T,), material "mat" (T,) and the facade direction "axis" (T, 2)
    (cos, sin of the box's yaw; zero for cylinders)."""
    verts, tris, refl, mat, axis = [], [], [], [], []
    offset = 0

    def add(v: np.ndarray, t: np.ndarray, prim: np.ndarray, yaw: np.ndarray | None) -> None:
        nonlocal offset
        m, nv = v.shape[0], v.shape[1]
        verts.append(v.reshape(-1, 3))
        tris.append((t[None, :, :] + (offset + nv * np.arange(m))[:, None, None]).reshape(-1, 3))
        refl.append(np.repeat(prim[:, -2], len(t)))
        mat.append(np.repeat(prim[:, -1], len(t)))
        ax = np.zeros((m, 2)) if yaw is None else np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
        axis.append(np.repeat(ax, len(t), axis=0))
        offset += m * nv

    if len(world.boxes):
        add(box_corners(world.boxes), _BOX_TRIS, world.boxes, world.boxes[:, 2])
    cyl = world.cylinders
    if len(cyl):
        sides = np.array([cylinder_sides(r) for r in cyl[:, 2]])
        for n in np.unique(sides):
            sel = cyl[sides == n]
            v, t = _cylinder_mesh(sel, int(n))
            add(v, t, sel, None)
    if not verts:
        return (np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32),
                {"refl": np.zeros(0, np.float32), "mat": np.zeros(0, np.uint8), "axis": np.zeros((0, 2), np.float32)})
    attrs = {"refl": np.concatenate(refl).astype(np.float32), "mat": np.concatenate(mat).astype(np.uint8),
             "axis": np.concatenate(axis).astype(np.float32)}
    return np.concatenate(verts).astype(np.float32), np.concatenate(tris).astype(np.uint32), attrs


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

        from . import kernels

        self._k = kernels
        self._o3c = o3d.core
        self.world, self.sensor = world, sensor
        self.scene = o3d.t.geometry.RaycastingScene()
        v, t, attrs = world_mesh(world)
        self.objects_id = self.scene.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(t)) if len(t) else -1
        gv, gt = ground_mesh(world)
        self.ground_id = self.scene.add_triangles(o3d.core.Tensor(gv), o3d.core.Tensor(gt))
        self.n_triangles = len(t)
        self.dirs = beam_directions(sensor)
        self._dx, self._dy, self._dz = (np.ascontiguousarray(self.dirs[:, k]) for k in range(3))
        # Attributes by primitive id; the last entry serves rays that hit nothing (or the ground).
        self.tri_refl = np.concatenate([attrs["refl"], np.zeros(1, np.float32)])
        self.tri_mat = np.concatenate([attrs["mat"], np.zeros(1, np.uint8)])
        self.tri_axis = np.concatenate([attrs["axis"], np.zeros((1, 2), np.float32)])
        self._refl_o = np.array(world.refl_origin, dtype=np.float32)
        self._refl_inv = np.float32(1.0 / world.refl_res)
        self._el = np.radians(sensor.elevations_deg())
        self._porous = np.isin(np.arange(256), POROUS)
        self._plane = np.array(world.plane, dtype=np.float32)
        # The return model's constants as float32, in the order kernels.returns_pre / _post take them.
        self._pre = np.array([sensor.max_range_m, sensor.min_range_m, 6**0.5, sensor.range_noise_m,
                              -sensor.snr_gain], dtype=np.float32)
        self._post = np.array([1.0 - sensor.dropout, 1.0 / sensor.soft_range_m, sensor.vegetation_depth_m,
                               1.0 / sensor.floor_m, 1.0 / sensor.bay_m, sensor.glass_keep,
                               sensor.intensity_noise * 12**0.5, sensor.intensity_offset], dtype=np.float32)
        gx, gy, _ = (float(v) for v in world.plane)
        self._normal = (np.array([-gx, -gy, 1.0]) / np.sqrt(gx * gx + gy * gy + 1.0)).astype(np.float32)

    def cast(self, pose: np.ndarray) -> dict[str, np.ndarray]:
        """Noise-free cast from a sensor-to-world pose: t_hit (inf: no hit), geometry_ids,
        primitive_ids, primitive_normals and the world-frame rays (numpy arrays, one row per
        beam direction). Safe to call from several threads at once."""
        rays = np.empty((len(self.dirs), 6), dtype=np.float32)
        # Rotated in a compiled loop, not by BLAS: a BLAS call leaves its worker threads spinning,
        # and they starve Embree's threads (casts measured 3x slower right after a numpy matmul).
        self._k.rays(self._dx, self._dy, self._dz, pose[:3, :3].astype(np.float32), pose[:3, 3].astype(np.float32), rays)
        res = self._cast_rays(rays)
        res["rays"] = rays
        return res

    def _cast_rays(self, rays: np.ndarray) -> dict[str, np.ndarray]:
        """The scene's hits of rays (n, 6) as numpy arrays."""
        out = self.scene.cast_rays(self._o3c.Tensor.from_numpy(rays))
        return {k: out[k].numpy() for k in ("t_hit", "geometry_ids", "primitive_ids", "primitive_normals")}

    def ranges(self, pose: np.ndarray, boxes: np.ndarray | None = None) -> np.ndarray:
        """Noise-free range of every beam (inf where nothing is hit within range) to the static
        world's first surface or the nearest of `boxes` (the moving objects), whichever is nearer."""
        out = self.cast(pose)
        t = out["t_hit"].astype(np.float64)
        if boxes is not None and len(boxes):
            t = np.minimum(t, cast_boxes(boxes, pose, out["rays"][:, 3:], self._el, self.sensor.n_azimuth, t_limit=out["t_hit"])[0])
        t[(t > self.sensor.max_range_m) | (t < self.sensor.min_range_m)] = np.inf
        return t

    def _attrs(self, out, rays: np.ndarray):
        """prim, |cos|, reflectance, material and ground flag of a cast's hits (rays: its (n, 6))."""
        n = len(rays)
        prim, cos = np.empty(n, np.int64), np.empty(n, np.float32)
        refl, mat, ground = np.empty(n, np.float32), np.empty(n, np.uint8), np.empty(n, np.bool_)
        self._k.surface_attrs(out["t_hit"], out["geometry_ids"], out["primitive_ids"], out["primitive_normals"], rays,
                              self.objects_id, self.ground_id, self.tri_refl, self.tri_mat, self.world.refl_map,
                              self._refl_o, self._refl_inv, prim, cos, refl, mat, ground)
        return prim, cos, refl, mat, ground

    def _surfaces(self, pose: np.ndarray, rng: np.random.Generator, boxes: np.ndarray | None):
        """Where each ray returns from: range, |cos| of incidence, reflectance, material, primitive
        (triangle) and world directions. Porous surfaces (foliage, fences) stop a ray with
        probability vegetation_stop / fence_stop; the others go on through them (up to
        porous_passes times), so that what stands behind a hedge or inside a crown shows too."""
        sen = self.sensor
        out = self.cast(pose)
        t = out["t_hit"].copy()
        d_world = out["rays"][:, 3:]
        o = pose[:3, 3].astype(np.float32)
        prim, cos, refl, mat, ground = self._attrs(out, out["rays"])
        step = np.float32(0.1)  # through a fence in one step; foliage's far side is another surface
        cand = np.flatnonzero(self._porous[mat] & (t <= sen.max_range_m))
        for _ in range(sen.porous_passes):
            if not len(cand):
                break
            stop = np.where(mat[cand] == MAT_VEGETATION, np.float32(sen.vegetation_stop), np.float32(sen.fence_stop))
            go = cand[rng.random(len(cand), dtype=np.float32) >= stop]
            if not len(go):
                break
            rays = np.empty((len(go), 6), np.float32)
            t0 = t[go] + step
            rays[:, :3] = o + d_world[go] * t0[:, None]
            rays[:, 3:] = d_world[go]
            sub = self._cast_rays(rays)
            prim[go], cos[go], refl[go], mat[go], ground[go] = self._attrs(sub, rays)
            t[go] = t0 + sub["t_hit"]
            cand = go[self._porous[mat[go]] & (t[go] <= sen.max_range_m)]  # the next porous surface
        if boxes is not None and len(boxes):
            tb, cb, rb = cast_boxes(boxes, pose, d_world, self._el, sen.n_azimuth, t_limit=t)
            near = np.flatnonzero(tb < t)
            t[near], cos[near], refl[near], mat[near], prim[near] = tb[near], cb[near], rb[near], MAT_SOLID, len(self.tri_refl) - 1
            ground[near] = False
        self._relief(t, ground, o, d_world)
        return t, cos, refl, mat, prim, d_world

    def _relief(self, t: np.ndarray, ground: np.ndarray, o: np.ndarray, d_world: np.ndarray) -> None:
        """Move ground hits along their rays onto the relief h above the plane (first order:
        dt = h / (d . n), n the plane's normal; at most RELIEF_MAX_SHIFT_M for grazing rays)."""
        if self.world.relief_map is not None:
            self._k.relief(t, ground, o, d_world, self.world.relief_map, self._refl_o, self._refl_inv, self._normal,
                           np.float32(-0.03), np.float32(RELIEF_MAX_SHIFT_M))

    def scan(self, pose: np.ndarray, rng: np.random.Generator, boxes: np.ndarray | None = None) -> np.ndarray:
        """One scan (N, 4) float32 x, y, z, intensity in the sensor frame of the static world and
        the moving `boxes` (world.BOX_COLS), with range noise, dropout and intensity drawn from
        rng (deterministic for a seed). Range noise is triangular (u1 + u2 - 1, sd 1 / sqrt(6)),
        intensity noise uniform of the configured standard deviation."""
        t, cos, refl, mat, prim, d_world = self._surfaces(pose, rng, boxes)
        n = len(t)
        uni = rng.random(4 * n, dtype=np.float32)  # range noise (two), dropout, intensity noise
        valid, r, noise, arg = np.empty(n, np.bool_), np.empty(n, np.float32), np.empty(n, np.float32), np.empty(n, np.float32)
        self._k.returns_pre(t, refl, cos, uni, self._pre, valid, r, noise, arg)
        np.exp(arg, out=arg)
        pts = np.empty((n, 4), np.float32)
        m = self._k.returns_post(t, r, noise, arg, refl, cos, mat, prim, valid, uni, pose[:3, 3].astype(np.float32),
                                 d_world, self.tri_axis, self._plane, self.dirs, self._post, MAT_VEGETATION, MAT_FACADE,
                                 pts)
        return pts[:m].copy()
