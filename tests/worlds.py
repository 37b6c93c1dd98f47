"""Analytic test sequences (no simulator): frames at given poses over a fixed world cloud."""

from __future__ import annotations

import numpy as np

from lcdbench.frames import Sequence


class PosedSequence(Sequence):
    """A sequence with fixed sensor-to-world poses (n, 4, 4) and 1 s between frames."""

    def __init__(self, seq_id: str, poses: np.ndarray) -> None:
        self.id = seq_id
        self._poses = np.asarray(poses, dtype=np.float64)

    @property
    def poses(self) -> np.ndarray:
        return self._poses

    @property
    def times(self) -> np.ndarray:
        return np.arange(len(self._poses), dtype=np.float64)


class WorldSequence(PosedSequence):
    """Every frame sees the same world points (axis-aligned poses), counting the scans read."""

    def __init__(self, seq_id: str, world: np.ndarray, poses: np.ndarray) -> None:
        super().__init__(seq_id, poses)
        self.world = world
        self.reads = 0

    def points(self, i: int) -> np.ndarray:
        self.reads += 1
        p = self.world - self._poses[i, :3, 3]
        return np.hstack([p, np.zeros((len(p), 1))]).astype(np.float32)

    def identity(self) -> str:
        return f"{self.id}:{self.world.tobytes().hex()[:32]}:{self._poses.tobytes().hex()[:64]}"


def translations(positions: np.ndarray) -> np.ndarray:
    """Identity-rotation poses at the given (n, 3) positions."""
    positions = np.asarray(positions, dtype=np.float64)
    poses = np.repeat(np.eye(4)[None], len(positions), 0)
    poses[:, :3, 3] = positions
    return poses


def street_cloud(seed: int, n: int = 4000) -> np.ndarray:
    """A small street-like cloud in the sensor frame: ground and a dozen boxes of random size."""
    rng = np.random.default_rng(seed)
    g = rng.uniform(-40, 40, (n // 2, 2))
    ground = np.c_[g, np.full(len(g), -1.7) + rng.normal(0, 0.05, len(g))]
    boxes = []
    for _ in range(12):
        centre, half, top, m = rng.uniform(-40, 40, 2), rng.uniform(1, 6, 2), rng.uniform(0.5, 12), n // 24
        boxes.append(np.c_[centre + rng.uniform(-half, half, (m, 2)), rng.uniform(-1.7, top - 1.7, m)])
    return np.concatenate([ground, *boxes]).astype(np.float32)
