"""Scenarios: a simulated sequence's poses (cheap, computed up front) and the recipe of its world
(built on first use): the procedural city of a sequence id, or a world around a given route."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import partial
from typing import Callable

import numpy as np

from . import config as C
from .dynamics import Dynamics
from .world import World


#: Decimals of the poses in a scenario's identity: 1 µm and 1e-6 of a rotation entry, far above
#: the last-bit differences between machines (~1e-13 m at 1 km) and far below any change of a pose.
POSE_DIGITS = 6


@dataclass(frozen=True)
class Scenario:
    """What a simulated sequence needs: poses, times, how to build its world and what moves in
    it, and the parameters that determine all of them (hashed into identity())."""

    poses: np.ndarray  # (n, 4, 4) sensor-to-world
    times: np.ndarray  # (n,)
    build_world: Callable[[], World]
    world_key: str  # equal keys build equal worlds and equal dynamics
    noise_seed: int
    params: dict
    build_dynamics: Callable[[World], Dynamics]

    def identity(self) -> str:
        """Hash of the simulator version, the parameters and the poses rounded to POSE_DIGITS
        decimals (no scan simulated). The poses come out of float64 trigonometry whose last bits
        differ between CPUs (numpy picks its vectorised kernels by CPU feature): hashed raw,
        the same sequence had another identity on another machine, and every run made there
        looked stale."""
        h = hashlib.sha256()
        h.update(json.dumps({"version": C.SIM_VERSION, **self.params}, sort_keys=True, default=str).encode())
        h.update(np.ascontiguousarray(np.round(self.poses, POSE_DIGITS) + 0.0).tobytes())  # + 0.0: no -0.0
        return "sim-" + h.hexdigest()[:16]


def _build(streets: list[np.ndarray], plane: np.ndarray, conf: C.CityConfig, seed: int, grid: bool) -> World:
    """Build a world (a module-level function so that scenarios pickle)."""
    from .city import build_world

    return build_world(streets, plane, conf, C.rng(C.STREAM_WORLD, seed), trim_ends=grid, markings=grid)


def _dynamics(routes: list[np.ndarray] | int, streets: list[np.ndarray], poses: np.ndarray, times: np.ndarray,
              conf: C.CityConfig, seed: int, world: World) -> Dynamics:
    """Build a scenario's dynamics (module level so that scenarios pickle). routes: the movers'
    centre lines, or a count of movers driving the one street both ways (kept as a count so that
    a long route is not pickled once per mover)."""
    from .traffic import build_dynamics

    if isinstance(routes, int):
        routes = [streets[0] if j % 2 == 0 else streets[0][::-1] for j in range(routes)]
    return build_dynamics(world, routes, streets, poses, times, conf, C.rng(C.STREAM_DYNAMIC, seed))


def _grid_traffic(grid, streets: list[np.ndarray], duration_s: float, rng: np.random.Generator) -> list[np.ndarray]:
    """Centre lines of the candidate movers: random drives through the grid, long enough to
    last the sequence."""
    from .roads import _walk
    from .traffic import MOVER_SPEED_MPS, traffic_count

    out = []
    for _ in range(traffic_count(streets)):
        start = (int(rng.integers(grid.n)), int(rng.integers(grid.n)))
        nodes = _walk(grid, rng, [start], MOVER_SPEED_MPS[1] * duration_s + 150.0, straight=0.6)
        out.append(np.array([grid.pos(v) for v in nodes]))
    return out


def _city_plane(rng: np.random.Generator, conf: C.CityConfig) -> np.ndarray:
    slope = rng.uniform(0.3, 1.0) * conf.max_slope
    a = rng.uniform(-np.pi, np.pi)
    return np.array([slope * np.cos(a), slope * np.sin(a), 0.0])


def procedural(seq: str, frames: int | None = None, spec: C.SeqSpec | None = None,
               conf: C.CityConfig = C.CITY, sensor: C.SensorConfig = C.SENSOR) -> Scenario:
    """Sequence `seq` of the procedural city: the first `frames` frames of its full route
    (spec: its length and revisit style; default: the SEQUENCES table)."""
    from .roads import make_grid, plan_route
    from .trajectory import body_motion, drive, ego_path, poses_on_plane

    spec = spec or C.SEQUENCES[seq]
    n = spec.frames if frames is None else min(int(frames), spec.frames)
    k = C.seq_number(seq)
    city_rng = C.rng(C.STREAM_CITY, k)
    grid = make_grid(city_rng, conf)
    plane = _city_plane(city_rng, conf)
    route_rng = C.rng(C.STREAM_ROUTE, k)
    expected_m = spec.frames / C.RATE_HZ * (conf.speed_mps[0] + conf.speed_mps[1]) / 2
    nodes = plan_route(grid, route_rng, spec.revisit, expected_m)
    path = ego_path(np.array([grid.pos(v) for v in nodes]), conf, route_rng)
    xy, yaw = drive(path, spec.frames, conf, C.rng(C.STREAM_SPEED, k))
    poses = poses_on_plane(xy, yaw, plane, sensor.mount_height_m)
    poses = body_motion(poses, C.rng(C.STREAM_SPEED, k, 1), conf.body_tilt_rad)[:n]
    streets = grid.streets()
    full_times = np.arange(spec.frames) / C.RATE_HZ
    full_poses = poses_on_plane(xy, yaw, plane, sensor.mount_height_m)
    traffic = _grid_traffic(grid, streets, float(full_times[-1]), C.rng(C.STREAM_DYNAMIC, k, 1))
    dyn = partial(_dynamics, traffic, streets, full_poses, full_times, conf, k)

    build = partial(_build, streets, plane, conf, k, True)
    params = {"kind": "procedural", "seq": seq, "spec": vars(spec), "frames": n,
              "city": conf.as_dict(), "sensor": sensor.as_dict()}
    world_key = f"procedural:{seq}:{C.SIM_VERSION}:{json.dumps([vars(spec), conf.as_dict()], sort_keys=True)}"
    return Scenario(poses, np.arange(n) / C.RATE_HZ, build, world_key, k, params, dyn)


def along_route(route_poses: np.ndarray, seq: str = "00", frames: int | None = None,
                times: np.ndarray | None = None, conf: C.CityConfig = C.CITY,
                sensor: C.SensorConfig = C.SENSOR) -> Scenario:
    """A sequence driving along given sensor-to-world poses (z up): a world is built around the
    route with nothing on the road. The poses keep their x, y and heading; height and tilt
    follow a ground plane fitted under the route."""
    from .trajectory import body_motion, densify, fit_ground, poses_on_plane

    route_poses = np.asarray(route_poses, dtype=np.float64)
    n = len(route_poses) if frames is None else min(int(frames), len(route_poses))
    plane = fit_ground(route_poses, sensor.mount_height_m, 3 * conf.max_slope)
    xy = route_poses[:, :2, 3]
    yaw = np.arctan2(route_poses[:, 1, 0], route_poses[:, 0, 0])
    # The street is the whole route (the world must not depend on `frames`); drop standstills.
    keep = [0]
    for i in range(1, len(xy)):
        if np.linalg.norm(xy[i] - xy[keep[-1]]) >= 1.0:
            keep.append(i)
    street = densify(xy[keep], 1.0) if len(keep) > 1 else np.stack([xy[0], xy[0] + [1.0, 0.0]])
    digest = hashlib.sha256(np.ascontiguousarray(route_poses).tobytes()).hexdigest()[:16]
    k = int(digest[:8], 16)
    poses = poses_on_plane(xy, yaw, plane, sensor.mount_height_m)
    poses = body_motion(poses, C.rng(C.STREAM_SPEED, k, 1), conf.body_tilt_rad)[:n]

    build = partial(_build, [street], plane, conf, k, False)
    clock = ""  # given times set the moving objects' clock: part of the keys
    if times is None:
        times = np.arange(len(route_poses)) / C.RATE_HZ
    else:
        clock = ":" + hashlib.sha256(np.ascontiguousarray(times, dtype=np.float64).tobytes()).hexdigest()[:16]
    from .traffic import traffic_count

    full_poses = poses_on_plane(xy, yaw, plane, sensor.mount_height_m)
    dyn = partial(_dynamics, traffic_count([street]), [street], full_poses, np.asarray(times, np.float64) - float(times[0]),
                  conf, k)
    params = {"kind": "route", "route": digest, "seq": seq, "frames": n, "city": conf.as_dict(),
              "sensor": sensor.as_dict()}
    if clock:
        params["clock"] = clock[1:]
    world_key = f"route:{digest}{clock}:{C.SIM_VERSION}:{json.dumps(conf.as_dict(), sort_keys=True)}"
    return Scenario(poses, np.asarray(times, dtype=np.float64)[:n], build, world_key, k, params, dyn)
