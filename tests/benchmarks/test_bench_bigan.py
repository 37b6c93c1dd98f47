"""BiGAN benchmarks: batched feature inference per frame (target: mix <= 5 ms/frame on 2 cores)
and one training step (batch 64) per BiGAN.

Inference uses the bundled weights when present, else freshly initialised encoders exported in
the same format (the cost does not depend on the values). ms/frame = benchmark mean / BATCH.
"""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from lcdbench.descriptors.bigan.plugins import BiGAN2D, BiGAN3D, Mix, MixAsync  # noqa: E402
from lcdbench.descriptors.bigan.training import Trainer, TrainConfig, TrainingSet  # noqa: E402
from lcdbench.descriptors.bigan.weights import bundled_path, export_weights  # noqa: E402
from lcdbench.frames import hash_arrays  # noqa: E402
from lcdbench.maps import MapBatch  # noqa: E402

BATCH = 256
TRAIN_BATCH = 64


def _data(n: int) -> TrainingSet:
    rng = np.random.default_rng(0)
    top = (rng.random((n, 64, 64)) < 0.2).astype(np.uint8) * 255
    vox = rng.random((n, 32, 32, 16)) < 0.1
    return TrainingSet(top, vox, hash_arrays(top, vox))


@pytest.fixture(scope="module")
def weight_files(tmp_path_factory):
    root = tmp_path_factory.mktemp("bench_bigan")
    out = {}
    for name in ("2d", "3d", "mix"):
        if bundled_path(name).exists():
            out[name] = bundled_path(name)
        else:
            tr = Trainer(TrainConfig(name, epochs=0, batch_size=2), _data(4), root / name)
            out[name], _ = export_weights(tr, root / "w", {})
    return out


@pytest.fixture(scope="module")
def maps():
    d = _data(BATCH)
    return MapBatch(top_view=d.top_view, voxels=d.voxels)


@pytest.fixture(params=[2], ids=lambda t: f"threads{t}")
def threads(request):
    old = torch.get_num_threads()
    torch.set_num_threads(request.param)
    yield request.param
    torch.set_num_threads(old)


@pytest.mark.parametrize("name", ["2d", "3d", "mix", "mix-async"])
def test_bench_inference(benchmark, weight_files, maps, threads, name):
    """Batched inference of BATCH frames (ms/frame = mean / BATCH)."""
    cls = {"2d": BiGAN2D, "3d": BiGAN3D, "mix": Mix, "mix-async": MixAsync}[name]
    conf = (
        {"weights_2d": str(weight_files["2d"]), "weights_3d": str(weight_files["3d"])}
        if name == "mix-async"
        else {"weights": str(weight_files[name])}
    )
    desc = cls(conf)
    desc.describe(maps.select(slice(0, 2)))  # load weights outside the timing
    feats = benchmark(desc.describe, maps)
    assert feats.shape == (BATCH, 1024 if name.startswith("mix") else 512)
    if benchmark.stats is not None:  # None under --benchmark-disable
        benchmark.extra_info["ms_per_frame"] = benchmark.stats.stats.mean * 1000 / BATCH


@pytest.mark.parametrize("kind", ["2d", "3d"])
def test_bench_train_step(benchmark, tmp_path, kind):
    """One BiGAN update (D step + En/De step) on a batch of 64, 1 thread (as the training runs)."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        tr = Trainer(TrainConfig(kind, epochs=0), _data(TRAIN_BATCH), tmp_path)
        from lcdbench.descriptors.bigan.nets import to_input

        x = to_input(kind, tr.data.array(kind))
        tr.step(kind, x)
        out = benchmark.pedantic(tr.step, args=(kind, x), rounds=5, iterations=1)
        assert np.isfinite(out["d_loss"])
    finally:
        torch.set_num_threads(old)


@pytest.fixture(scope="module")
def paper_width_mix(tmp_path_factory):
    """Mix at the authors' channel counts (width 4: 2D 64-128-256-512), freshly initialised and
    exported like trained weights (inference cost does not depend on the values)."""
    root = tmp_path_factory.mktemp("bench_bigan_paper_width")
    tr = Trainer(TrainConfig("mix", epochs=0, batch_size=2, width=4.0), _data(4), root / "mix")
    path, _ = export_weights(tr, root / "w", {})
    return path


def test_bench_inference_mix_paper_width(benchmark, paper_width_mix, maps, threads):
    """Issue 16's last row: mix inference <= 5 ms/frame batched on 2 cores also at paper width."""
    desc = Mix({"weights": str(paper_width_mix)})
    desc.describe(maps.select(slice(0, 2)))
    feats = benchmark(desc.describe, maps)
    assert feats.shape == (BATCH, 1024)
    if benchmark.stats is not None:
        benchmark.extra_info["ms_per_frame"] = benchmark.stats.stats.mean * 1000 / BATCH
        benchmark.extra_info["width"] = 4.0
