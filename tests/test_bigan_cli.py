"""`lcdbench train` and `lcdbench show recon` end to end on tiny synthetic maps."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

torch = pytest.importorskip("torch")

from lcdbench.cli import cli  # noqa: E402
from lcdbench.descriptors.bigan import data as bigan_data  # noqa: E402
from lcdbench.descriptors.bigan.training import TrainingSet  # noqa: E402
from lcdbench.frames import hash_arrays  # noqa: E402
from lcdbench.maps import MapBatch  # noqa: E402


def _tiny(*args, **kwargs) -> TrainingSet:
    rng = np.random.default_rng(0)
    top = (rng.random((4, 64, 64)) < 0.2).astype(np.uint8) * 255
    vox = rng.random((4, 32, 32, 16)) < 0.1
    return TrainingSet(top, vox, hash_arrays(top, vox), {"dataset": "synthetic", "sequences": ["01"]})


@pytest.fixture
def trained(tmp_path, monkeypatch):
    monkeypatch.setattr(bigan_data, "load_training_set", _tiny)
    monkeypatch.setattr(bigan_data, "load_heldout_set", lambda *a, **k: _tiny())
    monkeypatch.setenv("LCDBENCH_PROGRESS", "0")
    out, exp = tmp_path / "run", tmp_path / "weights"
    args = ["train", "-d", "2d", "--epochs", "1", "--batch-size", "2", "--out", str(out), "--export", str(exp)]
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 0, r.output
    return out, exp, args


def test_train_exports_weights_and_metadata(trained):
    out, exp, _ = trained
    assert (out / "checkpoint.pt").exists()
    for f in ("2d.pt", "2d.json", "2d_losses.csv", "2d_losses.png"):
        assert (exp / f).exists(), f
    meta = json.loads((exp / "2d.json").read_text())
    assert meta["epochs"] == 1 and meta["seed"] == 0
    assert meta["command"].startswith("lcdbench ")
    assert meta["training_data"]["hash"] == _tiny().data_hash
    assert np.isfinite(meta["final_losses"]["2d_d_loss"])
    assert meta["weights_sha256_16"]
    held = meta["heldout"]["2d"]
    for key in ("recon_mae", "mean_image_mae", "self_retrieval", "n_maps"):
        assert key in held, key
    assert meta["n_maps"] == 4 and meta["parameters"]["2d"]["encoder"] > 0
    # float16 storage
    blob = torch.load(exp / "2d.pt", weights_only=True)
    assert blob["encoder_2d"]["fc.weight"].dtype == torch.float16


def test_train_resumes(trained):
    out, exp, args = trained
    args = [a if a != "1" else "2" for a in args]
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 0, r.output
    assert "resuming" in r.output
    assert json.loads((exp / "2d.json").read_text())["epochs"] == 2


def test_train_refuses_test_sequences():
    r = CliRunner().invoke(cli, ["train", "-d", "2d", "--sequences", "08-09", "--epochs", "1"])
    assert r.exit_code == 2
    assert "test sequences" in r.output


def test_show_recon(trained, tmp_path, monkeypatch):
    _, exp, _ = trained
    import lcdbench.mapping as mapping
    import lcdbench.registry as registry

    class _Seq:
        poses = np.tile(np.eye(4), (5, 1, 1))

    class _DS:
        def open(self, sid):
            return _Seq()

    def fake_extract(seq, vps, spec, inputs, **kw):
        return {k: MapBatch(top_view=np.random.default_rng(1).integers(0, 255, (5, 64, 64), dtype=np.uint8)) for k in vps}

    monkeypatch.setattr(mapping, "extract_maps", fake_extract)
    monkeypatch.setattr(registry, "create_dataset", lambda spec: _DS())
    png = tmp_path / "recon.png"
    r = CliRunner().invoke(cli, ["show", "recon", "-d", "2d", "-o", str(png), "--weights", str(exp / "2d.pt"),
                                 "--sequences", "00", "--per-sequence", "2"])
    assert r.exit_code == 0, r.output
    assert png.stat().st_size > 2000


def test_train_from_snapshot(trained, tmp_path):
    out, _, _ = trained
    snap = out / "train_data.npz"
    assert snap.exists()
    from lcdbench.descriptors.bigan.data import load_training_snapshot

    d = load_training_snapshot(snap)
    ref = _tiny()
    np.testing.assert_array_equal(d.top_view, ref.top_view)
    np.testing.assert_array_equal(d.voxels, ref.voxels)
    assert d.data_hash == ref.data_hash
    r = CliRunner().invoke(cli, ["train", "-d", "3d", "--epochs", "1", "--batch-size", "2", "--data", str(snap),
                                 "--out", str(tmp_path / "r3"), "--export", str(tmp_path / "w3")])
    assert r.exit_code == 0, r.output
    meta = json.loads((tmp_path / "w3" / "3d.json").read_text())
    assert meta["training_data"]["hash"] == ref.data_hash
    assert meta["training_data"]["snapshot"] == "train_data.npz"


def test_bad_snapshot_is_data_error(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"garbage")
    r = CliRunner().invoke(cli, ["train", "-d", "2d", "--data", str(bad), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2
    assert "bad.npz" in r.output


def test_train_metadata_says_simulated_from_the_dataset_plugin(trained, monkeypatch):
    _, exp, _ = trained
    assert json.loads((exp / "2d.json").read_text())["simulated"] is True  # the default dataset, sim
    import lcdbench.registry as registry
    from lcdbench.training import data_label, dataset_is_simulated

    class _Rendered:
        simulated = True

    real = registry.load
    monkeypatch.setattr(registry, "load", lambda kind, name: _Rendered if name == "rendered" else real(kind, name))
    assert dataset_is_simulated("rendered:/some/where") is True
    assert dataset_is_simulated("kitti:/data/kitti") is False
    assert dataset_is_simulated("sim:frames=5") is True
    assert dataset_is_simulated("synthetic") is None  # no such plugin: unknown, not a guess
    # the training figures' titles say the same, and only simulated data is called simulated
    assert data_label("sim:frames=5") == "SIMULATED training data"
    assert data_label("kitti:/data/kitti") == "training data: kitti"
    assert data_label("synthetic") == data_label(None) == "training data of unknown origin"


def test_trainable_descriptors_come_from_the_plugin():
    from lcdbench.cli.train import command
    from lcdbench.descriptors.bigan.kinds import KINDS, TRAINABLE

    opt = next(p for p in command.params if p.name == "descriptor")
    assert tuple(opt.type.choices) == (*TRAINABLE, "overlaptransformer") and TRAINABLE == tuple(KINDS)
    r = CliRunner().invoke(cli, ["train", "-d", "mix-async", "--epochs", "1"])
    assert r.exit_code == 2
