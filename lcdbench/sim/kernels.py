"""The simulator's per-ray loops after the ray casts, compiled with numba (imported lazily by
LidarSim).

Each loop does the float32 operations of the vectorised numpy formulation in the same order (no
fused multiply-add, no reassociation, constants passed as float32 where numpy would have cast
them), so a seed's scans stay bit for bit those of `sim-11`. The exponential stays a numpy call
(numpy's SIMD expf and libm's may differ in the last bit), so the returns' model is split around
it: `returns_pre` up to the exponent, `returns_post` after it.

- `rays`: the world-frame rays of a pose (origin, rotated beam directions);
- `surface_attrs`: per ray of a cast, the primitive, |cos| of incidence, reflectance (ground:
  from the ground raster at the hit), material and the ground flag;
- `relief`: ground hits moved along their rays onto the relief;
- `box_hits`: the slab test of the moving boxes on the rays of their windows, nearest hit kept;
- `returns_pre` / `returns_post`: range noise, dropout, vegetation depth, facade glass,
  intensity and KITTI's 0.01 steps, and the kept points.
"""

from __future__ import annotations

import numba as nb
import numpy as np

_F0 = np.float32(0.0)
_F1 = np.float32(1.0)


@nb.njit(cache=True, nogil=True)
def rays(dx: np.ndarray, dy: np.ndarray, dz: np.ndarray, rot: np.ndarray, origin: np.ndarray,
         out: np.ndarray) -> None:  # pragma: no cover - compiled
    """out (n, 6): origin, then rot @ d for every beam direction d."""
    for i in range(dx.shape[0]):
        out[i, 0] = origin[0]
        out[i, 1] = origin[1]
        out[i, 2] = origin[2]
        for k in range(3):
            out[i, 3 + k] = dx[i] * rot[k, 0] + dy[i] * rot[k, 1] + dz[i] * rot[k, 2]


@nb.njit(cache=True, nogil=True)
def _cell(x, y, raster, refl_o, refl_inv):  # pragma: no cover - compiled
    """The ground raster's value at (x, y) (cells truncated, clipped to the raster)."""
    h, w = raster.shape
    i = min(max(np.int32((x - refl_o[0]) * refl_inv), 0), h - 1)
    j = min(max(np.int32((y - refl_o[1]) * refl_inv), 0), w - 1)
    return raster[i, j]


@nb.njit(cache=True, nogil=True)
def surface_attrs(t_hit: np.ndarray, gid: np.ndarray, pid: np.ndarray, normals: np.ndarray, ray: np.ndarray,
                  objects_id: int, ground_id: int, tri_refl: np.ndarray, tri_mat: np.ndarray, refl_map: np.ndarray,
                  refl_o: np.ndarray, refl_inv: np.float32, prim: np.ndarray, cos: np.ndarray, refl: np.ndarray,
                  mat: np.ndarray, ground: np.ndarray) -> None:  # pragma: no cover - compiled
    """Attributes of the surface each ray of a cast (ray: (n, 6) origins and directions) hit."""
    none = tri_refl.shape[0] - 1
    for i in range(t_hit.shape[0]):
        p = np.int64(pid[i]) if gid[i] == objects_id else none
        p = min(p, none)
        prim[i] = p
        c = _F0 + normals[i, 0] * ray[i, 3]
        c = c + normals[i, 1] * ray[i, 4]
        c = c + normals[i, 2] * ray[i, 5]
        cos[i] = abs(c)
        mat[i] = tri_mat[p]
        g = gid[i] == ground_id
        ground[i] = g
        if g:
            x = ray[i, 0] + ray[i, 3] * t_hit[i]
            y = ray[i, 1] + ray[i, 4] * t_hit[i]
            refl[i] = _cell(x, y, refl_map, refl_o, refl_inv)
        else:
            refl[i] = tri_refl[p]


@nb.njit(cache=True, nogil=True)
def relief(t: np.ndarray, ground: np.ndarray, o: np.ndarray, d: np.ndarray, relief_map: np.ndarray,
           refl_o: np.ndarray, refl_inv: np.float32, normal: np.ndarray, dn_max: np.float32,
           max_shift: np.float32) -> None:  # pragma: no cover - compiled
    """t of every finite ground hit moves by h / min(d . n, dn_max), clipped to +-max_shift."""
    nx, ny, nz = normal[0], normal[1], normal[2]
    for k in range(t.shape[0]):
        if not (ground[k] and np.isfinite(t[k])):
            continue
        x = o[0] + d[k, 0] * t[k]
        y = o[1] + d[k, 1] * t[k]
        dn = d[k, 0] * nx + d[k, 1] * ny + d[k, 2] * nz
        s = _cell(x, y, relief_map, refl_o, refl_inv) / min(dn, dn_max)
        s = min(max(s, -max_shift), max_shift)
        t[k] += s


@nb.njit(cache=True, nogil=True)
def box_hits(b0: np.ndarray, nbeam: np.ndarray, a0: np.ndarray, ncol: np.ndarray, n_azimuth: int,
             dmin: np.ndarray, par: np.ndarray, box_refl: np.ndarray, d: np.ndarray, t_limit: np.ndarray,
             use_limit: bool, t_best: np.ndarray, cos_best: np.ndarray,
             refl_best: np.ndarray) -> None:  # pragma: no cover - compiled
    """Slab test of each box (par: its slab bounds relative to the origin and its turn, float32)
    on the rays of its window (beams b0.. b0 + nbeam, columns a0.. a0 + ncol, wrapping), the
    nearest hit of each ray kept (of equal ones, the last box)."""
    tiny = np.float32(1e-12)
    for k in range(b0.shape[0]):
        lim = np.float32(dmin[k])
        p = par[k]
        for bi in range(nbeam[k]):
            beam = b0[k] + bi
            for q in range(ncol[k]):
                r = beam * n_azimuth + (a0[k] + q) % n_azimuth
                if use_limit and not (t_limit[r] > lim):
                    continue
                dx, dy, dz = d[r, 0], d[r, 1], d[r, 2]
                ldx = p[6] * dx + p[7] * dy
                ldy = p[6] * dy - p[7] * dx
                tmin = np.float32(-np.inf)
                tmax = np.float32(np.inf)
                c = _F0
                for a in range(3):
                    ld = ldx if a == 0 else (ldy if a == 1 else dz)
                    inv = _F1 / (tiny if abs(ld) < tiny else ld)
                    ta = p[2 * a] * inv
                    tb = p[2 * a + 1] * inv
                    t1 = min(ta, tb)
                    if t1 > tmin:
                        tmin = t1
                        c = abs(ld)
                    tmax = min(tmax, max(ta, tb))
                if tmax >= tmin and tmin > 0 and tmin <= t_best[r]:
                    t_best[r] = tmin
                    cos_best[r] = c
                    refl_best[r] = box_refl[k]


@nb.njit(cache=True, nogil=True)
def returns_pre(t: np.ndarray, refl: np.ndarray, cos: np.ndarray, uni: np.ndarray, c: np.ndarray, valid: np.ndarray,
                r_out: np.ndarray, noise_out: np.ndarray, arg_out: np.ndarray) -> None:  # pragma: no cover - compiled
    """Validity, the noisy range and the exponent -snr_gain * snr of the keep probability; t is
    set to 1 where it is not valid (as the facade test of returns_post reads it).
    c: max_range, min_range, sqrt(6), range_noise, -snr_gain (float32)."""
    n = t.shape[0]
    for i in range(n):
        ti = t[i]
        v = (ti <= c[0]) and (ti >= c[1])
        valid[i] = v
        if not v:
            t[i] = _F1
            ti = _F1
        nz = uni[i] + uni[n + i]
        nz -= _F1
        nz *= c[2]
        noise_out[i] = nz
        r = ti + nz * c[3]
        r_out[i] = r
        inv = np.float32(50.0) / r
        arg_out[i] = c[4] * (refl[i] * cos[i] * inv * inv)


@nb.njit(cache=True, nogil=True)
def returns_post(t: np.ndarray, r: np.ndarray, noise: np.ndarray, e: np.ndarray, refl: np.ndarray, cos: np.ndarray,
                 mat: np.ndarray, prim: np.ndarray, valid: np.ndarray, uni: np.ndarray, o: np.ndarray, d: np.ndarray,
                 tri_axis: np.ndarray, plane: np.ndarray, dirs: np.ndarray, c: np.ndarray, mat_vegetation: int,
                 mat_facade: int, pts: np.ndarray) -> int:  # pragma: no cover - compiled
    """Fills pts (n, 4) with the kept points in order and returns how many; e = exp(arg) of
    returns_pre. c: 1 - dropout, 1 / soft_range, vegetation_depth, 1 / floor, 1 / bay,
    glass_keep, intensity_noise * sqrt(12), intensity_offset (float32)."""
    n = t.shape[0]
    m = 0
    for i in range(n):
        ri = r[i]
        pk = c[0] * (_F1 - e[i])
        x = ri * c[1]
        x *= x
        x *= x
        pk /= _F1 + x * x
        if mat[i] == mat_vegetation:
            ri += abs(noise[i]) * c[2]
        rf = refl[i]
        if mat[i] == mat_facade and valid[i]:
            ti = t[i]
            hx = o[0] + d[i, 0] * ti
            hy = o[1] + d[i, 1] * ti
            hz = o[2] + d[i, 2] * ti - (plane[0] * hx + plane[1] * hy + plane[2])
            ax0 = tri_axis[prim[i], 0]
            ax1 = tri_axis[prim[i], 1]
            along = hx * ax0 + hy * ax1
            fz = np.mod(hz * c[3], _F1)
            fu = np.mod(along * c[4], _F1)
            if (fz > np.float32(0.35)) and (fz < np.float32(0.85)) and (fu > np.float32(0.2)) \
                    and (fu < np.float32(0.8)) and (hz > _F1):
                pk *= c[5]
                rf *= np.float32(0.3)
        if not (valid[i] and uni[2 * n + i] < pk):
            continue
        x = ri * np.float32(1 / 45.0)
        inten = rf * (np.float32(0.75) + np.float32(0.25) * cos[i]) / (_F1 + x * x * x)
        inten *= _F1 + (uni[3 * n + i] - np.float32(0.5)) * c[6]
        inten -= c[7]
        q = min(max(inten, _F0), np.float32(0.99))
        q *= np.float32(100)
        q = np.rint(q)
        q /= np.float32(100)
        pts[m, 0] = dirs[i, 0] * ri
        pts[m, 1] = dirs[i, 1] * ri
        pts[m, 2] = dirs[i, 2] * ri
        pts[m, 3] = q
        m += 1
    return m
