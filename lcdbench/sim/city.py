"""What the simulated city is made of: buildings, walls, fences, hedges, trees, shrubs, poles,
signs, bollards and yard clutter placed along the streets, the slots of what comes and goes
(parking spaces, bins, bicycles: dynamics.py), and the ground's reflectance and relief.

Each stretch of street side (80-200 m) gets a character (houses, apartment blocks with
courtyards, commercial, park, walls, industrial), so that places differ from each other.
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.ndimage import gaussian_filter

from .config import CityConfig
from .placer import CAR, FREE, SIDEWALK, SOLID, THIN, Part, Placer, StreetSide
from .dynamics import SLOT_BIKE, SLOT_BIN, SLOT_KERB_CAR, SLOT_LOT_CAR
from .world import MAT_FACADE, MAT_FENCE, MAT_SOLID, MAT_VEGETATION, World

log = logging.getLogger(__name__)

#: Reflectance ranges of the materials (KITTI-like values in 0..1).
REFL = {
    "facade": (0.2, 0.6), "roof": (0.1, 0.35), "glass": (0.02, 0.08), "wall": (0.25, 0.55),
    "leaf": (0.3, 0.6), "trunk": (0.25, 0.45), "pole": (0.35, 0.6), "sign": (0.9, 1.0),
    "car": (0.08, 0.7), "hedge": (0.25, 0.45), "sidewalk": (0.38, 0.45), "fence": (0.1, 0.3),
}
#: Ground reflectance: asphalt, centre line, sidewalk, verge; and the texture amplitude.
GROUND_REFL = {"asphalt": 0.36, "marking": 0.75, "sidewalk": 0.42, "verge": 0.3, "texture": 0.06}
#: Street-side characters and their probabilities.
CHARACTERS = {"houses": 0.36, "apartments": 0.34, "commercial": 0.08, "park": 0.08, "wall": 0.07, "industrial": 0.07}
CHUNK_M = (80.0, 200.0)


def _r(rng: np.random.Generator, mat: str) -> float:
    return float(rng.uniform(*REFL[mat]))


class _City:
    """World generation state: the placer, the config and the random stream."""

    def __init__(self, placer: Placer, conf: CityConfig, rng: np.random.Generator) -> None:
        self.p, self.conf, self.rng = placer, conf, rng
        self.hw, self.sw = conf.road_half_width_m, conf.sidewalk_m
        self.lot = self.hw + self.sw  # where private land starts

    def u(self, a: float, b: float) -> float:
        """A uniform draw in [a, b)."""
        return float(self.rng.uniform(a, b))

    def room(self, side: StreetSide, s: float, reach: float = 40.0) -> float:
        """Depth of private land behind the lot line at s, up to the middle of the block."""
        p, _, _, n = side.frame(s)
        v = self.lot + np.arange(0.5, 2 * reach, 1.0)
        pts = p[None, :] + v[:, None] * n[None, :]
        cells = self.p._cells(pts[:, 0], pts[:, 1])
        if cells is None:  # at the edge of the raster: the city ends
            return reach
        # The middle of the block: where the distance to the nearest street starts to shrink
        # (the street behind comes nearer); a cross street beside the lot keeps it constant.
        d = self.p.dist[cells]
        back = np.flatnonzero(d[2:] - d[:-2] < -1.0)
        mid = v[back[0]] if len(back) else v[-1]
        return float(np.clip(mid - self.lot, 0.0, reach))

    # -- objects --------------------------------------------------------------------------
    def tree(self, side: StreetSide, s: float, v: float, trunk_dmin: float, scale: float = 1.0) -> bool:
        """A trunk with a crown of three stacked cylinders (roughly an ellipsoid)."""
        rt = self.u(0.12, 0.25) * scale
        th = self.u(2.0, 3.5) * scale
        rc = self.u(1.5, 3.5) * scale
        ch = self.u(3.0, 7.0) * scale
        leaf = _r(self.rng, "leaf")
        crown = dict(check=True, mark=False, allow=(FREE, SIDEWALK, THIN, CAR), dmin=self.hw - 1.0, mat=MAT_VEGETATION)
        parts = [
            Part("cyl", 0, 0, rt, rt, 0.0, th + 0.3 * ch, _r(self.rng, "trunk"), allow=(FREE, SIDEWALK)),
            Part("cyl", 0, 0, rc * 0.7, rc, th, th + 0.25 * ch, leaf, **crown),
            Part("cyl", 0, 0, rc, rc, th + 0.25 * ch, th + 0.7 * ch, leaf, **crown),
            Part("cyl", 0, 0, rc * 0.6, rc, th + 0.7 * ch, th + ch, leaf, **crown),
        ]
        return self.p.place(side, s, v, parts, trunk_dmin, THIN)

    def bush(self, side: StreetSide, s: float, v: float) -> bool:
        """A shrub (a short, porous cylinder) on private land."""
        r = self.u(0.5, 1.3)
        return self.p.place(side, s, v, [Part("cyl", 0, 0, r, r, 0.0, self.u(0.6, 1.6), _r(self.rng, "hedge"), mat=MAT_VEGETATION)],
                            self.lot, THIN)

    def car(self, side: StreetSide, s: float, v: float, yaw: float = 0.0, dmin: float | None = None,
            p: float = 0.8, kind: int = SLOT_KERB_CAR) -> bool:
        """A parking space: a slot whose car (any size up to a van's) comes and goes
        (dynamics.py), present with probability p."""
        parts = [Part("box", 0, 0, 2.8, 1.0, 0.28, 2.3, 0.0)]
        yaw += float(self.rng.normal(0, 0.03))
        return self.p.place(side, s, v, parts, self.hw - 2.0 if dmin is None else dmin, CAR, yaw_jitter=yaw,
                            slot=(kind, p))

    def clutter(self, side: StreetSide, s: float, v: float) -> bool:
        """Something low and solid on private land: a shed, a trailer, a bench, a stack of boxes."""
        hu, hv, h = self.u(0.4, 1.5), self.u(0.3, 1.2), self.u(0.5, 2.2)
        return self.p.place(side, s, v, [Part("box", 0, 0, hu, hv, 0.0, h, _r(self.rng, "wall"))], self.lot, THIN,
                            yaw_jitter=self.u(-0.5, 0.5))

    def lamp(self, side: StreetSide, s: float) -> bool:
        """A street lamp by the kerb: pole, arm over the road, lamp head."""
        h = self.u(6.5, 9.0)
        arm = self.u(1.2, 2.2)
        pole = _r(self.rng, "pole")
        parts = [
            Part("cyl", 0, 0, 0.11, 0.11, 0.0, h, pole, allow=(FREE, SIDEWALK)),
            Part("box", 0, -arm / 2, 0.07, arm / 2, h - 0.15, h, pole, check=False, mark=False),
            Part("box", 0, -arm, 0.3, 0.18, h - 0.35, h - 0.1, pole, check=False, mark=False),
        ]
        return self.p.place(side, s, self.hw + 0.45, parts, self.hw + 0.2, THIN)

    def sign(self, side: StreetSide, s: float) -> bool:
        """A traffic sign facing the traffic (retro-reflective plate on a thin pole)."""
        h = self.u(2.3, 3.0)
        parts = [
            Part("cyl", 0, 0, 0.04, 0.04, 0.0, h, _r(self.rng, "pole"), allow=(FREE, SIDEWALK)),
            Part("box", 0.06, 0, 0.02, 0.35, h - 0.7, h, _r(self.rng, "sign"), check=False, mark=False),
        ]
        return self.p.place(side, s, self.hw + 0.35, parts, self.hw + 0.1, THIN)

    def building(self, side: StreetSide, s: float, setback: float, w: float, d: float, h: float,
                 shape: str = "block") -> bool:
        """A building with its front `setback` metres behind the sidewalk, centred at s, no
        deeper than half the block (so that the street behind gets buildings too)."""
        d = min(d, self.room(side, s) - setback)
        if d < 5.0:
            return False
        if shape == "courtyard" and d < 20.0:
            shape = "block"
        v = self.lot + setback + d / 2
        f, roof = _r(self.rng, "facade"), _r(self.rng, "roof")
        parts: list[Part] = []
        if shape == "courtyard":
            t = min(self.u(7.0, 10.0), d / 3, w / 3)
            parts += [
                Part("box", 0, -d / 2 + t / 2, w / 2, t / 2, 0.0, h, f, mat=MAT_FACADE),
                Part("box", -w / 2 + t / 2, 0, t / 2, d / 2 - t, 0.0, h, f, mat=MAT_FACADE),
                Part("box", w / 2 - t / 2, 0, t / 2, d / 2 - t, 0.0, h, f, mat=MAT_FACADE),
            ]
            if self.rng.random() < 0.7:
                parts.append(Part("box", 0, d / 2 - t / 2, w / 2, t / 2, 0.0, h, f, mat=MAT_FACADE))
        elif shape == "L":
            wing = self.u(0.3, 0.5) * w
            sgn = 1 if self.rng.random() < 0.5 else -1
            parts += [
                Part("box", 0, -d / 4, w / 2, d / 4, 0.0, h, f, mat=MAT_FACADE),
                Part("box", sgn * (w / 2 - wing / 2), d / 4, wing / 2, d / 4, 0.0, h * self.u(0.7, 1.0), f, mat=MAT_FACADE),
            ]
        else:
            parts.append(Part("box", 0, 0, w / 2, d / 2, 0.0, h, f, mat=MAT_FACADE if h > 2.8 else 0))
        if shape == "house":  # stepped gable roof along the street
            parts += [
                Part("box", 0, 0, w / 2 - 0.2, d * 0.36, h, h + 1.0, roof, check=False, mark=False),
                Part("box", 0, 0, w / 2 - 0.4, d * 0.18, h + 1.0, h + 1.8, roof, check=False, mark=False),
            ]
        elif shape == "block" and self.rng.random() < 0.25:  # a penthouse or a roof structure
            parts.append(Part("box", self.u(-w / 4, w / 4), 0, w * self.u(0.1, 0.25), d * self.u(0.15, 0.3),
                              h, h + self.u(2.0, 3.5), roof, check=False, mark=False))
        return self.p.place(side, s, v, parts, self.lot + 0.2, SOLID, allow=(FREE, SIDEWALK))

    def wall(self, side: StreetSide, s: float, v: float, length: float, height: float, thick: float, mat: str) -> bool:
        """A wall, fence or hedge parallel to the street."""
        kind = {"hedge": MAT_VEGETATION, "fence": MAT_FENCE}.get(mat, MAT_SOLID)
        return self.p.place(side, s, v, [Part("box", 0, 0, length / 2, thick / 2, 0.0, height, _r(self.rng, mat), mat=kind)],
                            self.lot - 0.3, SOLID, allow=(FREE, SIDEWALK))

    # -- street-side characters -----------------------------------------------------------
    def houses(self, side: StreetSide, s0: float, s1: float) -> None:
        """Detached houses with gable roofs, front fences or hedges, yard trees, garages."""
        s = s0 + self.u(0, 3)
        while s < s1:
            w, d, setback = self.u(8, 13), self.u(8, 12), self.u(1.5, 5)
            gap = self.u(2, 6)
            if not self.building(side, s + w / 2, setback, w, d, self.u(3.0, 5.5), "house"):
                s += 2.0
                continue
            front = self.rng.random()
            if front < 0.3:
                self.wall(side, s + w / 2 + gap / 2, self.lot + 0.5, w + gap - 0.2, self.u(0.8, 1.4), 0.08, "fence")
            elif front < 0.85:
                self.wall(side, s + w / 2 + gap / 2, self.lot + 0.8, w + gap - 0.2, self.u(1.0, 1.7), 0.8, "hedge")
            if setback > 3.5 and self.rng.random() < 0.6:
                self.tree(side, s + self.u(0, w), self.lot + setback / 2 + 0.5, self.lot + 0.5, scale=self.u(0.6, 1.0))
            for _ in range(int(self.rng.integers(1, 6))):  # shrubs in the front yard and the gap
                self.bush(side, s + self.u(-1, w + gap), self.lot + self.u(1.5, max(setback, 2.0)))
            if self.rng.random() < 0.4:  # clutter in the yard: a shed, a trailer, garden furniture
                self.clutter(side, s + self.u(0, w + gap), self.lot + self.u(1.0, max(setback, 1.5)))
            if self.rng.random() < 0.25:
                gw = self.u(3.2, 6.0)
                self.building(side, s + w + gap / 2, setback + self.u(2, 6), gw, self.u(5, 7), self.u(2.3, 3.0))
            s += w + gap

    def apartments(self, side: StreetSide, s0: float, s1: float) -> None:
        """Apartment blocks near the sidewalk, often terraced; courtyards and L-shapes."""
        base_h = self.u(9, 20)
        s = s0 + self.u(0, 2)
        while s < s1:
            if self.rng.random() < 0.25:
                w, d, shape = self.u(24, 40), self.u(22, 34), "courtyard"
            else:
                w, d, shape = self.u(14, 36), self.u(10, 16), "L" if self.rng.random() < 0.2 else "block"
            setback = self.u(0.0, 2.5)
            h = base_h * self.u(0.7, 1.3)
            if not self.building(side, s + w / 2, setback, w, d, h, shape):
                s += 2.0
                continue
            if setback > 1.2 and self.rng.random() < 0.5:  # planting in front
                for _ in range(int(self.rng.integers(1, 5))):
                    self.bush(side, s + self.u(0, w), self.lot + self.u(0.6, setback))
            gap = self.u(0.0, 0.6) if self.rng.random() < 0.65 else self.u(4, 15)
            if gap > 6 and self.rng.random() < 0.5:
                self.tree(side, s + w + gap / 2, self.lot + self.u(3, 8), self.lot + 0.5)
            s += w + gap

    def commercial(self, side: StreetSide, s0: float, s1: float) -> None:
        """Low, wide buildings set back behind parking lots."""
        s = s0 + self.u(0, 4)
        while s < s1:
            w, d, setback = self.u(20, 45), self.u(15, 30), self.u(8, 16)
            if not self.building(side, s + w / 2, setback, w, d, self.u(4, 8)):
                s += 3.0
                continue
            # A parking lot in front: cars perpendicular to the street.
            row_v = self.lot + 1.0 + 2.6
            k = s + 1.5
            while k < s + w - 1.5 and setback > 7:
                self.car(side, k, row_v, yaw=np.pi / 2, dmin=self.lot, p=0.55, kind=SLOT_LOT_CAR)
                k += self.u(2.5, 3.0)
            if self.rng.random() < 0.5:
                self.lamp(side, s + w / 2)
            s += w + self.u(3, 15)

    def park(self, side: StreetSide, s0: float, s1: float) -> None:
        """Trees and shrubs scattered over open ground, sometimes fenced."""
        depth = self.u(20, 40)
        n = int((s1 - s0) * depth / self.u(60, 150))
        if self.rng.random() < 0.4:
            self.wall(side, (s0 + s1) / 2, self.lot + 0.4, s1 - s0, self.u(0.8, 1.3), 0.08, "fence")
        for _ in range(n):
            s, v = self.u(s0, s1), self.lot + self.u(1.5, depth)
            if self.rng.random() < 0.55:
                self.tree(side, s, v, self.lot + 0.8, scale=self.u(0.7, 1.3))
            else:
                self.bush(side, s, v)

    def wall_side(self, side: StreetSide, s0: float, s1: float) -> None:
        """A long wall along the sidewalk with trees (and sometimes buildings) behind."""
        h, thick, mat = self.u(1.8, 3.0), self.u(0.2, 0.4), "wall"
        s = s0
        while s < s1:
            ln = min(self.u(8, 25), s1 - s)
            if ln > 2:
                self.wall(side, s + ln / 2, self.lot + 0.3, ln, h, thick, mat)
            s += ln + (self.u(1, 4) if self.rng.random() < 0.3 else 0.0)
        s = s0 + self.u(0, 5)
        while s < s1:
            self.tree(side, s, self.lot + self.u(3, 8), self.lot + 1.0)
            s += self.u(5, 10)
        if self.rng.random() < 0.5:
            self.apartments(side, s0, s1)  # buildings further back

    def industrial(self, side: StreetSide, s0: float, s1: float) -> None:
        """Large halls behind a fence, containers in the yards."""
        s = s0 + self.u(0, 4)
        self.wall(side, (s0 + s1) / 2, self.lot + 0.4, s1 - s0, 2.0, 0.06, "fence")
        while s < s1:
            w, d, setback = self.u(30, 60), self.u(20, 40), self.u(6, 15)
            if not self.building(side, s + w / 2, setback, w, d, self.u(6, 13)):
                s += 3.0
                continue
            if self.rng.random() < 0.5:  # containers in the yard
                self.building(side, s + self.u(0, w), self.u(1.5, 3.0), 6.1, 2.45, 2.6)
            s += w + self.u(4, 12)

    # -- street furniture -----------------------------------------------------------------
    def sidewalk(self, side: StreetSide, s0: float, s1: float) -> None:
        """The raised sidewalk (kerb), in 6 m slabs that follow the slope."""
        s = s0
        while s < s1:
            ln = min(6.0, s1 - s)
            if ln > 1.0:
                self.p.place(side, s + ln / 2, self.hw + self.sw / 2,
                             [Part("box", 0, 0, ln / 2, self.sw / 2, 0.0, 0.13, _r(self.rng, "sidewalk"))],
                             self.hw + 0.3, SIDEWALK)
            s += ln

    def furniture(self, side: StreetSide, s0: float, s1: float, lamps: bool) -> None:
        """Street trees, lamps, a sign and parked cars along one side of a street."""
        if self.rng.random() < 0.65:  # a row of street trees
            s = s0 + self.u(2, 6)
            while s < s1:
                self.tree(side, s, self.hw + 1.0, self.hw + 0.5)
                s += self.u(7, 13)
        if lamps:
            s = s0 + self.u(3, 15)
            while s < s1:
                self.lamp(side, s)
                s += self.u(25, 40)
        if self.rng.random() < 0.3:
            self.sign(side, s0 + self.u(0, 3))
        if self.rng.random() < 0.5:  # bins and bicycles at the back of the sidewalk (they come and go)
            for _ in range(int(self.rng.integers(1, 5))):
                bike = self.rng.random() < 0.35
                hu, hv = (0.9, 0.35) if bike else (0.35, 0.35)
                self.p.place(side, self.u(s0, s1), self.lot - 0.4, [Part("box", 0, 0, hu, hv, 0.0, 1.2, 0.0)],
                             self.hw + 0.5, THIN, allow=(FREE, SIDEWALK),
                             slot=(SLOT_BIKE, 0.5) if bike else (SLOT_BIN, 0.75))
        if self.rng.random() < 0.3:  # bollards
            for _ in range(int(self.rng.integers(2, 6))):
                self.p.place(side, self.u(s0, s1), self.hw + 0.35,
                             [Part("cyl", 0, 0, 0.08, 0.08, 0.0, self.u(0.8, 1.0), _r(self.rng, "pole"))],
                             self.hw + 0.2, THIN, allow=(FREE, SIDEWALK))
        if self.rng.random() < 0.8:  # parked cars along the kerb
            s = s0 + self.u(3, 6)
            dense = self.u(0.6, 0.95)
            while s < s1 - 3:
                slot = self.u(5.5, 7.0)
                self.car(side, s + slot / 2, self.hw - 1.05, p=dense)
                s += slot


def _chunks(rng: np.random.Generator, s0: float, s1: float) -> list[tuple[float, float]]:
    out, s = [], s0
    while s < s1 - 1e-6:
        ln = float(rng.uniform(*CHUNK_M))
        if s1 - (s + ln) < CHUNK_M[0] / 2:
            ln = s1 - s
        out.append((s, s + ln))
        s += ln
    return out


def build_world(streets: list[np.ndarray], plane: np.ndarray, conf: CityConfig, rng: np.random.Generator,
                trim_ends: bool = True, markings: bool = True) -> World:
    """A world furnished along `streets` (polylines, (m, 2)) on the ground plane (gx, gy, c).

    Nothing is placed within `road_half_width_m` of any street centre line except parked cars
    by the kerb, which keep clear of the lanes. trim_ends keeps lots and furniture off the
    last metres of each street (the crossings of a grid).
    """
    placer = Placer(streets, plane, conf.raster_m, margin=90.0)
    city = _City(placer, conf, rng)
    sides = [StreetSide(st, sd) for st in streets for sd in (1, -1)]
    end = city.lot + 0.5 if trim_ends else 0.0
    span = [(end, side.length - end) for side in sides]
    for side in sides:
        city.sidewalk(side, 0.0, side.length)
    names, probs = list(CHARACTERS), np.array(list(CHARACTERS.values()))
    for side, (a, b) in zip(sides, span):
        for c0, c1 in _chunks(rng, a, b):
            ch = names[int(rng.choice(len(names), p=probs / probs.sum()))]
            getattr(city, "wall_side" if ch == "wall" else ch)(side, c0, c1)
    lamp_side = rng.choice([1, -1], size=len(streets))
    for k, (side, (a, b)) in enumerate(zip(sides, span)):
        for c0, c1 in _chunks(rng, a, b):
            city.furniture(side, c0 + 2.0, c1 - 2.0, lamps=side.side == lamp_side[k // 2])
    world = placer.world(_ground_reflectance(placer, conf, rng, markings), _ground_relief(placer, conf, rng))
    log.info("simulated world: %s", world.summary())
    return world


def _ground_reflectance(placer: Placer, conf: CityConfig, rng: np.random.Generator, markings: bool) -> np.ndarray:
    d = placer.dist
    hw, sw = conf.road_half_width_m, conf.sidewalk_m
    g = GROUND_REFL
    out = np.where(d < hw, g["asphalt"], np.where(d < hw + sw, g["sidewalk"], g["verge"])).astype(np.float32)
    if markings:
        out[d < 0.2] = g["marking"]
    tex = gaussian_filter(rng.standard_normal(d.shape).astype(np.float32), 3.0)
    tex *= g["texture"] / max(float(tex.std()), 1e-6)
    return np.clip(out + tex, 0.0, 1.0)


#: Ground relief: road camber (drop at the kerb, m), and the amplitude (m) and correlation length
#: (m) of the unevenness of the road and of the verges.
RELIEF = {"camber": 0.1, "road": (0.06, 4.0), "verge": (0.12, 1.5)}


def _ground_relief(placer: Placer, conf: CityConfig, rng: np.random.Generator) -> np.ndarray:
    d = placer.dist
    hw, sw = conf.road_half_width_m, conf.sidewalk_m
    out = np.where(d < hw, -RELIEF["camber"] * (d / hw) ** 2, 0.0).astype(np.float32)
    for (amp, corr), where in ((RELIEF["road"], d < hw + sw), (RELIEF["verge"], d >= hw + sw)):
        n = gaussian_filter(rng.standard_normal(d.shape).astype(np.float32), corr / placer.res)
        n *= amp / max(float(n.std()), 1e-6)
        out += np.where(where, n, 0.0).astype(np.float32)
    return out
