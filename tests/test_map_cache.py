"""The map cache: round trip, warm runs read no scan, keys, corrupt entries rebuilt, concurrency."""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import numpy as np
import pytest

from lcdbench.frames import Sequence
from lcdbench.mapping import extract_maps
from lcdbench.mapping.cache import maps_dir
from lcdbench.maps import MapSpec
from lcdbench.storage import atomic_savez
from worlds import WorldSequence, translations

SPEC = MapSpec()
ALL = ("top_view", "voxels", "points")


class BoxSequence(WorldSequence):
    """A robot driving along x inside a box of walls (analytic scans, no simulator)."""

    def __init__(self, n: int = 4, tag: str = "a") -> None:
        self.tag = tag
        rng = np.random.default_rng(1)
        walls = []
        for x in (-12.0, 15.0):
            walls.append(np.column_stack([np.full(3000, x), rng.uniform(-8, 8, 3000), rng.uniform(-1.5, 3, 3000)]))
        for y in (-8.0, 8.0):
            walls.append(np.column_stack([rng.uniform(-12, 15, 3000), np.full(3000, y), rng.uniform(-1.5, 3, 3000)]))
        walls.append(np.column_stack([rng.uniform(-12, 15, 6000), rng.uniform(-8, 8, 6000), np.full(6000, -1.6)]))
        positions = np.column_stack([np.arange(n) * 0.8, np.arange(n) * 0.1, np.zeros(n)])
        super().__init__("box", np.vstack(walls), translations(positions))

    def identity(self) -> str:
        return f"box:{self.tag}:{len(self._poses)}"


def viewpoints(seq: Sequence, noise: float = 0.0, seed: int = 0) -> np.ndarray:
    from lcdbench.frames import pose_xy_yaw

    v = pose_xy_yaw(seq.poses)
    rng = np.random.default_rng(seed)
    return v + noise * rng.uniform(-1, 1, v.shape)


def assert_same(a, b) -> None:
    for key in ("top_view", "voxels", "points", "points_offsets"):
        x, y = getattr(a, key), getattr(b, key)
        assert (x is None) == (y is None), key
        if x is not None:
            assert x.dtype == y.dtype and np.array_equal(x, y), key


def entries() -> list[Path]:
    d = maps_dir()
    return sorted(d.glob("*.npz")) if d.exists() else []


@pytest.fixture(autouse=True)
def fresh_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("LCDBENCH_CACHE", str(tmp_path / "cache"))


def test_round_trip_is_identical_and_warm_run_reads_no_scan():
    seq = BoxSequence()
    vps = {"ref": viewpoints(seq), "query": viewpoints(seq, 1.0)}
    cold = extract_maps(seq, vps, SPEC, ALL)
    assert seq.reads == len(seq)  # one pass for both sets
    assert len(entries()) == 2
    assert cold["ref"].points.shape[0] > 100 and cold["ref"].voxels.any()
    uncached = extract_maps(seq, vps, SPEC, ALL, cache=False)
    seq.reads = 0
    warm = extract_maps(seq, vps, SPEC, ALL)
    assert seq.reads == 0
    for name in vps:
        assert_same(cold[name], warm[name])
        assert_same(cold[name], uncached[name])


def test_warm_run_never_calls_points(monkeypatch):
    seq = BoxSequence()
    vps = {"ref": viewpoints(seq)}
    extract_maps(seq, vps, SPEC, ("top_view",))

    def boom(i):
        raise AssertionError("points() called on a warm run")

    monkeypatch.setattr(seq, "points", boom)
    # another input than the first call asked for: every input was stored, still a hit
    out = extract_maps(seq, vps, SPEC, ("voxels", "points"))
    assert out["ref"].top_view is None and out["ref"].voxels is not None and out["ref"].points is not None


def test_sets_are_cached_separately_and_shared():
    seq = BoxSequence()
    ref = viewpoints(seq)
    first = extract_maps(seq, {"ref": ref, "q1": viewpoints(seq, 2.0, 1)}, SPEC, ALL)
    assert len(entries()) == 2
    seq.reads = 0
    second = extract_maps(seq, {"ref": ref, "q2": viewpoints(seq, 2.0, 2)}, SPEC, ALL)
    assert seq.reads == len(seq)  # q2 needs the pass; ref came from the cache
    assert len(entries()) == 3
    assert_same(first["ref"], second["ref"])
    # a reference set under another name is the same entry
    seq.reads = 0
    third = extract_maps(seq, {"reference": ref}, SPEC, ALL)
    assert seq.reads == 0
    assert_same(first["ref"], third["reference"])


@pytest.mark.parametrize(
    "change",
    ["sequence", "mapper", "spec", "viewpoints"],
)
def test_key_covers_what_determines_the_maps(change):
    seq = BoxSequence()
    vp = viewpoints(seq)
    extract_maps(seq, {"ref": vp}, SPEC, ALL)
    seq.reads = 0
    spec, conf = SPEC, None
    if change == "sequence":
        seq = BoxSequence(tag="b")
    elif change == "mapper":
        conf = {"prob_hit": 0.8}
    elif change == "spec":
        spec = MapSpec(voxel_shape=(16, 16, 8))
    else:
        vp = vp.copy()
        vp[0, 2] += 1e-9
    extract_maps(seq, {"ref": vp}, spec, ALL, mapper_conf=conf)
    assert seq.reads == len(seq)
    assert len(entries()) == 2


def test_resolved_defaults_share_an_entry():
    seq = BoxSequence()
    vp = viewpoints(seq)
    extract_maps(seq, {"ref": vp}, SPEC, ALL)
    seq.reads = 0
    extract_maps(seq, {"ref": vp}, SPEC, ALL, mapper_conf={"prob_hit": 0.7, "radius_m": 30})
    assert seq.reads == 0


def corrupt_truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def corrupt_points(path: Path) -> None:
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["cell_rel"] = arrays["cell_rel"].copy()
    arrays["cell_rel"][0, 0] += 1  # one coordinate of the first cell
    atomic_savez(path, **arrays)


def corrupt_keys(path: Path) -> None:
    atomic_savez(path, top_view=np.zeros((1, 2, 2), np.uint8))


def corrupt_checksum(path: Path) -> None:
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["top_view"] = arrays["top_view"].copy()
    arrays["top_view"][0, 0, 0] ^= 1
    atomic_savez(path, **arrays)


def corrupt_shape(path: Path) -> None:
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["top_view"] = arrays["top_view"][:, :10]
    atomic_savez(path, **arrays)


def corrupt_empty(path: Path) -> None:
    path.write_bytes(b"")


@pytest.mark.parametrize("corrupt", [corrupt_truncate, corrupt_keys, corrupt_checksum, corrupt_points, corrupt_shape, corrupt_empty])
def test_corrupt_entry_is_rebuilt_with_a_warning(corrupt, caplog):
    seq = BoxSequence(n=3)
    vps = {"ref": viewpoints(seq)}
    cold = extract_maps(seq, vps, SPEC, ALL)
    (path,) = entries()
    corrupt(path)
    seq.reads = 0
    with caplog.at_level(logging.WARNING, logger="lcdbench.mapping.cache"):
        again = extract_maps(seq, vps, SPEC, ALL)
    assert seq.reads == len(seq)
    assert any("corrupt" in r.getMessage() and path.name in r.getMessage() for r in caplog.records)
    assert_same(cold["ref"], again["ref"])
    # the rebuilt entry is sound: the next run is warm
    seq.reads = 0
    caplog.clear()
    extract_maps(seq, vps, SPEC, ALL)
    assert seq.reads == 0 and not caplog.records


def test_storage_is_compact():
    seq = BoxSequence(n=4)
    extract_maps(seq, {"ref": viewpoints(seq)}, SPEC, ALL)
    (path,) = entries()
    with np.load(path, allow_pickle=False) as z:
        assert z["voxels_packed"].dtype == np.uint8 and z["voxels_packed"].shape == (4, 32 * 32 * 16 // 8)
        assert z["top_view"].dtype == np.uint8
        assert z["cell_rel"].dtype == np.int8 and z["cell_rel"].shape[0] == 3


def test_concurrent_writers_never_leave_a_corrupt_entry():
    from lcdbench.mapping.build import build_view_maps, mapper_conf_for
    from lcdbench.mapping.cache import entry_key, entry_meta, load_entry, save_entry

    seq = BoxSequence(n=2)
    vp = viewpoints(seq)
    conf = mapper_conf_for(SPEC, None)
    maps = build_view_maps(seq, {"ref": vp}, SPEC, conf)["ref"]
    meta = entry_meta(seq.identity(), conf, SPEC, vp)
    path = maps_dir() / f"{entry_key(meta)}.npz"
    errors: list[BaseException] = []

    def writer():
        try:
            for _ in range(5):
                save_entry(path, meta, maps)
        except BaseException as e:  # pragma: no cover - reported below
            errors.append(e)

    threads = [threading.Thread(target=writer) for _ in range(3)]
    for t in threads:
        t.start()
    seen = 0
    while any(t.is_alive() for t in threads):
        if path.exists():
            assert load_entry(path, meta, SPEC, vp) is not None
            seen += 1
    for t in threads:
        t.join()
    assert not errors
    assert load_entry(path, meta, SPEC, vp) is not None
    assert not list(path.parent.glob("*.tmp"))


def test_maps_at_frames_uses_the_full_sequence_cache_else_a_prefix(tmp_path):
    from lcdbench.errors import ConfigError
    from lcdbench.mapping.figures import draw_maps, maps_at_frames

    seq = BoxSequence(n=6)
    got = maps_at_frames(seq, [0, 2], SPEC)
    assert seq.reads == 3  # frames 0..2 only
    full = extract_maps(seq, {"ref": viewpoints(seq)}, SPEC, ("top_view", "voxels"))["ref"]
    assert np.array_equal(got.top_view, full.top_view[[0, 2]])  # mapping is causal
    assert np.array_equal(got.voxels, full.voxels[[0, 2]])
    seq.reads = 0
    again = maps_at_frames(seq, [5, 1], SPEC)
    assert seq.reads == 0
    assert np.array_equal(again.voxels, full.voxels[[5, 1]])
    with pytest.raises(ConfigError, match="out of range"):
        maps_at_frames(seq, [6], SPEC)
    out = tmp_path / "maps.png"
    draw_maps(again, [5, 1], SPEC, "SIMULATED test", out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_unwritable_cache_only_warns(tmp_path, monkeypatch, caplog):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("LCDBENCH_CACHE", str(blocker))
    seq = BoxSequence(n=2)
    with caplog.at_level(logging.WARNING, logger="lcdbench.mapping.build"):
        out = extract_maps(seq, {"ref": viewpoints(seq)}, SPEC, ("top_view",))
    assert out["ref"].top_view.shape == (2, 64, 64)
    assert any("could not write" in r.getMessage() for r in caplog.records)
