"""Viewpoint extraction: a wall seen from several viewpoints lands in the right cells."""

from __future__ import annotations

import numpy as np
import pytest

from lcdbench.errors import ConfigError
from lcdbench.mapping import extract_maps
from lcdbench.maps import MapSpec
from worlds import WorldSequence, translations

SPEC = MapSpec()  # 32 x 32 x 16 voxels over +-30 m, -3..5 m; 64 x 64 top view
ALL = ("top_view", "voxels", "points")


def wall(x: float, y=(-3.0, 3.0), z=(-1.0, 2.0), step: float = 0.1) -> np.ndarray:
    yy, zz = np.meshgrid(np.arange(y[0], y[1], step), np.arange(z[0], z[1], step))
    return np.stack([np.full(yy.size, x), yy.ravel(), zz.ravel()], 1)


class WallSequence(WorldSequence):
    """Frames at given sensor positions (facing +x) that all see the same world points."""

    def __init__(self, world: np.ndarray, positions: list[tuple[float, float, float]]) -> None:
        super().__init__("wall", world, translations(positions))


def occupied_voxels(vox: np.ndarray) -> np.ndarray:
    return np.argwhere(vox)


def test_wall_from_two_headings_lands_in_the_rotated_cells():
    seq = WallSequence(wall(10.0), [(0.0, 0.0, 0.0)])
    vps = {
        "ahead": np.array([[0.0, 0.0, 0.0]]),
        "left": np.array([[0.0, 0.0, np.pi / 2]]),  # facing +y: the wall is on the right (y < 0)
        "right": np.array([[0.0, 0.0, -np.pi / 2]]),  # facing -y: the wall is on the left
        "closer": np.array([[5.0, 0.0, 0.0]]),
    }
    out = extract_maps(seq, vps, SPEC, ALL, cache=False)
    assert seq.reads == 1  # one pass for every viewpoint set
    dxy = 60.0 / 32
    # wall cell centres lie at x = 10.25 m; its cells span y in [-3, 3), z in [-1, 2)
    v = occupied_voxels(out["ahead"].voxels[0])
    assert set(v[:, 0]) == {int((10.25 + 30) // dxy)}  # 21
    assert set(v[:, 1]) == set(range(int((-2.75 + 30) // dxy), int((2.75 + 30) // dxy) + 1))  # 14..17
    assert set(v[:, 2]) == set(range(int((-0.75 + 3) // 0.5), int((1.75 + 3) // 0.5) + 1))  # 4..9
    v = occupied_voxels(out["left"].voxels[0])
    assert set(v[:, 1]) == {int((-10.25 + 30) // dxy)}  # 10: on the right
    assert set(v[:, 0]) == set(range(14, 18))
    v = occupied_voxels(out["right"].voxels[0])
    assert set(v[:, 1]) == {21}  # on the left
    assert set(v[:, 0]) == set(range(14, 18))
    v = occupied_voxels(out["closer"].voxels[0])
    assert set(v[:, 0]) == {int((5.25 + 30) // dxy)}  # 18


def test_top_view_projection_and_orientation():
    seq = WallSequence(wall(10.0), [(0.0, 0.0, 0.0)])
    vps = {"ahead": np.zeros((1, 3)), "left": np.array([[0.0, 0.0, np.pi / 2]])}
    out = extract_maps(seq, vps, SPEC, ("top_view",), cache=False)
    assert out["ahead"].voxels is None and out["ahead"].points is None
    px = 60.0 / 64
    top = out["ahead"].top_view[0]
    assert top.dtype == np.uint8 and top.shape == (64, 64)
    rows, cols = np.nonzero(top)
    # forward is up: the wall 10.25 m ahead is one row above the centre line by 10.25 m
    assert set(rows) == {int((30 - 10.25) // px)}  # 21
    assert cols.min() == int((30 - 2.75) // px) and cols.max() == int((30 + 2.75) // px)
    # six of the sixteen 0.5 m levels of -3..5 m are filled (the wall spans z -1..2)
    assert set(top[rows, cols]) == {round(255 * 6 / 16)}
    rows, cols = np.nonzero(out["left"].top_view[0])
    assert set(cols) == {int((30 + 10.25) // px)}  # 42: on the right of the image
    assert rows.min() == int((30 - 2.75) // px)


def test_points_are_cell_centres_in_the_viewpoint_frame():
    seq = WallSequence(wall(10.0), [(0.0, 0.0, 1.0)])
    th = 0.7
    vp = np.array([[1.5, -2.0, th]])
    out = extract_maps(seq, {"q": vp}, SPEC, ("points",), cache=False)
    pts = out["q"].frame_points(0)
    assert pts.dtype == np.float32 and pts.shape[1] == 3
    cells = (np.unique(np.floor(wall(10.0) / 0.5).astype(np.int64), axis=0) + 0.5) * 0.5
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    xy = (cells[:, :2] - vp[0, :2]) @ R  # world -> viewpoint: R^T (c - v)
    expect = np.column_stack([xy, cells[:, 2] - 1.0])  # z relative to the true sensor height
    got = pts[np.lexsort(pts.T)]
    expect = expect[np.lexsort(expect.T)]
    assert got.shape == expect.shape
    assert np.allclose(got, expect, atol=1e-4)


def test_sensor_height_of_the_true_pose_sets_z():
    seq = WallSequence(wall(10.0), [(0.0, 0.0, 1.0)])
    out = extract_maps(seq, {"ref": np.zeros((1, 3))}, SPEC, ("voxels",), cache=False)
    v = occupied_voxels(out["ref"].voxels[0])
    # wall z -1..2 is -2..1 m relative to a sensor at z = 1
    assert set(v[:, 2]) == set(range(int((-1.75 + 3) // 0.5), int((0.75 + 3) // 0.5) + 1))


def test_maps_accumulate_over_frames():
    world = np.vstack([wall(10.0), wall(-10.0)])
    seq = WallSequence(world, [(0.0, 0.0, 0.0), (0.5, 0.0, 0.0)])
    # scan 0 only sees the wall ahead, scan 1 only the one behind: frame 1's map holds both
    seq.points = lambda i, s=seq: WallSequence.points(s, i)[
        (WallSequence.points(s, i)[:, 0] > 0) == (i == 0)
    ]
    xyz = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]])
    out = extract_maps(seq, {"ref": xyz}, SPEC, ("voxels",), cache=False)
    assert set(occupied_voxels(out["ref"].voxels[0])[:, 0]) == {21}
    assert set(occupied_voxels(out["ref"].voxels[1])[:, 0]) == {int((9.75 + 30) // (60 / 32)), int((-10.25 + 30) // (60 / 32))}


def test_other_map_spec():
    spec = MapSpec(voxel_shape=(20, 20, 4), top_view_shape=(40, 30), extent_xy_m=20.0, z_range_m=(-2.0, 2.0))
    seq = WallSequence(wall(10.0), [(0.0, 0.0, 0.0)])
    out = extract_maps(seq, {"ref": np.zeros((1, 3))}, spec, ("top_view", "voxels"), cache=False)
    assert out["ref"].voxels.shape == (1, 20, 20, 4)
    assert out["ref"].top_view.shape == (1, 40, 30)
    assert set(occupied_voxels(out["ref"].voxels[0])[:, 0]) == {int((10.25 + 20) // 2.0)}


def test_bad_arguments_are_config_errors():
    seq = WallSequence(wall(10.0), [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0)])
    with pytest.raises(ConfigError, match="shape"):
        extract_maps(seq, {"ref": np.zeros((3, 3))}, SPEC, ALL, cache=False)
    with pytest.raises(ConfigError, match="non-finite"):
        extract_maps(seq, {"ref": np.full((2, 3), np.nan)}, SPEC, ALL, cache=False)
    with pytest.raises(ConfigError, match="unknown map input"):
        extract_maps(seq, {"ref": np.zeros((2, 3))}, SPEC, ("image",), cache=False)
    with pytest.raises(ConfigError, match="mapper"):
        extract_maps(seq, {"ref": np.zeros((2, 3))}, SPEC, ALL, mapper_conf={"bogus": 1}, cache=False)
