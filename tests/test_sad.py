"""SAD descriptor: downsampling, patch normalisation, distance, plugin contract."""

from __future__ import annotations

import numpy as np
import pytest

from lcdbench import registry
from lcdbench.errors import ConfigError
from lcdbench.maps import MapBatch
from lcdbench.descriptors.sad import SAD


def _top_views(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    tv = rng.integers(0, 256, size=(n, 64, 64), dtype=np.uint8)
    tv[:, :16, :16] = 0  # empty ground: flat patches
    return tv


def test_preprocess_downsamples_and_normalises_patches() -> None:
    tv = _top_views(3)
    sad = SAD()
    img = sad.preprocess(tv)
    assert img.shape == (3, 32, 32) and img.dtype == np.float32
    # Block mean by hand for one pixel, then the patch normalisation of its patch.
    small = tv.astype(np.float64).reshape(3, 32, 2, 32, 2).mean(axis=(2, 4))
    p = small[1, 8:16, 16:24]
    np.testing.assert_allclose(img[1, 8:16, 16:24], (p - p.mean()) / p.std(ddof=1), rtol=1e-5, atol=1e-6)
    patches = img.reshape(3, 4, 8, 4, 8)
    np.testing.assert_allclose(patches.mean(axis=(2, 4))[:, 1:, 1:], 0.0, atol=1e-5)
    np.testing.assert_allclose(patches.std(axis=(2, 4), ddof=1)[:, 1:, 1:], 1.0, rtol=1e-5)
    # The empty corner: flat patches become 0, not NaN.
    assert np.all(img[:, :8, :8] == 0.0)
    assert np.isfinite(img).all()


def test_all_empty_maps_and_affine_invariance() -> None:
    sad = SAD()
    f = sad.describe(MapBatch(top_view=np.zeros((2, 64, 64), np.uint8)))
    assert f.shape == (2, 1024) and np.all(f == 0.0)
    tv = (_top_views(2, seed=1) // 2) * 2  # even values: tv / 2 is exact
    a = sad.describe(MapBatch(top_view=tv))
    b = sad.describe(MapBatch(top_view=tv // 2))
    np.testing.assert_allclose(a, b, atol=1e-5)


def test_distance_is_mean_absolute_difference() -> None:
    sad = SAD()
    fq = sad.describe(MapBatch(top_view=_top_views(5, seed=2)))
    fr = sad.describe(MapBatch(top_view=_top_views(7, seed=3)))
    d = sad.distance(fq, fr)
    brute = np.abs(fq[:, None, :].astype(np.float64) - fr[None, :, :]).sum(-1) / fq.shape[1]
    assert d.shape == (5, 7) and d.dtype == np.float32
    np.testing.assert_allclose(d, brute, rtol=1e-6)
    self_d = sad.distance(fq, fq)
    np.testing.assert_allclose(np.diag(self_d), 0.0, atol=1e-7)
    assert np.all(self_d + np.eye(5) * 1e9 > 0)
    assert sad.distance(fq[:0], fr).shape == (0, 7)


def _old_distance(query: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """The implementation before the numba kernel: scipy's float64 cityblock, / dim, float32."""
    from scipy.spatial.distance import cdist

    d = cdist(query.astype(np.float64), ref.astype(np.float64), metric="cityblock") / max(1, query.shape[1])
    return d.astype(np.float32)


@pytest.mark.parametrize("shape", [(13, 9, 1024), (130, 67, 1024), (5, 3, 7), (1, 1, 256)])
def test_distance_equals_the_old_implementation(shape: tuple[int, int, int]) -> None:
    # every tile shape and remainder of the kernel (4 x 2 tiles, 64-reference blocks)
    nq, nr, d = shape
    rng = np.random.default_rng(4)
    fq = rng.normal(size=(nq, d)).astype(np.float32)
    fr = rng.normal(size=(nr, d)).astype(np.float32)
    got = SAD().distance(fq, fr)
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, _old_distance(fq, fr))
    # a row or a block of rows is computed the same way as the whole
    np.testing.assert_array_equal(SAD().distance(fq[nq // 2 :], fr), got[nq // 2 :])


def test_nearby_views_are_closer_than_others() -> None:
    # A map shifted by one pixel is closer than an unrelated map.
    tv = _top_views(2, seed=5)
    shifted = np.roll(tv[:1], 1, axis=2)
    sad = SAD()
    f = sad.describe(MapBatch(top_view=np.concatenate([tv, shifted])))
    d = sad.distance(f[2:], f[:2])
    assert d[0, 0] < d[0, 1]


def test_config() -> None:
    assert SAD().conf == {"size": [32, 32], "patch_side": 8}
    assert SAD.inputs == ("top_view",)
    f = SAD({"size": [16, 16], "patch_side": 4}).describe(MapBatch(top_view=_top_views(1)))
    assert f.shape == (1, 256)
    for conf, msg in [
        ({"size": [30, 32]}, "multiple of patch_side"),
        ({"size": [24, 24]}, "block-downsampled"),  # 64 is not a multiple of 24
        ({"size": 32}, "two integers"),
        ({"patch_side": 0}, "patch_side"),
        ({"patch_side": 1, "size": [32, 32]}, ">= 2"),
        ({"colour": 1}, "unknown parameter"),
    ]:
        with pytest.raises(ConfigError, match=msg):
            SAD(conf)
    with pytest.raises(ConfigError, match="needs input 'top_view'"):
        SAD().describe(MapBatch(voxels=np.zeros((1, 4, 4, 4), bool)))
    with pytest.raises(ConfigError, match="block-downsampled"):
        SAD().describe(MapBatch(top_view=np.zeros((1, 50, 50), np.uint8)))


def test_registered() -> None:
    d = registry.create("descriptor", "sad")
    assert isinstance(d, SAD) and d.name == "sad"


def test_parallel_kernels_quiet_beside_open3d() -> None:
    """With Open3D's older TBB loaded (any run that simulates scans), the parallel distance
    kernels start without numba's 'TBB too old' warning (a fresh process: numba picks its
    threading layer once)."""
    import subprocess
    import sys

    code = (
        "import warnings, numpy as np, open3d\n"
        "from numba.core.errors import NumbaWarning\n"
        "warnings.simplefilter('error', NumbaWarning)\n"
        "from descriptors.cityblock import cityblock\n"
        "a = np.random.default_rng(0).random((40, 16)).astype(np.float32)\n"
        "cityblock(a, a)\n"
        "import numba; print(numba.threading_layer())\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "TBB" not in res.stderr
