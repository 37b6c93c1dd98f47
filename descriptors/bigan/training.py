"""BiGAN training: independent 2D / 3D BiGANs and the synchronous pair of Algorithm 1.

Objective (PAPER.md Step 2): min over En, De, max over D of
V = E_x[log D(x, En(x))] + E_z[log(1 - D(De(z), z))], z ~ N(0, I). D maximises V (binary cross
entropy with labels 1 for (x, En(x)) and 0 for (De(z), z)); En and De use the standard
*non-saturating* form, i.e. they minimise the cross entropy with the labels swapped
(-log(1 - D(x, En(x))) - log D(De(z), z)) instead of minimising V itself, whose gradients vanish
early in training. Adam, lr 2e-4, beta1 0.5, for both players. One step = one D update, then
one joint En + De update on the same batch.

Synchronous training (Algorithm 1, descriptor `mix`): sample weights start uniform. Each epoch
visits the data in a random order; for each batch the 3D BiGAN is updated on its voxel maps, then
the 2D BiGAN on the top views of the same samples; after each update D3D = D(M3D, En(M3D)) and
D2D = D(M2D, En(M2D)) are recorded per sample (networks in eval mode, no dropout). At the epoch's
end U = ((D3D + D2D) / 2)^-1 and W = softmax(U) (stable; reweight.py). W acts in the next epoch
as **sampling probabilities** (default, `reweight="sample"`): the epoch draws N samples with
replacement with probabilities W. Sampling was chosen over loss weights because W = softmax(U)
can be very peaked (U ranges over [1, 1e12]): as loss weights (scaled by N so the loss keeps its
scale) a few batches would carry gradients thousands of times larger than the rest and Adam's
moment estimates would be dominated by them, whereas sampling keeps every batch an ordinary,
unweighted mini-batch (batch-norm statistics and the loss scale stay as in plain training) and
only changes how often each sample is seen. `reweight="loss"` (per-sample loss weights W_i * N on
the data terms, uniform permutation each epoch) and `reweight="none"` are available for study.
Samples not drawn in an epoch keep the D values recorded when they were last seen.

Everything random flows from `seed`: network initialisation, one torch.Generator for the epoch
order and the latent samples, and the global torch RNG for dropout; their states go into the
checkpoint written after every epoch, so a resumed run ends bitwise where an uninterrupted one
does (on CPU, same thread count).
"""

from __future__ import annotations

import csv
import io
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from lcdbench.errors import ConfigError, WeightsError
from lcdbench.progress import progress
from lcdbench.storage import atomic_write_bytes

from . import reweight as rw
from .nets import BiGAN, to_input

log = logging.getLogger(__name__)

#: Which BiGANs each trainable descriptor trains, in update order (3D before 2D, Algorithm 1).
KINDS = {"2d": ("2d",), "3d": ("3d",), "mix": ("3d", "2d")}
#: Map input of each BiGAN kind.
INPUT_OF = {"2d": "top_view", "3d": "voxels"}
REWEIGHT_MODES = ("sample", "loss", "none")
CHECKPOINT = "checkpoint.pt"
CURVES_CSV = "losses.csv"
CURVES_PNG = "losses.png"
#: Samples used for the per-epoch reconstruction error in the loss curves.
RECON_PROBE = 64


@dataclass
class TrainConfig:
    """Hyper-parameters of one training run (all of it goes into the checkpoint and metadata)."""

    descriptor: str
    epochs: int = 8
    batch_size: int = 64
    lr: float = 2e-4
    beta1: float = 0.5
    seed: int = 0
    reweight: str = "sample"

    def __post_init__(self) -> None:
        if self.descriptor not in KINDS:
            raise ConfigError(f"unknown trainable descriptor {self.descriptor!r}; known: {', '.join(KINDS)}")
        if self.reweight not in REWEIGHT_MODES:
            raise ConfigError(f"reweight must be one of {REWEIGHT_MODES}, got {self.reweight!r}")
        if self.epochs < 0 or self.batch_size < 2:
            raise ConfigError(f"need epochs >= 0 and batch_size >= 2, got {self.epochs}, {self.batch_size}")

    def identity(self) -> dict[str, Any]:
        """The fields that must match for a checkpoint to be resumed (all but epochs)."""
        d = asdict(self)
        d.pop("epochs")
        return d


@dataclass
class TrainingSet:
    """Training maps: top views (N, 64, 64) uint8 and/or voxels (N, 32, 32, 16) bool."""

    top_view: np.ndarray | None
    voxels: np.ndarray | None
    data_hash: str
    info: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        a = self.top_view if self.top_view is not None else self.voxels
        return 0 if a is None else int(a.shape[0])

    def array(self, kind: str) -> np.ndarray:
        """The maps the BiGAN `kind` trains on."""
        a = getattr(self, INPUT_OF[kind])
        if a is None:
            raise ConfigError(f"training set has no {INPUT_OF[kind]} maps (needed by the {kind} BiGAN)")
        return a


def resolve_device(device: str) -> torch.device:
    """'auto' -> cuda when available, else cpu; 'cuda' without a GPU is a ConfigError."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cuda" and not torch.cuda.is_available():
        raise ConfigError("--device cuda asked for, but torch sees no CUDA device")
    return torch.device(device)


def _bce(logits: torch.Tensor, target: float, weights: torch.Tensor | None = None) -> torch.Tensor:
    t = torch.full_like(logits, target)
    if weights is None:
        return F.binary_cross_entropy_with_logits(logits, t)
    per = F.binary_cross_entropy_with_logits(logits, t, reduction="none")
    return (per * weights).mean()


class Trainer:
    """Trains the BiGAN(s) of one descriptor, checkpointing into `out_dir` after every epoch.

    Construct, then `fit()`: when `out_dir` holds a checkpoint of the same configuration and
    data, training continues from it.
    """

    def __init__(self, config: TrainConfig, data: TrainingSet, out_dir: str | Path, device: str = "cpu") -> None:
        self.cfg = config
        self.data = data
        self.out = Path(out_dir)
        self.device = resolve_device(device)
        self.kinds = KINDS[config.descriptor]
        n = len(data)
        if n < 2:
            raise ConfigError(f"need at least 2 training samples, got {n}")
        for k in self.kinds:
            data.array(k)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            self.models = {k: BiGAN(k).to(self.device) for k in self.kinds}
            # The global RNG (dropout) belongs to this trainer while it trains: swapped in per epoch.
            self.torch_rng = torch.get_rng_state()
        betas = (config.beta1, 0.999)
        self.opt_d = {k: torch.optim.Adam(m.disc.parameters(), config.lr, betas=betas) for k, m in self.models.items()}
        self.opt_eg = {
            k: torch.optim.Adam([*m.encoder.parameters(), *m.decoder.parameters()], config.lr, betas=betas)
            for k, m in self.models.items()
        }
        self.gen = torch.Generator().manual_seed(config.seed + 1)
        self.epoch = 0
        self.weights = np.full(n, 1.0 / n)
        self.d_record = {k: np.full(n, 0.5) for k in self.kinds}
        self.history: list[dict[str, float]] = []
        self.wall_s = 0.0
        self.resumed_from: int | None = None
        if (self.out / CHECKPOINT).exists():
            self._load_checkpoint()

    # -- one step -------------------------------------------------------------------------------
    def step(self, kind: str, x: torch.Tensor, loss_weights: torch.Tensor | None = None) -> dict[str, float]:
        """One BiGAN update on batch x: D ascent, then the joint En + De (non-saturating) step."""
        m = self.models[kind]
        z = torch.randn(x.shape[0], m.latent, generator=self.gen).to(self.device)
        ez = m.encoder(x)
        gx = m.decoder(z)
        real = m.disc(x, ez.detach())
        fake = m.disc(gx.detach(), z)
        loss_d = _bce(real, 1.0, loss_weights) + _bce(fake, 0.0)
        self.opt_d[kind].zero_grad(set_to_none=True)
        loss_d.backward()
        self.opt_d[kind].step()
        real = m.disc(x, ez)
        fake = m.disc(gx, z)
        loss_eg = _bce(real, 0.0, loss_weights) + _bce(fake, 1.0)
        self.opt_eg[kind].zero_grad(set_to_none=True)
        loss_eg.backward()
        self.opt_eg[kind].step()
        return {
            "d_loss": float(loss_d.detach()),
            "eg_loss": float(loss_eg.detach()),
            "d_real": float(torch.sigmoid(real.detach()).mean()),
            "d_fake": float(torch.sigmoid(fake.detach()).mean()),
        }

    @torch.no_grad()
    def discriminate(self, kind: str, x: torch.Tensor) -> np.ndarray:
        """D(x, En(x)) per sample, networks in eval mode (Algorithm 1's D3D / D2D)."""
        m = self.models[kind]
        m.eval()
        try:
            return torch.sigmoid(m.disc(x, m.encoder(x))).double().cpu().numpy()
        finally:
            m.train()

    @torch.no_grad()
    def reconstruction_error(self, kind: str) -> float:
        """Mean |De(En(x)) - x| on the first RECON_PROBE training samples (eval mode)."""
        m = self.models[kind]
        x = to_input(kind, self.data.array(kind)[:RECON_PROBE]).to(self.device)
        m.eval()
        try:
            return float((m.decoder(m.encoder(x)) - x).abs().mean())
        finally:
            m.train()

    # -- epochs ---------------------------------------------------------------------------------
    def _epoch_order(self) -> np.ndarray:
        n = len(self.data)
        sampled = self.cfg.descriptor == "mix" and self.cfg.reweight == "sample" and self.epoch > 0
        if sampled:
            w = torch.from_numpy(self.weights)
            return torch.multinomial(w, n, replacement=True, generator=self.gen).numpy()
        return torch.randperm(n, generator=self.gen).numpy()

    def run_epoch(self) -> dict[str, float]:
        """One epoch over the data (Algorithm 1 for `mix`), then the reweighting."""
        outer = torch.get_rng_state()
        torch.set_rng_state(self.torch_rng)
        try:
            return self._run_epoch()
        finally:
            self.torch_rng = torch.get_rng_state()
            torch.set_rng_state(outer)

    def _run_epoch(self) -> dict[str, float]:
        t0 = time.perf_counter()
        order = self._epoch_order()
        n = len(self.data)
        batches = np.array_split(order, max(1, int(np.ceil(n / self.cfg.batch_size))))
        sync = self.cfg.descriptor == "mix"
        lw_all = None
        if sync and self.cfg.reweight == "loss":
            lw_all = torch.from_numpy(self.weights * n).float()
        sums: dict[str, float] = {}
        for idx in progress(batches, desc=f"train {self.cfg.descriptor} epoch {self.epoch + 1}/{self.cfg.epochs}", unit="batch"):
            lw = None if lw_all is None else lw_all[idx].to(self.device)
            for k in self.kinds:
                x = to_input(k, self.data.array(k)[idx]).to(self.device)
                for key, v in self.step(k, x, lw).items():
                    sums[f"{k}_{key}"] = sums.get(f"{k}_{key}", 0.0) + v * len(idx)
                if sync:
                    self.d_record[k][idx] = self.discriminate(k, x)
        row: dict[str, float] = {"epoch": float(self.epoch + 1)}
        row.update({key: v / len(order) for key, v in sums.items()})
        for k in self.kinds:
            row[f"{k}_recon_l1"] = self.reconstruction_error(k)
        if sync:
            if self.cfg.reweight != "none":
                self.weights = rw.sample_weights(self.d_record["3d"], self.d_record["2d"])
            row["w_max"] = float(self.weights.max())
            row["w_ess"] = rw.effective_sample_size(self.weights)
        self.epoch += 1
        dt = time.perf_counter() - t0
        self.wall_s += dt
        row["epoch_s"] = dt
        self.history.append(row)
        return row

    def fit(self, epochs: int | None = None) -> list[dict[str, float]]:
        """Train up to `epochs` (default: the config's), checkpointing after each epoch."""
        target = self.cfg.epochs if epochs is None else epochs
        if self.epoch >= target:
            log.info("already trained %d epochs (asked for %d): nothing to do", self.epoch, target)
        while self.epoch < target:
            row = self.run_epoch()
            log.info("epoch %d: %s", self.epoch, {k: round(v, 4) for k, v in row.items()})
            self.save_checkpoint()
            self.write_curves()
        return self.history

    # -- checkpoints ----------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        """Everything needed to resume (tensors and plain data only: loads with weights_only)."""
        return {
            "format": "lcdbench-bigan-checkpoint-1",
            "config": self.cfg.identity(),
            "data_hash": self.data.data_hash,
            "epoch": self.epoch,
            "models": {k: m.state_dict() for k, m in self.models.items()},
            "opt_d": {k: o.state_dict() for k, o in self.opt_d.items()},
            "opt_eg": {k: o.state_dict() for k, o in self.opt_eg.items()},
            "gen_state": self.gen.get_state(),
            "torch_rng": self.torch_rng,
            "cuda_rng": torch.cuda.get_rng_state_all() if self.device.type == "cuda" else [],
            "weights": torch.from_numpy(self.weights),
            "d_record": {k: torch.from_numpy(v) for k, v in self.d_record.items()},
            "history": self.history,
            "wall_s": self.wall_s,
        }

    def save_checkpoint(self) -> Path:
        """Write the checkpoint atomically into the out folder."""
        buf = io.BytesIO()
        torch.save(self.state(), buf)
        path = self.out / CHECKPOINT
        atomic_write_bytes(path, buf.getvalue())
        return path

    def _load_checkpoint(self) -> None:
        path = self.out / CHECKPOINT
        try:
            st = torch.load(path, map_location=self.device, weights_only=True)
        except Exception as e:  # noqa: BLE001 - any unreadable file is one clear error
            raise WeightsError(f"{path}: not a readable checkpoint ({type(e).__name__}: {e})") from e
        if not isinstance(st, dict) or st.get("format") != "lcdbench-bigan-checkpoint-1":
            raise WeightsError(f"{path}: not an lcdbench BiGAN checkpoint")
        if st["config"] != self.cfg.identity():
            raise ConfigError(
                f"{path}: checkpoint was trained with {st['config']}, not {self.cfg.identity()}; "
                "use another --out folder or the same options"
            )
        if st["data_hash"] != self.data.data_hash:
            raise ConfigError(f"{path}: checkpoint's training data hash {st['data_hash']} differs from {self.data.data_hash}")
        try:
            for k, m in self.models.items():
                m.load_state_dict(st["models"][k])
                self.opt_d[k].load_state_dict(st["opt_d"][k])
                self.opt_eg[k].load_state_dict(st["opt_eg"][k])
        except (KeyError, RuntimeError, ValueError) as e:
            raise WeightsError(f"{path}: checkpoint does not fit the networks: {e}") from e
        self.gen.set_state(st["gen_state"])
        self.torch_rng = st["torch_rng"]
        if self.device.type == "cuda" and st["cuda_rng"]:
            torch.cuda.set_rng_state_all(st["cuda_rng"])
        self.weights = st["weights"].numpy().astype(np.float64)
        self.d_record = {k: st["d_record"][k].numpy().astype(np.float64) for k in self.kinds}
        self.history = list(st["history"])
        self.epoch = int(st["epoch"])
        self.wall_s = float(st["wall_s"])
        self.resumed_from = self.epoch
        log.info("resumed %s from %s at epoch %d", self.cfg.descriptor, path, self.epoch)

    # -- curves ---------------------------------------------------------------------------------
    def write_curves(self) -> tuple[Path, Path]:
        """Loss curves of all epochs so far as CSV and PNG in the out folder."""
        csv_path, png_path = self.out / CURVES_CSV, self.out / CURVES_PNG
        keys: list[str] = []
        for row in self.history:
            keys += [k for k in row if k not in keys]
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=keys)
        w.writeheader()
        for row in self.history:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
        atomic_write_bytes(csv_path, buf.getvalue().encode())
        _plot_curves(self.history, self.kinds, self.cfg.descriptor, png_path)
        return csv_path, png_path


def _plot_curves(history: list[dict[str, float]], kinds: tuple[str, ...], name: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [r["epoch"] for r in history]
    fig, axes = plt.subplots(1, len(kinds), figsize=(5.5 * len(kinds), 3.6), squeeze=False)
    for ax, k in zip(axes[0], kinds):
        for key, label in (("d_loss", "D loss"), ("eg_loss", "En+De loss (non-sat.)"), ("recon_l1", "|De(En(x)) - x|")):
            ax.plot(ep, [r.get(f"{k}_{key}", np.nan) for r in history], marker="o", label=label)
        ax.set_title(f"{name}: {k.upper()} BiGAN (SIMULATED training data)")
        ax.set_xlabel("epoch")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
