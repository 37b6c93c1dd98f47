"""Building a scenario's Dynamics (dynamics.py): traffic routes in their lanes, pedestrians'
stretches of sidewalk, and the states of the world's slots, all drawn from one random stream.

Movers are kept from ever driving into the ego car: a candidate whose path comes too close to the
ego at the same time (the ego's trajectory is known up front) is dropped before anything is cast.
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.ndimage import gaussian_filter1d

from .config import CityConfig
from .dynamics import PATH_STEP_M, Dynamics, car_shapes, clear_of_ego, pack_paths, slot_states
from .trajectory import arclength, densify, headings, resample
from .world import World

log = logging.getLogger(__name__)

#: Traffic: one candidate car per this many metres of street (before dropping those that would
#: meet the ego car), at these speeds, this far right of the centre line.
MOVER_EVERY_M = 45.0
MOVER_SPEED_MPS = (5.0, 11.0)
MOVER_LANE_M = (1.7, 2.1)
#: Pedestrians: one per this many metres of street, walking these stretches at these speeds.
PED_EVERY_M = 160.0
PED_STRETCH_M = (15.0, 60.0)
PED_SPEED_MPS = (0.8, 1.6)


def lane_path(centre: np.ndarray, offset_m: float, radius_m: float = 9.0) -> np.ndarray:
    """Rows x, y, heading PATH_STEP_M apart along a centre line, corners rounded, offset_m to
    the right of it."""
    path = resample(densify(centre), PATH_STEP_M)
    if len(path) > 4:
        sig = radius_m / PATH_STEP_M * 0.8
        path = resample(np.stack([gaussian_filter1d(path[:, k], sig, mode="nearest") for k in (0, 1)], axis=1),
                        PATH_STEP_M)
    h = headings(path)
    xy = resample(path + np.stack([np.sin(h), -np.cos(h)], axis=1) * offset_m, PATH_STEP_M)
    return np.column_stack([xy, headings(xy)])


def build_dynamics(world: World, traffic_routes: list[np.ndarray], streets: list[np.ndarray], ego_poses: np.ndarray,
                   times: np.ndarray, conf: CityConfig, rng: np.random.Generator) -> Dynamics:
    """The Dynamics of a scenario: movers along `traffic_routes` (centre-line polylines, driven
    forwards), pedestrians on the sidewalks of `streets`, the world's slots over the ego's
    `times` (the full sequence's, so that a prefix sees the same world)."""
    ego_xy = ego_poses[:, :2, 3]
    ego_yaw = np.arctan2(ego_poses[:, 1, 0], ego_poses[:, 0, 0])
    duration = float(times[-1]) if len(times) else 0.0
    period, phase, state = slot_states(world.slots, duration, rng)

    total = float(sum(arclength(np.asarray(s, np.float64))[-1] for s in streets))
    movers, s0s, speeds = [], [], []
    for route in traffic_routes:
        path = lane_path(route, float(rng.uniform(*MOVER_LANE_M)))
        length = (len(path) - 1) * PATH_STEP_M
        if length < 20.0:
            continue
        s0, v = float(rng.uniform(0.0, max(length - 20.0, 0.0))), float(rng.uniform(*MOVER_SPEED_MPS))
        if clear_of_ego(path, s0, v, ego_xy, ego_yaw, times):
            movers.append(path)
            s0s.append(s0)
            speeds.append(v)
    shapes = car_shapes(rng, len(movers))

    peds, ped_s0, ped_v = [], [], []
    n_ped = int(rng.poisson(total / PED_EVERY_M)) if total > 0 else 0
    lengths = np.array([arclength(np.asarray(s, np.float64))[-1] for s in streets])
    for _ in range(n_ped):
        k = int(rng.choice(len(streets), p=lengths / lengths.sum()))
        stretch = float(rng.uniform(*PED_STRETCH_M))
        a = float(rng.uniform(0.0, max(lengths[k] - stretch, 0.0)))
        side = float(rng.choice([-1.0, 1.0]))
        centre = resample(densify(np.asarray(streets[k], np.float64)), PATH_STEP_M)
        s = arclength(centre)
        sel = (s >= a) & (s <= a + stretch)
        if sel.sum() < 4:
            continue
        h = headings(centre)[sel]
        off = side * (conf.road_half_width_m + float(rng.uniform(0.4, 1.6)))
        xy = centre[sel] + np.stack([-np.sin(h), np.cos(h)], axis=1) * off
        gz = world.ground_z(xy[:, 0], xy[:, 1])
        peds.append(np.column_stack([xy, h, gz]))
        lens = (len(xy) - 1) * PATH_STEP_M
        ped_s0.append(float(rng.uniform(0.0, 2 * lens)))
        ped_v.append(float(rng.uniform(*PED_SPEED_MPS)))
    ped_shape = np.column_stack([rng.uniform(0.4, 0.55, len(peds)), rng.uniform(1.55, 1.9, len(peds)),
                                 rng.uniform(0.1, 0.45, len(peds))]) if peds else np.zeros((0, 3))

    mp, ms, ml = pack_paths(movers)
    pp, ps, pl = pack_paths(peds)
    dyn = Dynamics(
        slots=world.slots, slot_period=period, slot_phase=phase, slot_state=state,
        mover_path=mp, mover_start=ms, mover_len=ml, mover_s0=np.array(s0s), mover_speed=np.array(speeds),
        mover_shape=shapes, ped_path=pp.reshape(-1, 4), ped_start=ps, ped_len=pl, ped_s0=np.array(ped_s0),
        ped_speed=np.array(ped_v), ped_shape=ped_shape, plane=np.asarray(world.plane, np.float64),
    )
    log.info("simulated dynamics: %s (%d of %d candidate cars kept clear of the ego)", dyn.summary(),
             len(movers), len(traffic_routes))
    return dyn


def traffic_count(streets: list[np.ndarray]) -> int:
    """How many candidate movers a city of these streets gets."""
    total = float(sum(arclength(np.asarray(s, np.float64))[-1] for s in streets))
    return max(2, int(round(total / MOVER_EVERY_M)))
