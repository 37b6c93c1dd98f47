"""A simulated sequence's identity is the same on every machine: last-bit differences of its
poses (float64 trigonometry differs between CPUs) leave it, a real change of a pose does not."""

from __future__ import annotations

import dataclasses

import numpy as np

from lcdbench.datasets.sim import SimDataset


def _scenario():
    return SimDataset("frames=40").open("09").scenario


def test_identity_ignores_last_bit_differences_of_the_poses() -> None:
    sc = _scenario()
    up = dataclasses.replace(sc, poses=np.nextafter(sc.poses, np.inf))
    down = dataclasses.replace(sc, poses=np.nextafter(np.nextafter(sc.poses, -np.inf), -np.inf))
    assert not np.array_equal(up.poses, sc.poses)
    assert up.identity() == sc.identity() == down.identity()


def test_identity_follows_a_moved_pose_and_the_parameters() -> None:
    sc = _scenario()
    poses = sc.poses.copy()
    poses[20, 1, 3] += 1e-4  # 0.1 mm
    assert dataclasses.replace(sc, poses=poses).identity() != sc.identity()
    rot = sc.poses.copy()
    rot[5, 0, 1] += 1e-5
    assert dataclasses.replace(sc, poses=rot).identity() != sc.identity()
    assert dataclasses.replace(sc, params={**sc.params, "seq": "x"}).identity() != sc.identity()


def test_identity_treats_minus_zero_as_zero() -> None:
    sc = _scenario()
    poses = sc.poses.copy()
    zero = np.argwhere(poses == 0.0)[0]
    poses[tuple(zero)] = -1e-17  # rounds to -0.0
    assert dataclasses.replace(sc, poses=poses).identity() == sc.identity()
