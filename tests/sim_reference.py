"""The simulator's return model as straightforward numpy (the formulation of `sim-11` before its
per-ray loops were compiled): the reference the compiled kernels (lcdbench/sim/kernels.py) must
equal bit for bit. Uses a LidarSim's scene and attributes; draws from rng in the same order."""

from __future__ import annotations

import numpy as np

from lcdbench.sim.boxcast import window_bounds
from lcdbench.sim.sensor import RELIEF_MAX_SHIFT_M
from lcdbench.sim.world import MAT_FACADE, MAT_SOLID, MAT_VEGETATION


def cast(lidar, pose: np.ndarray) -> dict[str, np.ndarray]:
    rot = pose[:3, :3].astype(np.float32)
    rays = np.empty((len(lidar.dirs), 6), dtype=np.float32)
    rays[:, :3] = pose[:3, 3].astype(np.float32)
    dx, dy, dz = (np.ascontiguousarray(lidar.dirs[:, k]) for k in range(3))
    for k in range(3):
        rays[:, 3 + k] = dx * rot[k, 0] + dy * rot[k, 1] + dz * rot[k, 2]
    out = lidar.scene.cast_rays(lidar._o3c.Tensor.from_numpy(rays))
    res = {k: out[k].numpy() for k in ("t_hit", "geometry_ids", "primitive_ids", "primitive_normals")}
    res["rays"] = rays
    return res


def cast_boxes(boxes, pose, dirs_world, elevations, n_azimuth, t_limit=None):
    f32 = np.float32
    n = len(dirs_world)
    t_best, cos_best, refl_best = np.full(n, np.inf, f32), np.zeros(n, f32), np.zeros(n, f32)
    if not len(boxes):
        return t_best, cos_best, refl_best
    b0, nbeam, a0, ncol, dmin = window_bounds(boxes, pose, elevations, n_azimuth)
    counts = nbeam * ncol
    total = int(counts.sum())
    owner = np.repeat(np.arange(len(boxes)), counts)
    q = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
    nc = ncol[owner]
    r = (b0[owner] + q // nc) * n_azimuth + np.mod(a0[owner] + q % nc, n_azimuth)
    b = owner
    if t_limit is not None and len(r):
        keep = np.flatnonzero(t_limit[r] > dmin[b].astype(f32))
        r, b = r[keep], b[keep]
    if not len(r):
        return t_best, cos_best, refl_best
    o = pose[:3, 3]
    c, s = np.cos(boxes[:, 2]), np.sin(boxes[:, 2])
    ox, oy = o[0] - boxes[:, 0], o[1] - boxes[:, 1]
    lox, loy = c * ox + s * oy, -s * ox + c * oy
    par = np.stack([-boxes[:, 3] - lox, boxes[:, 3] - lox, -boxes[:, 4] - loy, boxes[:, 4] - loy,
                    boxes[:, 5] - o[2], boxes[:, 6] - o[2], c, s], axis=1).astype(f32)[b]
    d = dirs_world[r]
    dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
    ldx = par[:, 6] * dx + par[:, 7] * dy
    ldy = par[:, 6] * dy - par[:, 7] * dx
    tiny = f32(1e-12)
    tmin = np.full(len(r), -np.inf, f32)
    tmax = np.full(len(r), np.inf, f32)
    cos = np.zeros(len(r), f32)
    for k, ld in enumerate((ldx, ldy, dz)):
        inv = f32(1.0) / np.where(np.abs(ld) < tiny, tiny, ld)
        ta, tb = par[:, 2 * k] * inv, par[:, 2 * k + 1] * inv
        t1 = np.minimum(ta, tb)
        enter = t1 > tmin
        tmin = np.where(enter, t1, tmin)
        cos = np.where(enter, np.abs(ld), cos)
        np.minimum(tmax, np.maximum(ta, tb), out=tmax)
    hit = np.flatnonzero((tmax >= tmin) & (tmin > 0))
    r, b, tmin, cos = r[hit], b[hit], tmin[hit], cos[hit]
    np.minimum.at(t_best, r, tmin)
    win = tmin == t_best[r]
    cos_best[r[win]] = cos[win]
    refl_best[r[win]] = boxes[b[win], 7]
    return t_best, cos_best, refl_best


def ranges(lidar, pose, boxes=None):
    out = cast(lidar, pose)
    t = out["t_hit"].astype(np.float64)
    if boxes is not None and len(boxes):
        t = np.minimum(t, cast_boxes(boxes, pose, out["rays"][:, 3:], lidar._el, lidar.sensor.n_azimuth,
                                     t_limit=out["t_hit"])[0])
    t[(t > lidar.sensor.max_range_m) | (t < lidar.sensor.min_range_m)] = np.inf
    return t


def _ground_refl(lidar, x, y):
    h, w = lidar.world.refl_map.shape
    i = ((x - lidar._refl_o[0]) * lidar._refl_inv).astype(np.int32)
    j = ((y - lidar._refl_o[1]) * lidar._refl_inv).astype(np.int32)
    np.clip(i, 0, h - 1, out=i)
    np.clip(j, 0, w - 1, out=j)
    return lidar.world.refl_map[i, j]


def surfaces(lidar, pose, rng, boxes):
    """The reference of LidarSim._surfaces, plus how many rays each path touched (so that a test
    can check the frames it compares exercise them)."""
    sen = lidar.sensor
    out = cast(lidar, pose)
    t = out["t_hit"].copy()
    d_world = out["rays"][:, 3:]
    o = pose[:3, 3].astype(np.float32)
    none = len(lidar.tri_refl) - 1
    prim = np.where(out["geometry_ids"] == lidar.objects_id, out["primitive_ids"], none)
    prim = np.minimum(prim, none)
    cos = np.abs(np.einsum("ij,ij->i", out["primitive_normals"], d_world))
    refl = lidar.tri_refl[prim]
    g = np.flatnonzero(out["geometry_ids"] == lidar.ground_id)
    refl[g] = _ground_refl(lidar, o[0] + d_world[g, 0] * t[g], o[1] + d_world[g, 1] * t[g])
    mat = lidar.tri_mat[prim]
    ground = out["geometry_ids"] == lidar.ground_id
    step = np.float32(0.1)
    counts = {"porous": 0, "boxes": 0, "ground": len(g)}
    cand = np.flatnonzero(lidar._porous[mat] & (t <= sen.max_range_m))
    for _ in range(sen.porous_passes):
        if not len(cand):
            break
        stop = np.where(mat[cand] == MAT_VEGETATION, np.float32(sen.vegetation_stop), np.float32(sen.fence_stop))
        go = cand[rng.random(len(cand), dtype=np.float32) >= stop]
        if not len(go):
            break
        counts["porous"] += len(go)
        rays = np.empty((len(go), 6), np.float32)
        t0 = t[go] + step
        rays[:, :3] = o + d_world[go] * t0[:, None]
        rays[:, 3:] = d_world[go]
        sub = lidar.scene.cast_rays(lidar._o3c.Tensor.from_numpy(rays))
        th, gid = sub["t_hit"].numpy(), sub["geometry_ids"].numpy()
        p = np.minimum(np.where(gid == lidar.objects_id, sub["primitive_ids"].numpy(), none), none)
        t[go] = t0 + th
        prim[go] = p
        cos[go] = np.abs(np.einsum("ij,ij->i", sub["primitive_normals"].numpy(), d_world[go]))
        refl[go] = lidar.tri_refl[p]
        mat[go] = lidar.tri_mat[p]
        ground[go] = gid == lidar.ground_id
        gg = np.flatnonzero(gid == lidar.ground_id)
        if len(gg):
            hit = rays[gg, :3] + d_world[go[gg]] * th[gg, None]
            refl[go[gg]] = _ground_refl(lidar, hit[:, 0], hit[:, 1])
        cand = go[lidar._porous[mat[go]] & (t[go] <= sen.max_range_m)]
    if boxes is not None and len(boxes):
        tb, cb, rb = cast_boxes(boxes, pose, d_world, lidar._el, sen.n_azimuth, t_limit=t)
        near = np.flatnonzero(tb < t)
        counts["boxes"] = len(near)
        t[near], cos[near], refl[near], mat[near], prim[near] = tb[near], cb[near], rb[near], MAT_SOLID, none
        ground[near] = False
    if lidar.world.relief_map is not None:
        gr = np.flatnonzero(ground & np.isfinite(t))
        x = o[0] + d_world[gr, 0] * t[gr]
        y = o[1] + d_world[gr, 1] * t[gr]
        h, w = lidar.world.relief_map.shape
        i = ((x - lidar._refl_o[0]) * lidar._refl_inv).astype(np.int32)
        j = ((y - lidar._refl_o[1]) * lidar._refl_inv).astype(np.int32)
        np.clip(i, 0, h - 1, out=i)
        np.clip(j, 0, w - 1, out=j)
        nx, ny, nz = lidar._normal
        dn = d_world[gr, 0] * nx + d_world[gr, 1] * ny + d_world[gr, 2] * nz
        shift = lidar.world.relief_map[i, j] / np.minimum(dn, np.float32(-0.03))
        np.clip(shift, -RELIEF_MAX_SHIFT_M, RELIEF_MAX_SHIFT_M, out=shift)
        t[gr] += shift
    return (t, cos, refl, mat, prim, d_world), counts


def scan(lidar, pose, rng, boxes=None):
    """The reference of LidarSim.scan, and the path counts of `surfaces` plus the facade and
    glass returns."""
    sen = lidar.sensor
    f32 = np.float32
    n = len(lidar.dirs)
    (t, cos, refl, mat, prim, d_world), counts = surfaces(lidar, pose, rng, boxes)
    valid = (t <= sen.max_range_m) & (t >= sen.min_range_m)
    t = np.where(valid, t, f32(1.0))
    o = pose[:3, 3].astype(np.float32)
    uni = rng.random(4 * n, dtype=np.float32)
    noise = uni[:n] + uni[n:2 * n]
    noise -= f32(1.0)
    noise *= f32(6**0.5)
    r = t + noise * f32(sen.range_noise_m)
    inv = f32(50.0) / r
    snr = refl * cos * inv * inv
    p_keep = f32(1.0 - sen.dropout) * (f32(1.0) - np.exp(f32(-sen.snr_gain) * snr))
    x = r * f32(1.0 / sen.soft_range_m)
    x *= x
    x *= x
    p_keep /= f32(1.0) + x * x
    veg = np.flatnonzero(mat == MAT_VEGETATION)
    r[veg] += np.abs(noise[veg]) * f32(sen.vegetation_depth_m)
    fac = np.flatnonzero((mat == MAT_FACADE) & valid)
    counts["vegetation"], counts["facade"], counts["glass"] = len(veg), len(fac), 0
    if len(fac):
        hx = o[0] + d_world[fac, 0] * t[fac]
        hy = o[1] + d_world[fac, 1] * t[fac]
        gx, gy, gc = (f32(v) for v in lidar.world.plane)
        hz = o[2] + d_world[fac, 2] * t[fac] - (gx * hx + gy * hy + gc)
        ax = lidar.tri_axis[prim[fac]]
        along = hx * ax[:, 0] + hy * ax[:, 1]
        fz = np.mod(hz * f32(1.0 / sen.floor_m), f32(1.0))
        fu = np.mod(along * f32(1.0 / sen.bay_m), f32(1.0))
        glass = (fz > 0.35) & (fz < 0.85) & (fu > 0.2) & (fu < 0.8) & (hz > 1.0)
        counts["glass"] = int(glass.sum())
        p_keep[fac[glass]] *= f32(sen.glass_keep)
        refl[fac[glass]] *= f32(0.3)
    keep = valid & (uni[2 * n:3 * n] < p_keep)
    x = r * f32(1 / 45.0)
    inten = refl * (f32(0.75) + f32(0.25) * cos) / (f32(1.0) + x * x * x)
    inten *= f32(1.0) + (uni[3 * n:] - f32(0.5)) * f32(sen.intensity_noise * 12**0.5)
    inten -= f32(sen.intensity_offset)
    dirs4 = np.zeros((n, 4), np.float32)
    dirs4[:, :3] = lidar.dirs
    pts = dirs4 * r[:, None]
    q = np.clip(inten, 0.0, 0.99)
    q *= f32(100)
    np.rint(q, out=q)
    q /= f32(100)
    pts[:, 3] = q
    return pts.compress(keep, axis=0), counts
