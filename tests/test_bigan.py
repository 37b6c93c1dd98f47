"""BiGAN descriptors and training on tiny synthetic maps (a few steps on a few samples)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from lcdbench.descriptors.bigan import reweight as rw  # noqa: E402
from lcdbench.descriptors.bigan.plugins import BiGAN2D, BiGAN3D, Mix, MixAsync  # noqa: E402
from lcdbench.descriptors.bigan.training import Trainer, TrainConfig, TrainingSet  # noqa: E402
from lcdbench.descriptors.bigan.weights import WEIGHTS_DIR, export_weights, load_parts  # noqa: E402
from lcdbench.errors import ConfigError, WeightsError  # noqa: E402
from lcdbench.frames import hash_arrays  # noqa: E402
from lcdbench.maps import MapBatch  # noqa: E402


def _data(n: int = 6, seed: int = 0) -> TrainingSet:
    rng = np.random.default_rng(seed)
    top = (rng.random((n, 64, 64)) < 0.2).astype(np.uint8) * 255
    vox = rng.random((n, 32, 32, 16)) < 0.1
    return TrainingSet(top_view=top, voxels=vox, data_hash=hash_arrays(top, vox))


@pytest.fixture(autouse=True)
def _one_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


# -- reweighting (Algorithm 1) ----------------------------------------------------------------
def test_reweighting_hand_checked():
    d3 = np.array([0.9, 0.5, 0.1])
    d2 = np.array([0.7, 0.5, 0.3])
    u = rw.unfamiliarity(d3, d2)
    np.testing.assert_allclose(u, [2 / 1.6, 1.0 / 0.5, 2 / 0.4])  # 1.25, 2, 5
    w = rw.literal_weights(d3, d2)
    e = np.exp([1.25, 2.0, 5.0])
    np.testing.assert_allclose(w, e / e.sum())
    assert w.sum() == pytest.approx(1.0)
    assert int(np.argmax(w)) == 2  # the least familiar sample (lowest D) weighs most
    assert w[0] < w[1] < w[2]


def test_reweighting_stays_finite_at_d_zero():
    w = rw.literal_weights(np.array([1e-12, 0.0, 0.8]), np.array([1e-12, 0.5, 0.8]))
    assert np.isfinite(w).all()
    assert w.sum() == pytest.approx(1.0)
    assert w[0] == pytest.approx(1.0)  # D = 1e-12: U = 1e12 takes all the weight
    assert rw.effective_sample_size(np.full(4, 0.25)) == pytest.approx(4.0)


def test_guarded_weights_raise_exactly_the_planted_unfamiliar_samples():
    rng = np.random.default_rng(0)
    n = 200
    d3 = 0.7 + 0.05 * rng.random(n)
    d2 = 0.7 + 0.05 * rng.random(n)
    planted = np.array([3, 50, 120, 199])
    d3[planted] = 0.1
    d2[planted] = 0.2
    w, t = rw.guarded_weights(d3, d2)
    lw = w * n  # the per-sample loss weights, mean 1
    assert lw.mean() == pytest.approx(1.0)
    others = np.setdiff1d(np.arange(n), planted)
    assert lw[planted].min() > 1.0 > lw[others].max()
    assert lw[planted].min() > 2 * lw[others].max()
    assert rw.effective_sample_size(w) >= rw.DEFAULT_ESS_MIN * n - 1e-6
    # with D this far apart the literal softmax would be degenerate; the guard raised T
    assert rw.effective_sample_size(rw.literal_weights(d3, d2)) < rw.DEFAULT_ESS_MIN * n
    assert t > rw.DEFAULT_TEMPERATURE


def test_guard_finds_the_smallest_sufficient_temperature():
    rng = np.random.default_rng(1)
    d = rng.random(500) ** 4
    w, t = rw.guarded_weights(d, d, d_floor=1e-6, ess_min=0.5)
    assert rw.effective_sample_size(w) == pytest.approx(250, rel=1e-3)
    u = rw.unfamiliarity(d, d, 1e-6)
    assert rw.effective_sample_size(rw.softmax_weights(u, t * 0.99)) < 250
    w0, t0 = rw.guarded_weights(d, d, d_floor=1e-6, ess_min=0.0)  # guard off: temperature as given
    assert t0 == 1.0 and np.allclose(w0, rw.softmax_weights(u))


# -- training ---------------------------------------------------------------------------------
def test_losses_finite_and_moving(tmp_path):
    tr = Trainer(TrainConfig("mix", epochs=3, batch_size=3, seed=1), _data(), tmp_path)
    before = {k: p.detach().clone() for k, p in tr.models["2d"].encoder.state_dict().items()}
    hist = tr.fit()
    assert len(hist) == 3
    for row in hist:
        for key, v in row.items():
            assert np.isfinite(v), key
    assert hist[0]["2d_d_loss"] != hist[-1]["2d_d_loss"]
    assert hist[0]["3d_eg_loss"] != hist[-1]["3d_eg_loss"]
    after = tr.models["2d"].encoder.state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before)
    assert tr.weights.sum() == pytest.approx(1.0)
    assert np.isfinite(tr.weights).all()
    # the weights come from D of every sample, recorded at the end of the last epoch
    want, _ = rw.guarded_weights(tr.d_record["3d"], tr.d_record["2d"])
    np.testing.assert_allclose(tr.weights, want)
    assert rw.effective_sample_size(tr.weights) >= rw.DEFAULT_ESS_MIN * len(tr.weights) - 1e-6
    assert (tmp_path / "losses.csv").read_text().startswith("epoch,")
    assert (tmp_path / "losses.png").stat().st_size > 1000


@pytest.mark.parametrize("descriptor", ["mix", "2d"])
def test_resume_matches_uninterrupted(tmp_path, descriptor):
    data = _data()
    full = Trainer(TrainConfig(descriptor, epochs=2, batch_size=4, seed=3), data, tmp_path / "full")
    full.fit()
    part = Trainer(TrainConfig(descriptor, epochs=2, batch_size=4, seed=3), data, tmp_path / "part")
    part.fit(1)
    del part
    torch.manual_seed(12345)  # a fresh process would have another global RNG state
    resumed = Trainer(TrainConfig(descriptor, epochs=2, batch_size=4, seed=3), data, tmp_path / "part")
    assert resumed.resumed_from == 1
    resumed.fit()
    for k in full.models:
        a, b = full.models[k].state_dict(), resumed.models[k].state_dict()
        for key in a:
            assert torch.equal(a[key], b[key]), f"{k}.{key}"
    np.testing.assert_array_equal(full.weights, resumed.weights)
    assert [r["2d_d_loss" if descriptor == "2d" else "3d_d_loss"] for r in full.history] == [
        r["2d_d_loss" if descriptor == "2d" else "3d_d_loss"] for r in resumed.history
    ]


def test_ess_never_below_the_guard_in_a_toy_run(tmp_path):
    data = _data(24, seed=4)
    tr = Trainer(TrainConfig("mix", epochs=2, batch_size=8, seed=2), data, tmp_path)
    hist = tr.fit()
    for row in hist:
        assert row["w_ess"] >= rw.DEFAULT_ESS_MIN * len(data) - 1e-6
    # every sample's D is fresh: one eval pass over all of them at the end of the epoch
    for k in ("2d", "3d"):
        np.testing.assert_allclose(tr.d_record[k], tr.discriminate(k, data.array(k)))


def test_literal_sampling_variant_still_available(tmp_path):
    tr = Trainer(TrainConfig("mix", epochs=1, batch_size=8, seed=2, reweight="sample"), _data(16), tmp_path)
    tr.fit()
    np.testing.assert_allclose(tr.weights, rw.literal_weights(tr.d_record["3d"], tr.d_record["2d"]))


def test_bce_objective_still_trains(tmp_path):
    hist = Trainer(TrainConfig("2d", epochs=1, batch_size=4, objective="bce"), _data(8), tmp_path).fit()
    assert np.isfinite(hist[0]["2d_d_loss"]) and "2d_cycle_loss" not in hist[0]


def _bars(n: int, seed: int = 0) -> np.ndarray:
    """Top views with one bright vertical bar each, at n different shifts."""
    top = np.zeros((n, 64, 64), np.uint8)
    for i, x in enumerate(np.linspace(4, 56, n).astype(int)):
        top[i, 8:56, x : x + 4] = 255
    return top


def test_bigan_reconstructs_shifted_bars_better_than_their_mean(tmp_path, objective="ali"):
    """The test that would have caught the collapse: 250 steps of the default recipe on shifted
    bars must reconstruct them better than their mean image does, and each bar must retrieve
    itself."""
    from lcdbench.descriptors.bigan.heldout import heldout_quality

    top = _bars(40)
    train_idx = np.arange(0, 40, 1)
    vox = np.zeros((40, 32, 32, 16), bool)
    data = TrainingSet(top_view=top[train_idx], voxels=vox[train_idx], data_hash="bars")
    tr = Trainer(TrainConfig("2d", epochs=50, batch_size=8, seed=0, width=0.5, objective=objective), data, tmp_path)
    tr.fit()
    m = tr.models["2d"]
    q = heldout_quality("2d", m.encoder, m.decoder, top, top)
    assert q["recon_mae"] < 0.9 * q["mean_image_mae"], q
    assert q["self_retrieval"] >= 0.5, q


def test_loss_weights_capped_with_mean_one_and_order_kept():
    w = rw.softmax_weights(np.r_[np.full(5, 40.0), np.zeros(995)])
    assert (w * 1000).max() > 1000 / 5 - 1  # the five planted samples hold almost everything
    lw = rw.loss_weights(w, cap=5.0)
    assert lw.max() <= 5.0 + 1e-9 and abs(lw.mean() - 1.0) < 1e-9
    np.testing.assert_array_equal(np.argsort(-lw, kind="stable")[:5], np.arange(5))
    np.testing.assert_allclose(rw.loss_weights(np.full(10, 0.1)), np.ones(10))


def test_cosine_schedule_and_gradient_clip_act(tmp_path):
    cfg = TrainConfig("2d", epochs=3, batch_size=4, seed=0, grad_clip=1e-3)
    assert [round(cfg.lr_factor(e), 6) for e in range(3)] == [1.0, 0.55, 0.1]
    assert TrainConfig("2d", epochs=3, lr_schedule="constant").lr_factor(2) == 1.0
    tr = Trainer(cfg, _data(8), tmp_path)
    tr.fit()
    assert [r["lr_factor"] for r in tr.history] == [cfg.lr_factor(e) for e in range(3)]
    assert tr.opt_eg["2d"].param_groups[0]["lr"] == pytest.approx(cfg.lr * 0.1)
    assert tr.opt_d["2d"].param_groups[0]["lr"] == pytest.approx(cfg.d_lr * 0.1)
    assert tr.history[0]["2d_eg_grad_norm"] > 1e-3  # the norm before the clip is what is logged
    from lcdbench.descriptors.bigan.objectives import _update

    p = torch.nn.Parameter(torch.zeros(3))
    opt = torch.optim.SGD([p], lr=1.0)
    norm = _update(opt, (p * torch.tensor([300.0, 400.0, 0.0])).sum(), grad_clip=2.0)
    assert norm == pytest.approx(500.0)
    np.testing.assert_allclose(p.detach().numpy(), [-1.2, -1.6, 0.0], rtol=1e-6)
    with pytest.raises(ConfigError):
        TrainConfig("2d", w_cap=0.5)


def test_resume_refuses_other_config(tmp_path):
    data = _data(4)
    Trainer(TrainConfig("2d", epochs=1, batch_size=2), data, tmp_path).fit()
    with pytest.raises(ConfigError, match="checkpoint"):
        Trainer(TrainConfig("2d", epochs=1, batch_size=4), data, tmp_path)


def test_deterministic_for_a_seed(tmp_path):
    data = _data(4)
    a = Trainer(TrainConfig("3d", epochs=1, batch_size=2, seed=5), data, tmp_path / "a")
    b = Trainer(TrainConfig("3d", epochs=1, batch_size=2, seed=5), data, tmp_path / "b")
    assert a.fit() [0]["3d_d_loss"] == b.fit()[0]["3d_d_loss"]


# -- descriptors ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """Weights of 2d, 3d and mix after one tiny epoch each, exported like the CLI does."""
    root = tmp_path_factory.mktemp("bigan")
    torch.set_num_threads(1)
    data = _data(4)
    paths = {}
    for name in ("2d", "3d", "mix"):
        tr = Trainer(TrainConfig(name, epochs=1, batch_size=2), data, root / name)
        tr.fit()
        paths[name], _ = export_weights(tr, root / "export", {"note": "test"})
    return paths


def _maps(n: int = 5) -> MapBatch:
    d = _data(n, seed=9)
    return MapBatch(top_view=d.top_view, voxels=d.voxels)


def test_shapes_and_dtypes(exported):
    maps = _maps()
    cases = [
        (BiGAN2D({"weights": str(exported["2d"])}), 512),
        (BiGAN3D({"weights": str(exported["3d"])}), 512),
        (Mix({"weights": str(exported["mix"])}), 1024),
        (MixAsync({"weights_2d": str(exported["2d"]), "weights_3d": str(exported["3d"])}), 1024),
    ]
    for desc, dim in cases:
        f = desc.describe(maps)
        assert f.shape == (5, dim) and f.dtype == np.float32, desc.name
        d = desc.distance(f, f)
        assert d.shape == (5, 5)
        assert np.allclose(np.diag(d), 0.0, atol=1e-3)


def test_mix_async_is_concatenation(exported):
    maps = _maps()
    f2 = BiGAN2D({"weights": str(exported["2d"])}).describe(maps)
    f3 = BiGAN3D({"weights": str(exported["3d"])}).describe(maps)
    fm = MixAsync({"weights_2d": str(exported["2d"]), "weights_3d": str(exported["3d"])}).describe(maps)
    np.testing.assert_array_equal(fm, np.concatenate([f2, f3], axis=1))


def test_batching_does_not_change_features(exported):
    maps = _maps(5)
    a = Mix({"weights": str(exported["mix"]), "batch_size": 2}).describe(maps)
    b = Mix({"weights": str(exported["mix"]), "batch_size": 64}).describe(maps)
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)


def test_features_identical_after_save_and_load(tmp_path):
    data = _data(4)
    tr = Trainer(TrainConfig("2d", epochs=1, batch_size=2), data, tmp_path / "t")
    tr.fit()
    p1, _ = export_weights(tr, tmp_path / "e1", {})
    p2, _ = export_weights(tr, tmp_path / "e2", {})
    maps = _maps()
    f1 = BiGAN2D({"weights": str(p1)}).describe(maps)
    f2 = BiGAN2D({"weights": str(p2)}).describe(maps)
    np.testing.assert_array_equal(f1, f2)
    # the exported (float16) encoder gives the trained encoder's features up to float16 rounding
    from lcdbench.descriptors.bigan.nets import to_input

    enc = tr.models["2d"].encoder.eval()
    with torch.no_grad():
        ref = enc(to_input("2d", maps.top_view)).numpy()
    np.testing.assert_allclose(f1, ref, rtol=0.05, atol=0.05 * np.abs(ref).max())
    assert BiGAN2D({"weights": str(p1)}).identity() == BiGAN2D({"weights": str(p2)}).identity()


def test_wrong_weights_raise_weights_error(tmp_path, exported):
    maps = _maps(2)
    missing = tmp_path / "nope.pt"
    with pytest.raises(WeightsError, match="nope.pt"):
        BiGAN2D({"weights": str(missing)}).describe(maps)
    # a 3d file has no 2D encoder
    with pytest.raises(WeightsError, match="encoder_2d"):
        BiGAN2D({"weights": str(exported["3d"])}).describe(maps)
    # wrong shapes
    blob = torch.load(exported["2d"], weights_only=True)
    blob["encoder_2d"]["fc.weight"] = torch.zeros(3, 3)
    bad = tmp_path / "bad_shape.pt"
    torch.save(blob, bad)
    with pytest.raises(WeightsError, match="bad_shape.pt.*fc.weight"):
        BiGAN2D({"weights": str(bad)}).describe(maps)
    # wrong keys
    blob = torch.load(exported["2d"], weights_only=True)
    blob["encoder_2d"]["extra.weight"] = blob["encoder_2d"].pop("fc.weight")
    badk = tmp_path / "bad_keys.pt"
    torch.save(blob, badk)
    with pytest.raises(WeightsError, match="bad_keys.pt.*keys"):
        BiGAN2D({"weights": str(badk)}).describe(maps)
    # garbage
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(WeightsError, match="junk.pt"):
        load_parts(junk, ("encoder_2d",))


@pytest.mark.parametrize("name", ["2d", "3d", "mix"])
def test_bundled_weights_fit(name):
    from lcdbench.descriptors.bigan.weights import EXPORT_PARTS

    path = WEIGHTS_DIR / f"{name}.pt"
    assert path.exists(), f"bundled weights {path} missing"
    parts = EXPORT_PARTS[name]
    nets = load_parts(path, parts)
    assert set(nets) == set(parts)
    meta = path.with_suffix(".json")
    assert meta.exists(), f"{meta} missing"
    import json

    m = json.loads(meta.read_text())
    for key in ("command", "seed", "epochs", "training_data", "final_losses", "lcdbench_version"):
        assert key in m, key
    assert m["training_data"]["hash"]
    assert not set(m["training_data"]["sequences"]) & {"00", "09", "10"}


# -- the untrained control and held-out figures ------------------------------------------------
@pytest.mark.parametrize("cls", [BiGAN2D, BiGAN3D, Mix, MixAsync])
def test_untrained_control_is_deterministic_for_a_seed(cls):
    maps = _maps(3)
    a = cls({"weights": "untrained"}).describe(maps)
    b = cls({"weights": "untrained"}).describe(maps)
    c = cls({"weights": "untrained", "untrained_seed": 1}).describe(maps)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert cls({"weights": "untrained"}).identity() != cls({"weights": "untrained", "untrained_seed": 1}).identity()
    assert "untrained" in cls({"weights": "untrained"}).identity()


def test_untrained_control_is_where_training_starts(tmp_path):
    """The control's encoder equals the encoder of a training run before its first update."""
    from lcdbench.descriptors.bigan.nets import to_input

    maps = _maps(3)
    tr = Trainer(TrainConfig("mix", epochs=0, seed=0), _data(4), tmp_path)
    enc = tr.models["2d"].encoder.eval()
    with torch.no_grad():
        want = enc(to_input("2d", maps.top_view)).numpy()
    got = Mix({"weights": "untrained"}).describe(maps)[:, :512]
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def test_heldout_metrics_match_an_independent_recomputation():
    from lcdbench.descriptors.bigan.heldout import quality_metrics

    rng = np.random.default_rng(0)
    x = np.where(rng.random((6, 4, 4, 2)) < 0.3, 1.0, -1.0).astype(np.float32)
    recon = x.copy()
    recon[0] = x[3]  # map 0 reconstructs as map 3: retrieves 3, not within 2 frames of 0
    recon[1] = -x[1]  # map 1 reconstructs as its negative
    recon += 0.05
    mean_image = x.mean(0)
    q = quality_metrics("3d", x, recon, mean_image)
    # by hand / loops
    assert q["recon_mae"] == pytest.approx(sum(abs(float(a) - float(b)) for a, b in zip(recon.ravel(), x.ravel())) / x.size)
    assert q["mean_image_mae"] == pytest.approx(float(np.mean([abs(x[i] - mean_image).mean() for i in range(6)])))
    hits = 0
    for i in range(6):
        d = [np.abs(recon[i] - x[j]).sum() for j in range(6)]
        hits += abs(int(np.argmin(d)) - i) <= 2
    assert q["self_retrieval"] == pytest.approx(hits / 6)
    tp = fp = fn = 0
    for r, t in zip(recon.ravel() > 0, x.ravel() > 0):
        tp += r and t
        fp += r and not t
        fn += t and not r
    assert q["voxel_f1"] == pytest.approx(2 * tp / (2 * tp + fp + fn))
    assert q["self_retrieval"] < 1.0 and q["voxel_f1"] < 1.0


# -- training data helpers --------------------------------------------------------------------
def test_parse_sequences_and_augmentation():
    from lcdbench.descriptors.bigan.data import AUG_HEADING_RAD, AUG_TRANSLATION_M, augmented_viewpoints
    from lcdbench.training import parse_sequences

    assert parse_sequences("01-08") == ["01", "02", "03", "04", "05", "06", "07", "08"]
    assert parse_sequences("01,03") == ["01", "03"]
    with pytest.raises(ConfigError):
        parse_sequences("05-02")
    true = np.zeros((200, 3))
    a0 = augmented_viewpoints(true, "01", seed=0, copy=0)
    a1 = augmented_viewpoints(true, "01", seed=0, copy=1)
    assert not np.allclose(a0, a1)
    np.testing.assert_array_equal(a0, augmented_viewpoints(true, "01", seed=0, copy=0))
    assert np.abs(a0[:, :2]).max() <= AUG_TRANSLATION_M and np.abs(a0[:, :2]).max() > 0.5 * AUG_TRANSLATION_M
    assert np.abs(a0[:, 2]).max() <= AUG_HEADING_RAD


def test_training_refuses_test_sequences():
    from lcdbench.descriptors.bigan.data import load_training_set

    with pytest.raises(ConfigError, match="test sequences"):
        load_training_set("sim", ["01", "10"])


def test_plugins_import_without_torch():
    import subprocess
    import sys

    code = "import sys, lcdbench.descriptors.bigan.plugins as p; p.Mix(); print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
