"""What changes in the simulated world with time (SIMULATED): parked cars that come and go, small
objects (bins, bicycles) that move between visits, traffic driving along the lanes, pedestrians
walking the sidewalks.

Everything is a z-up box (world.BOX_COLS) so that the sensor can cast it analytically and the
oracle can check it. Everything is a function of time alone, drawn once per scenario:

- slots (parking spaces, spots by the kerb for bins and bicycles) change state at epochs: slot m
  has a period L_m and a phase; during epoch k = floor((t + phase_m) / L_m) it holds an object or
  not (probability p_m), with that epoch's size, offset and turn;
- a mover (a car) drives along its lane path at its own constant speed, starting s0 metres in;
  past the path's end it has left the city;
- a pedestrian walks to and fro along a stretch of sidewalk.

So a frame's objects follow from its time alone (random access gives the same scans), an object's
position at t + dt follows from t, and a revisit meets a changed street.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .world import MAT_SOLID

#: Slot kinds (column "kind" of Dynamics.slots).
SLOT_KERB_CAR, SLOT_LOT_CAR, SLOT_BIN, SLOT_BIKE = 0, 1, 2, 3
#: Columns of Dynamics.slots.
SLOT_COLS = ("cx", "cy", "yaw", "kind", "p", "gz")
#: Epoch length (s) of slots holding cars and of slots holding small objects.
CAR_EPOCH_S = (30.0, 200.0)
SMALL_EPOCH_S = (20.0, 120.0)
#: Per-epoch state columns: present, length, width, body height, top, van, paint, cabin
#: reflectance, offset along, offset across, turn.
_STATE = ("present", "ln", "wd", "body", "top", "van", "paint", "glass", "du", "dv", "dyaw")
#: Step of the resampled mover and pedestrian paths (m).
PATH_STEP_M = 0.5
PED_KERB_M = 0.13  # sidewalk height under a pedestrian


@dataclass(frozen=True)
class Dynamics:
    """The time-varying objects of one scenario (see the module doc)."""

    slots: np.ndarray  # (ns, 6) SLOT_COLS
    slot_period: np.ndarray  # (ns,) s
    slot_phase: np.ndarray  # (ns,) s
    slot_state: np.ndarray  # (ns, epochs, len(_STATE))
    mover_path: np.ndarray  # (total, 3) x, y, heading of all mover paths, PATH_STEP_M apart
    mover_start: np.ndarray  # (nm,) first row of each mover's path in mover_path
    mover_len: np.ndarray  # (nm,) rows of each path
    mover_s0: np.ndarray  # (nm,) m along its path at t = 0
    mover_speed: np.ndarray  # (nm,) m/s
    mover_shape: np.ndarray  # (nm, 7) car_shapes() columns
    ped_path: np.ndarray  # (total, 4) x, y, heading, ground z of all sidewalk stretches
    ped_start: np.ndarray
    ped_len: np.ndarray
    ped_s0: np.ndarray
    ped_speed: np.ndarray
    ped_shape: np.ndarray  # (np, 3) shoulder width, height, reflectance
    plane: np.ndarray  # ground (gx, gy, c)

    def summary(self) -> str:
        """A one-line description for logs."""
        return f"{len(self.slots)} slots, {len(self.mover_s0)} moving cars, {len(self.ped_s0)} pedestrians"

    # -- state at time t ------------------------------------------------------------------
    def slot_states(self, t: float, idx: np.ndarray | None = None) -> np.ndarray:
        """Per slot (all, or those in idx): its state row at time t."""
        idx = np.arange(len(self.slots)) if idx is None else np.asarray(idx, np.int64)
        k = np.floor((t + self.slot_phase[idx]) / self.slot_period[idx]).astype(np.int64)
        k = np.clip(k, 0, self.slot_state.shape[1] - 1)
        return self.slot_state[idx, k]

    def slot_present(self, t: float) -> np.ndarray:
        """Whether each slot holds its object at time t (bool, (ns,))."""
        return self.slot_states(t)[:, 0] > 0.5

    def mover_poses(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """x, y, heading (k, 3) of the movers in the city at time t and their indices (k,)."""
        s = self.mover_s0 + self.mover_speed * t
        f = s / PATH_STEP_M
        on = f < self.mover_len - 1
        return _along(self.mover_path, self.mover_start[on], f[on]), np.flatnonzero(on)

    def ped_poses(self, t: float) -> np.ndarray:
        """x, y, heading, ground z (np, 4) of every pedestrian at time t (walking to and fro)."""
        length = (self.ped_len - 1) * PATH_STEP_M
        u = np.mod(self.ped_s0 + self.ped_speed * t, 2 * length)
        back = u > length
        s = np.where(back, 2 * length - u, u)
        out = _along(self.ped_path, self.ped_start, s / PATH_STEP_M)
        out[back, 2] += np.pi
        return out

    # -- boxes ----------------------------------------------------------------------------
    def boxes(self, t: float, centre: np.ndarray | None = None, radius: float = np.inf) -> np.ndarray:
        """The objects present at time t as boxes (k, 9) (world.BOX_COLS), those with a centre
        within `radius` of `centre` (x, y) on the ground plane."""
        out = np.concatenate([self._slot_boxes(t, centre, radius), self._mover_boxes(t), self._ped_boxes(t)])
        if centre is not None and np.isfinite(radius) and len(out):
            out = out[np.hypot(out[:, 0] - centre[0], out[:, 1] - centre[1]) <= radius]
        return out

    def _slot_boxes(self, t: float, centre: np.ndarray | None, radius: float) -> np.ndarray:
        sl = self.slots
        idx = np.arange(len(sl))
        if centre is not None and np.isfinite(radius):
            idx = np.flatnonzero(np.hypot(sl[:, 0] - centre[0], sl[:, 1] - centre[1]) <= radius + 3.0)
        st = self.slot_states(t, idx)
        on = st[:, 0] > 0.5
        idx, st = idx[on], st[on]
        sl = sl[idx]
        yaw = sl[:, 2] + st[:, 10]
        c, s = np.cos(sl[:, 2]), np.sin(sl[:, 2])
        cx = sl[:, 0] + c * st[:, 8] - s * st[:, 9]
        cy = sl[:, 1] + s * st[:, 8] + c * st[:, 9]
        kind, gz = sl[:, 3], sl[:, 5]
        car = (kind == SLOT_KERB_CAR) | (kind == SLOT_LOT_CAR)
        out = [_cars(cx[car], cy[car], yaw[car], gz[car], st[car])]
        b = kind == SLOT_BIN
        out.append(_box(cx[b], cy[b], yaw[b], st[b, 1] / 2, st[b, 2] / 2, gz[b], gz[b] + st[b, 3], st[b, 6]))
        k = kind == SLOT_BIKE  # frame and wheels as one thin slab, handlebar and saddle above
        out.append(_box(cx[k], cy[k], yaw[k], st[k, 1] / 2, np.full(k.sum(), 0.03), gz[k] + 0.05, gz[k] + 0.75, st[k, 6]))
        out.append(_box(cx[k] + np.cos(yaw[k]) * st[k, 1] * 0.35, cy[k] + np.sin(yaw[k]) * st[k, 1] * 0.35, yaw[k],
                        np.full(k.sum(), 0.04), np.full(k.sum(), 0.3), gz[k] + 0.9, gz[k] + 1.0, st[k, 6]))
        return np.concatenate(out)

    def _mover_boxes(self, t: float) -> np.ndarray:
        xyh, idx = self.mover_poses(t)
        sh = self.mover_shape[idx]
        gz = _plane_z(self.plane, xyh[:, 0], xyh[:, 1])
        st = np.zeros((len(idx), len(_STATE)))
        st[:, 1:8] = sh
        return _cars(xyh[:, 0], xyh[:, 1], xyh[:, 2], gz, st)

    def _ped_boxes(self, t: float) -> np.ndarray:
        p = self.ped_poses(t)
        w, h, refl = self.ped_shape[:, 0], self.ped_shape[:, 1], self.ped_shape[:, 2]
        z = p[:, 3] + PED_KERB_M
        legs = _box(p[:, 0], p[:, 1], p[:, 2], np.full(len(p), 0.15), w * 0.35, z, z + 0.48 * h, refl)
        body = _box(p[:, 0], p[:, 1], p[:, 2], np.full(len(p), 0.14), w / 2, z + 0.48 * h, z + h, refl)
        return np.concatenate([legs, body])


def _plane_z(plane: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return plane[0] * x + plane[1] * y + plane[2]


def _along(path: np.ndarray, start: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Rows interpolated at fractional index f along each path starting at row `start`."""
    i = np.floor(f).astype(np.int64)
    w = (f - i)[:, None]
    a, b = path[start + i], path[start + i + 1]
    out = a * (1 - w) + b * w
    out[:, 2] = a[:, 2] + w[:, 0] * np.angle(np.exp(1j * (b[:, 2] - a[:, 2])))  # heading: shortest way
    return out


def _box(cx, cy, yaw, hx, hy, z0, z1, refl, mat: int = MAT_SOLID) -> np.ndarray:
    n = len(np.atleast_1d(cx))
    out = np.empty((n, 9))
    for k, v in enumerate((cx, cy, yaw, hx, hy, z0, z1, refl, mat)):
        out[:, k] = v
    return out


def _cars(cx, cy, yaw, gz, st) -> np.ndarray:
    """A car per row: body on the wheels' clearance and a cabin (glass) or a van's box (paint)."""
    ln, wd, body, top, van, paint, glass = (st[:, k] for k in range(1, 8))
    is_van = van > 0.5
    u = np.where(is_van, 0.1, -0.06) * ln
    c, s = np.cos(yaw), np.sin(yaw)
    bodies = _box(cx, cy, yaw, ln / 2, wd / 2, gz + 0.28, gz + 0.28 + body, paint)
    cabins = _box(cx + c * u, cy + s * u, yaw, np.where(is_van, 0.4, 0.27) * ln, wd / 2 - np.where(is_van, 0.04, 0.1),
                  gz + 0.28 + body, gz + top, np.where(is_van, paint, glass))
    return np.concatenate([bodies, cabins])


def car_shapes(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 7) length, width, body height, top, van flag, paint and glass reflectance of random
    cars (15% vans), as the city's parked cars."""
    van = rng.random(n) < 0.15
    ln = np.where(van, rng.uniform(4.8, 5.6, n), rng.uniform(3.9, 4.8, n))
    wd = np.where(van, rng.uniform(1.8, 2.0, n), rng.uniform(1.68, 1.88, n))
    body = rng.uniform(0.65, 0.85, n)
    top = np.where(van, rng.uniform(1.9, 2.3, n), rng.uniform(1.35, 1.6, n))
    return np.stack([ln, wd, body, top, van.astype(float), rng.uniform(0.08, 0.7, n), rng.uniform(0.02, 0.08, n)], axis=1)


def slot_states(slots: np.ndarray, duration_s: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Periods (ns,), phases (ns,) and per-epoch states (ns, epochs, len(_STATE)) of slots over
    [0, duration_s]."""
    ns = len(slots)
    kind = slots[:, 3] if ns else np.zeros(0)
    car = (kind == SLOT_KERB_CAR) | (kind == SLOT_LOT_CAR)
    period = np.where(car, rng.uniform(*CAR_EPOCH_S, ns), rng.uniform(*SMALL_EPOCH_S, ns))
    phase = rng.uniform(0.0, 1.0, ns) * period
    epochs = int(np.ceil((duration_s + SMALL_EPOCH_S[1]) / SMALL_EPOCH_S[0])) + 1
    st = np.zeros((ns, epochs, len(_STATE)))
    st[..., 0] = rng.random((ns, epochs)) < slots[:, 4:5]
    st[..., 1:8] = car_shapes(rng, ns * epochs).reshape(ns, epochs, 7)
    st[..., 8] = rng.uniform(-0.4, 0.4, (ns, epochs)) * np.where(car, 1.0, 0.6)[:, None]
    st[..., 9] = rng.uniform(-0.15, 0.15, (ns, epochs))
    st[..., 10] = rng.normal(0.0, 0.03, (ns, epochs))
    small = ~car
    if small.any():  # bins: 0.4-0.7 m square, 0.8-1.2 m tall; bicycles: 1.6-1.8 m long; turned freely
        m = int(small.sum())
        st[small, :, 1] = rng.uniform(0.4, 0.7, (m, epochs))
        st[small, :, 2] = rng.uniform(0.4, 0.7, (m, epochs))
        st[small, :, 3] = rng.uniform(0.8, 1.2, (m, epochs))
        st[small, :, 6] = rng.uniform(0.2, 0.55, (m, epochs))
        st[small, :, 10] = rng.uniform(-0.6, 0.6, (m, epochs))
        bike = kind == SLOT_BIKE
        st[bike, :, 1] = rng.uniform(1.6, 1.8, (int(bike.sum()), epochs))
    return period, phase, st


def pack_paths(paths: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Concatenated rows, start rows and row counts of paths (each (m, c), PATH_STEP_M apart)."""
    if not paths:
        return np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0, np.int64)
    lens = np.array([len(p) for p in paths], np.int64)
    return np.concatenate(paths), np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64), lens


def clear_of_ego(path: np.ndarray, s0: float, speed: float, ego_xy: np.ndarray, ego_yaw: np.ndarray,
                 times: np.ndarray, along_m: float = 6.5, across_m: float = 2.4) -> bool:
    """Whether a mover (path rows x, y, heading) never comes within along_m ahead/behind and
    across_m beside the ego car at any of its frame times."""
    f = (s0 + speed * times) / PATH_STEP_M
    on = f < len(path) - 1
    if not on.any():
        return True
    p = _along(path, np.zeros(int(on.sum()), np.int64), f[on])
    d = p[:, :2] - ego_xy[on]
    c, s = np.cos(ego_yaw[on]), np.sin(ego_yaw[on])
    along, across = d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c
    return not bool(((np.abs(along) < along_m) & (np.abs(across) < across_m)).any())
