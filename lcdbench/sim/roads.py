"""The procedural city's road network (a jittered, rotated grid) and routes planned on it.

A route is a list of intersections (grid nodes). `plan_route` builds the revisits the
benchmark needs: a lap around a block loop, an excursion, and the same lap again in the same
direction ("same", like KITTI 00); or a drive out, around a block and back along the same
streets in the opposite direction ("opposite", like KITTI 08).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from .config import CityConfig

Node = tuple[int, int]


@dataclass(frozen=True)
class RoadGrid:
    """An n x n grid of intersections; every pair of grid neighbours is joined by a street."""

    xy: np.ndarray  # (n, n, 2) intersection positions, metres

    @property
    def n(self) -> int:
        """Intersections per side."""
        return int(self.xy.shape[0])

    def pos(self, node: Node) -> np.ndarray:
        """Position of one intersection."""
        return self.xy[node[0], node[1]]

    def neighbors(self, node: Node) -> list[Node]:
        """The intersections one street away."""
        i, j = node
        out = [(i + di, j + dj) for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))]
        return [(a, b) for a, b in out if 0 <= a < self.n and 0 <= b < self.n]

    def length(self, a: Node, b: Node) -> float:
        """Length of the street between two neighbouring intersections."""
        return float(np.linalg.norm(self.pos(a) - self.pos(b)))

    def streets(self) -> list[np.ndarray]:
        """Every street as a (2, 2) polyline."""
        out = []
        for i in range(self.n):
            for j in range(self.n):
                for nb in ((i + 1, j), (i, j + 1)):
                    if nb[0] < self.n and nb[1] < self.n:
                        out.append(np.stack([self.xy[i, j], self.pos(nb)]))
        return out


def make_grid(rng: np.random.Generator, conf: CityConfig) -> RoadGrid:
    """A jittered grid with random block sizes, rotated by a random angle, centred on 0."""
    n = conf.n_nodes
    xs = np.concatenate([[0.0], np.cumsum(rng.uniform(*conf.block_m, n - 1))])
    ys = np.concatenate([[0.0], np.cumsum(rng.uniform(*conf.block_m, n - 1))])
    xy = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)
    xy = xy + rng.uniform(-conf.node_jitter_m, conf.node_jitter_m, xy.shape)
    xy -= xy.reshape(-1, 2).mean(axis=0)
    th = rng.uniform(-np.pi, np.pi)
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    return RoadGrid(xy @ rot.T)


def _edge(a: Node, b: Node) -> frozenset:
    return frozenset((a, b))


def _bfs(grid: RoadGrid, start: Node, goal: Node, banned: set) -> list[Node] | None:
    """Fewest-streets path from start to goal avoiding the banned edges (None if none)."""
    prev: dict[Node, Node | None] = {start: None}
    q = deque([start])
    while q:
        u = q.popleft()
        if u == goal:
            path = [u]
            while prev[path[-1]] is not None:
                path.append(prev[path[-1]])  # type: ignore[arg-type]
            return path[::-1]
        for v in grid.neighbors(u):
            if v not in prev and _edge(u, v) not in banned:
                prev[v] = u
                q.append(v)
    return None


def _walk(grid: RoadGrid, rng: np.random.Generator, path: list[Node], length_m: float,
          banned: set = frozenset(), straight: float = 0.5, fresh: bool = False) -> list[Node]:
    """Extend `path` by a random walk without U-turns until it adds `length_m` metres."""
    path = list(path)
    added = 0.0
    visited = set(path)
    while added < length_m:
        u = path[-1]
        back = path[-2] if len(path) > 1 else None
        opts = [v for v in grid.neighbors(u) if v != back and _edge(u, v) not in banned]
        if not opts:
            opts = [v for v in grid.neighbors(u) if v != back] or grid.neighbors(u)
        if fresh and any(v not in visited for v in opts):
            opts = [v for v in opts if v not in visited]
        if back is not None:
            ahead = (u[0] * 2 - back[0], u[1] * 2 - back[1])
            if ahead in opts and rng.random() < straight:
                opts = [ahead]
        v = opts[int(rng.integers(len(opts)))]
        added += grid.length(u, v)
        path.append(v)
        visited.add(v)
    return path


def _length(grid: RoadGrid, path: list[Node]) -> float:
    return float(sum(grid.length(a, b) for a, b in zip(path[:-1], path[1:])))


def _lap(grid: RoadGrid, rng: np.random.Generator, target_m: float) -> list[Node]:
    """A closed loop around an interior rectangle of blocks whose perimeter is near target_m."""
    n = grid.n
    cands = []
    for i0 in range(1, n - 2):
        for i1 in range(i0 + 1, n - 1):
            for j0 in range(1, n - 2):
                for j1 in range(j0 + 1, n - 1):
                    cyc = ([(i, j0) for i in range(i0, i1)] + [(i1, j) for j in range(j0, j1)]
                           + [(i, j1) for i in range(i1, i0, -1)] + [(i0, j) for j in range(j1, j0, -1)])
                    cyc.append(cyc[0])
                    cands.append((abs(_length(grid, cyc) - target_m), cyc))
    cands.sort(key=lambda c: c[0])
    best = cands[: max(1, min(4, len(cands)))]
    cyc = best[int(rng.integers(len(best)))][1][:-1]
    k = int(rng.integers(len(cyc)))
    cyc = cyc[k:] + cyc[:k]
    if rng.random() < 0.5:
        cyc = [cyc[0]] + cyc[1:][::-1]
    return cyc + [cyc[0]]


def plan_route(grid: RoadGrid, rng: np.random.Generator, style: str, length_m: float) -> list[Node]:
    """Intersections visited by a route of at least `length_m` metres with the given revisit style."""
    n = grid.n
    if style == "none":
        start = (int(rng.integers(1, n - 1)), int(rng.integers(1, n - 1)))
        return _walk(grid, rng, [start], 1.5 * length_m + 50.0, straight=0.7, fresh=True)
    if style == "opposite":
        return _out_and_back(grid, rng, length_m)
    lap = _lap(grid, rng, 0.35 * length_m)
    rect = {_edge(a, b) for a, b in zip(lap[:-1], lap[1:])}
    c0 = lap[0]
    # Lead-in: one street, arriving at the loop's first corner from off the loop.
    before = [v for v in grid.neighbors(c0) if _edge(v, c0) not in rect]
    route = [before[int(rng.integers(len(before)))], c0] if before else [c0]
    route += lap[1:]
    lap_m = _length(grid, lap)
    budget = length_m - _length(grid, route)
    if budget > lap_m + 120.0:  # an excursion off the loop before driving it again
        exc = _walk(grid, rng, [c0], 0.5 * (budget - lap_m), banned=rect, straight=0.4)
        back = _bfs(grid, exc[-1], c0, rect | {_edge(exc[-1], exc[-2])})
        if back is not None:
            route += exc[1:] + back[1:]
    route += lap[1:]
    # Margin: the driven distance depends on the speed profile drawn later (up to 12 m/s).
    remaining = length_m - _length(grid, route)
    return _walk(grid, rng, route, max(remaining, 0.0) + 0.5 * length_m + 50.0, straight=0.6)


def _out_and_back(grid: RoadGrid, rng: np.random.Generator, length_m: float) -> list[Node]:
    """Out along a walk to a corner of the smallest block, once around that block, and back
    along the walk in the opposite direction (no U-turn anywhere)."""
    lap = _lap(grid, rng, 0.0)
    block = {_edge(a, b) for a, b in zip(lap[:-1], lap[1:])}
    c0 = lap[0]
    out_m = max(0.0, 0.5 * (length_m - _length(grid, lap)) * 0.8)
    # Walk backwards from the corner (off the block, no repeats), then drive it forwards.
    first = [v for v in grid.neighbors(c0) if _edge(v, c0) not in block]
    back = [c0, first[int(rng.integers(len(first)))]]
    back = _walk(grid, rng, back, max(out_m - grid.length(back[0], back[1]), 0.0), banned=block,
                 straight=0.5, fresh=True) if out_m > grid.length(back[0], back[1]) else back
    while len(set(back)) < len(back):  # trim at the first repeated intersection
        back = back[:-1]
    out = back[::-1]
    route = out + lap[1:] + out[::-1][1:]
    remaining = length_m - _length(grid, route)
    return _walk(grid, rng, route, max(remaining, 0.0) + 0.5 * length_m + 50.0, straight=0.6)
