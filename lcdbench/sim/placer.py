"""Placement bookkeeping for world generation: a raster of the built-up area that keeps roads
clear and solids apart, and the growing lists of boxes and cylinders."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt

from .trajectory import arclength, densify, headings, resample
from .world import MAT_SOLID, World

FREE, SOLID, CAR, THIN, SIDEWALK = 0, 1, 2, 3, 4


@dataclass(frozen=True)
class Part:
    """One box or cylinder of an object, in the street-side frame of the object.

    u, v: offset from the object's anchor along the street and away from it (rotated with
    the object), h0/h1: bottom/top above the ground (h0 <= 0 sinks the part into the ground),
    kind: "box" (hu, hv half extents) or "cyl" (radius hu). check: whether its footprint must be
    free (of the classes `allow`, at least `dmin` from every street centre line; None: the
    object's); mark: whether it claims its footprint.
    """

    kind: str
    u: float
    v: float
    hu: float
    hv: float
    h0: float
    h1: float
    refl: float
    check: bool = True
    mark: bool = True
    allow: tuple[int, ...] | None = None
    dmin: float | None = None
    mat: int = MAT_SOLID


class StreetSide:
    """One side of a street polyline: maps (s along, v outwards) to world coordinates."""

    def __init__(self, polyline: np.ndarray, side: int) -> None:
        self.path = resample(densify(polyline, 1.0), 1.0) if len(polyline) > 2 else densify(polyline, 1.0)
        self.s = arclength(self.path)
        self.h = headings(self.path)
        self.side = side  # +1: left of the direction of travel, -1: right

    @property
    def length(self) -> float:
        """Length of the street in metres."""
        return float(self.s[-1])

    def frame(self, s: float) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
        """Point, heading, unit tangent and unit outward normal at arc length s."""
        p = np.array([np.interp(s, self.s, self.path[:, 0]), np.interp(s, self.s, self.path[:, 1])])
        h = float(np.interp(s, self.s, self.h))
        t = np.array([np.cos(h), np.sin(h)])
        n = self.side * np.array([-t[1], t[0]])
        return p, h, t, n


class Placer:
    """Collects world primitives; rejects any whose footprint touches a road or another solid."""

    def __init__(self, streets: list[np.ndarray], plane: np.ndarray, res: float, margin: float) -> None:
        pts = np.concatenate([densify(s, res * 0.5) for s in streets])
        self.origin = pts.min(axis=0) - margin
        self.res = res
        shape = tuple(int(v) for v in np.ceil((pts.max(axis=0) + margin - self.origin) / res))
        centre = np.ones(shape, dtype=bool)
        idx = ((pts - self.origin) / res).astype(np.int64)
        centre[idx[:, 0], idx[:, 1]] = False
        #: Distance of each cell to the nearest street centre line (m).
        self.dist = distance_transform_edt(centre, sampling=res).astype(np.float32)
        self.occ = np.zeros(shape, dtype=np.uint8)
        self._luts: dict[tuple[int, ...], np.ndarray] = {}
        self.plane = np.asarray(plane, dtype=np.float64)
        self.boxes: list[tuple] = []
        self.cyls: list[tuple] = []
        self.slots: list[tuple] = []

    # -- footprints -----------------------------------------------------------------------
    def _cells(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        i = np.floor((x - self.origin[0]) / self.res).astype(np.int64)
        j = np.floor((y - self.origin[1]) / self.res).astype(np.int64)
        if i.min() < 0 or j.min() < 0 or i.max() >= self.occ.shape[0] or j.max() >= self.occ.shape[1]:
            return None
        return i, j

    def rect_cells(self, cx: float, cy: float, yaw: float, hx: float, hy: float, shrink: float = 0.0):
        """Raster cells under an oriented rectangle (shrunk by `shrink` on every side), or None
        when it leaves the raster."""
        hx, hy = max(hx - shrink, 0.05), max(hy - shrink, 0.05)
        step = self.res * 0.7
        nu, nv = int(np.ceil(2 * hx / step)) + 1, int(np.ceil(2 * hy / step)) + 1
        u = (np.arange(nu) * (2 * hx / (nu - 1)) - hx)[:, None]
        v = (np.arange(nv) * (2 * hy / (nv - 1)) - hy)[None, :]
        c, s = np.cos(yaw), np.sin(yaw)
        return self._cells((cx + c * u - s * v).ravel(), (cy + s * u + c * v).ravel())

    def disc_cells(self, cx: float, cy: float, r: float):
        """Raster cells under a disc, or None when it leaves the raster."""
        step = self.res * 0.7
        g = np.linspace(-r, r, int(np.ceil(2 * r / step)) + 1)
        uu, vv = np.meshgrid(g, g, indexing="ij")
        m = uu**2 + vv**2 <= r * r + 1e-9
        if not m.any():
            m[len(g) // 2, len(g) // 2] = True
        return self._cells(cx + uu[m], cy + vv[m])

    def free(self, cells, dmin: float, allow: tuple[int, ...] = (FREE,)) -> bool:
        """Whether all cells are at least dmin from every street (within the raster's
        resolution) and of an allowed class."""
        if cells is None:
            return False
        if self.dist[cells].min() < dmin - self.res:
            return False
        lut = self._luts.get(allow)
        if lut is None:
            lut = self._luts[allow] = np.isin(np.arange(256), allow)
        return bool(lut[self.occ[cells]].all())

    def mark(self, cells, code: int) -> None:
        """Claim cells for one class."""
        if cells is not None:
            self.occ[cells] = code

    # -- primitives -----------------------------------------------------------------------
    def ground_z(self, x: float, y: float) -> float:
        """Ground height at (x, y)."""
        gx, gy, c = self.plane
        return float(gx * x + gy * y + c)

    def add_box(self, cx: float, cy: float, yaw: float, hx: float, hy: float, h0: float, h1: float, refl: float,
                mat: int = MAT_SOLID) -> None:
        """A box from h0 to h1 above the ground at its centre; h0 <= 0 sinks it below its lowest corner."""
        gz = self.ground_z(cx, cy)
        if h0 <= 0:
            dz = abs(self.plane[0]) * (abs(np.cos(yaw)) * hx + abs(np.sin(yaw)) * hy) + abs(self.plane[1]) * (
                abs(np.sin(yaw)) * hx + abs(np.cos(yaw)) * hy)
            z0 = gz - dz - 0.3
        else:
            z0 = gz + h0
        self.boxes.append((cx, cy, yaw, hx, hy, z0, gz + h1, refl, mat))

    def add_cyl(self, cx: float, cy: float, r: float, h0: float, h1: float, refl: float, mat: int = MAT_SOLID) -> None:
        """A vertical cylinder from h0 to h1 above the ground at its axis."""
        gz = self.ground_z(cx, cy)
        z0 = gz - abs(self.plane[0]) * r - abs(self.plane[1]) * r - 0.3 if h0 <= 0 else gz + h0
        self.cyls.append((cx, cy, r, z0, gz + h1, refl, mat))

    def place(self, side: StreetSide, s: float, v0: float, parts: list[Part], dmin: float, code: int,
              allow: tuple[int, ...] = (FREE,), yaw_jitter: float = 0.0,
              slot: tuple[int, float] | None = None) -> bool:
        """Place an object anchored at arc length s, v0 metres out from a street's centre line,
        turned by yaw_jitter: all its parts or none. With slot = (kind, probability) the parts
        only reserve their footprint, and a slot (dynamics.SLOT_COLS) is recorded at the anchor
        for an object that comes and goes."""
        if s < 0 or s > side.length:
            return False
        p, h, t, n = side.frame(s)
        anchor = p + n * v0
        yaw = h + yaw_jitter
        cj, sj = np.cos(yaw_jitter), np.sin(yaw_jitter)
        rot = np.array([[cj, -sj], [sj, cj]])
        placed = []
        for part in parts:
            c = anchor + rot @ (t * part.u + n * part.v)
            if part.kind == "box":
                cells = self.rect_cells(c[0], c[1], yaw, part.hu, part.hv, shrink=self.res) if part.check else None
                mark = self.rect_cells(c[0], c[1], yaw, part.hu, part.hv) if part.mark else None
            else:
                cells = mark = self.disc_cells(c[0], c[1], part.hu)
            if part.check:
                ok = self.free(cells, dmin if part.dmin is None else part.dmin,
                               allow=allow if part.allow is None else part.allow)
                if not ok:
                    return False
            placed.append((part, c, mark))
        if slot is not None:
            self.slots.append((anchor[0], anchor[1], yaw, slot[0], slot[1], self.ground_z(anchor[0], anchor[1])))
        for part, c, mark in placed:
            if part.mark:
                self.mark(mark, code)
            if slot is not None:
                continue
            if part.kind == "box":
                self.add_box(c[0], c[1], yaw, part.hu, part.hv, part.h0, part.h1, part.refl, part.mat)
            else:
                self.add_cyl(c[0], c[1], part.hu, part.h0, part.h1, part.refl, part.mat)
        return True

    def world(self, ground_refl: np.ndarray, relief: np.ndarray | None = None) -> World:
        """The finished world with the given ground reflectance and relief rasters (same shape as dist)."""
        return World(
            boxes=np.array(self.boxes, dtype=np.float64).reshape(-1, 9),
            cylinders=np.array(self.cyls, dtype=np.float64).reshape(-1, 7),
            plane=self.plane.copy(),
            refl_map=ground_refl.astype(np.float32),
            refl_origin=(float(self.origin[0]), float(self.origin[1])),
            refl_res=self.res,
            slots=np.array(self.slots, dtype=np.float64).reshape(-1, 6),
            relief_map=None if relief is None else relief.astype(np.float32),
        )
