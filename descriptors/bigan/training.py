"""BiGAN training: independent 2D / 3D BiGANs and the synchronous pair of Algorithm 1.

The objective of each update is in objectives.py: `ali` (default, the authors' recipe:
least-squares losses, joint + marginal discriminators, L1 cycle loss weighted `cycle_weight`)
or `bce` (the plain BiGAN of the paper's equation). Adam, beta1 0.5: En + De at lr 1e-3 (the
authors use 2e-4; on this data and CPU budget 2e-4 learnt 3-4x slower in a probe, see the
weights README), the discriminators at `d_lr` 2e-4. Stabilisers (10-epoch runs at one lr 1e-3
blew up in single epochs: 3D D loss 0.2 -> 102 at epoch 5, mix 0.2 -> 572 at epoch 8):
the discriminators' slower lr, a cosine decay of both lrs to `lr_final` x their start over the
run (`lr_schedule`), a global gradient-norm
clip `grad_clip` on every update, and for `mix` a cap `w_cap` on the per-sample loss weights.

Synchronous training (Algorithm 1, descriptor `mix`): sample weights start uniform. Each epoch
visits the data in a random order; for each batch the 3D BiGAN is updated on its voxel maps,
then the 2D BiGAN on the top views of the same samples. At the epoch's end one eval-mode pass
records D3D = D(M3D, En(M3D)) and D2D = D(M2D, En(M2D)) for **every** sample (no stale
values), U and W follow eq. 4-5 with the remedy of reweight.py, and W acts in the next epoch:

- `reweight="loss"` (default): per-sample loss weights N * W_i (mean 1, capped at `w_cap`) on
  the data terms of both BiGANs, uniform random order; W from `guarded_weights` (D floor,
  temperature, ESS guard).
- `reweight="sample"`: Algorithm 1's literal W as sampling probabilities with replacement (the
  first bundled run; degenerate: ESS 1-4 of 10 200).
- `reweight="none"`: D recorded every epoch, W kept uniform (synchronous updates only).

The effective sample size of W and the temperature used are logged every epoch (`w_ess`,
`w_temperature` in losses.csv). With a held-out set (maps the training never sees), every
epoch also logs the held-out reconstruction error of each BiGAN.

Everything random flows from `seed`: network initialisation, one torch.Generator for the epoch
order and the latent samples, and the global torch RNG for dropout; their states go into the
checkpoint written after every epoch, so a resumed run ends bitwise where an uninterrupted one
does (on CPU, same thread count).
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lcdbench.errors import ConfigError, WeightsError
from lcdbench.progress import progress
from lcdbench.training import (check_resumable, data_label, load_torch, resolve_device, save_png, save_torch,
                               write_history_csv)

from . import reweight as rw
from .kinds import KINDS
from .nets import build_models, to_input
from .objectives import OBJECTIVES, STEPS, familiarity

log = logging.getLogger(__name__)

#: Map input of each BiGAN kind.
INPUT_OF = {"2d": "top_view", "3d": "voxels"}
REWEIGHT_MODES = ("sample", "loss", "none")
LR_SCHEDULES = ("cosine", "constant")
CHECKPOINT = "checkpoint.pt"
CHECKPOINT_FORMAT = "lcdbench-bigan-checkpoint-2"
CURVES_CSV = "losses.csv"
CURVES_PNG = "losses.png"
#: Samples used for the per-epoch reconstruction error in the loss curves.
RECON_PROBE = 64
#: Training maps (evenly spaced) over which batch-norm statistics are recomputed each epoch.
BN_RECALIBRATION_MAPS = 2048


@dataclass
class TrainConfig:
    """Hyper-parameters of one training run (all of it goes into the checkpoint and metadata)."""

    descriptor: str
    epochs: int = 8
    batch_size: int = 64
    lr: float = 1e-3
    d_lr: float = 2e-4
    lr_schedule: str = "cosine"
    lr_final: float = 0.1
    grad_clip: float = 10.0
    beta1: float = 0.5
    seed: int = 0
    objective: str = "ali"
    cycle_weight: float = 50.0
    latent_cycle_weight: float = 1.0
    side_weight: float = 1.0
    gen_updates: int = 1
    width: float = 1.0
    reweight: str = "loss"
    d_floor: float = rw.DEFAULT_D_FLOOR
    temperature: float = rw.DEFAULT_TEMPERATURE
    ess_min: float = rw.DEFAULT_ESS_MIN
    w_cap: float = rw.DEFAULT_W_CAP

    def __post_init__(self) -> None:
        if self.descriptor not in KINDS:
            raise ConfigError(f"unknown trainable descriptor {self.descriptor!r}; known: {', '.join(KINDS)}")
        if self.reweight not in REWEIGHT_MODES:
            raise ConfigError(f"reweight must be one of {REWEIGHT_MODES}, got {self.reweight!r}")
        if self.objective not in OBJECTIVES:
            raise ConfigError(f"objective must be one of {OBJECTIVES}, got {self.objective!r}")
        if self.epochs < 0 or self.batch_size < 2:
            raise ConfigError(f"need epochs >= 0 and batch_size >= 2, got {self.epochs}, {self.batch_size}")
        if self.gen_updates < 1 or self.width <= 0 or min(self.cycle_weight, self.latent_cycle_weight) < 0 or self.temperature <= 0:
            raise ConfigError("need gen_updates >= 1, width > 0, cycle_weight >= 0 and temperature > 0")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ConfigError(f"lr_schedule must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}")
        if min(self.lr, self.d_lr) <= 0 or not 0 < self.lr_final <= 1 or self.grad_clip < 0 or self.w_cap < 1:
            raise ConfigError("need lr, d_lr > 0, 0 < lr_final <= 1, grad_clip >= 0 and w_cap >= 1")
        if not 0 < self.d_floor <= 1 or not 0 <= self.ess_min <= 1:
            raise ConfigError(f"need 0 < d_floor <= 1 and 0 <= ess_min <= 1, got {self.d_floor}, {self.ess_min}")

    def identity(self) -> dict[str, Any]:
        """The fields that must match for a checkpoint to be resumed (all but epochs: a run may
        be extended; its remaining epochs then follow the cosine of the new horizon, and the
        factor used in every epoch is logged as `lr_factor`)."""
        d = asdict(self)
        d.pop("epochs")
        return d

    def lr_factor(self, epoch: int) -> float:
        """Multiplier of both learning rates in epoch `epoch` (0-based)."""
        if self.lr_schedule == "constant" or self.epochs <= 1:
            return 1.0
        return float(self.lr_final + (1.0 - self.lr_final) * 0.5 * (1.0 + np.cos(np.pi * epoch / (self.epochs - 1))))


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


class Trainer:
    """Trains the BiGAN(s) of one descriptor, checkpointing into `out_dir` after every epoch.

    Construct, then `fit()`: when `out_dir` holds a checkpoint of the same configuration and
    data, training continues from it.
    """

    def __init__(
        self, config: TrainConfig, data: TrainingSet, out_dir: str | Path, device: str = "cpu",
        heldout: TrainingSet | None = None,
    ) -> None:
        self.cfg = config
        self.data = data
        self.heldout = heldout
        self.out = Path(out_dir)
        self.device = resolve_device(device)
        self.kinds = KINDS[config.descriptor]
        n = len(data)
        if n < 2:
            raise ConfigError(f"need at least 2 training samples, got {n}")
        for k in self.kinds:
            data.array(k)
        marginals = config.objective == "ali"
        self.models = {k: m.to(self.device) for k, m in build_models(self.kinds, config.seed, config.width, marginals).items()}
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed + 2)
            # The global RNG (dropout) belongs to this trainer while it trains: swapped in per epoch.
            self.torch_rng = torch.get_rng_state()
        betas = (config.beta1, 0.999)
        self.opt_d = {
            k: torch.optim.Adam([p for d in m.discriminators() for p in d.parameters()], config.d_lr, betas=betas)
            for k, m in self.models.items()
        }
        self.opt_eg = {
            k: torch.optim.Adam([*m.encoder.parameters(), *m.decoder.parameters()], config.lr, betas=betas)
            for k, m in self.models.items()
        }
        self.gen = torch.Generator().manual_seed(config.seed + 1)
        self.epoch = 0
        self.weights = np.full(n, 1.0 / n)
        self.d_record = {k: np.full(n, 0.5) for k in self.kinds}
        self.temperature = float(config.temperature)
        self.history: list[dict[str, float]] = []
        self.wall_s = 0.0
        self.resumed_from: int | None = None
        if (self.out / CHECKPOINT).exists():
            self._load_checkpoint()

    # -- one step -------------------------------------------------------------------------------
    def step(self, kind: str, x: torch.Tensor, loss_weights: torch.Tensor | None = None) -> dict[str, float]:
        """One update of BiGAN `kind` on batch x under the configured objective."""
        m = self.models[kind]
        z = torch.randn(x.shape[0], m.latent, generator=self.gen).to(self.device)
        c = self.cfg
        return STEPS[c.objective](
            m, self.opt_d[kind], self.opt_eg[kind], x, z, loss_weights,
            cycle_weight=c.cycle_weight, latent_cycle_weight=c.latent_cycle_weight,
            side_weight=c.side_weight, gen_updates=c.gen_updates, grad_clip=c.grad_clip,
        )

    @torch.no_grad()
    def discriminate(self, kind: str, maps: np.ndarray, batch: int = 256) -> np.ndarray:
        """D(x, En(x)) in [0, 1] for every map, networks in eval mode (Algorithm 1's D3D / D2D)."""
        m = self.models[kind]
        m.eval()
        out = np.empty(len(maps), np.float64)
        try:
            for s in range(0, len(maps), batch):
                x = to_input(kind, maps[s : s + batch]).to(self.device)
                out[s : s + batch] = familiarity(self.cfg.objective, m.disc(x, m.encoder(x))).double().cpu().numpy()
        finally:
            m.train()
        return out

    @torch.no_grad()
    def reconstruction_error(self, kind: str, maps: np.ndarray) -> float:
        """Mean |De(En(x)) - x| over `maps` (eval mode, [-1, 1] input scale)."""
        m = self.models[kind]
        m.eval()
        total = 0.0
        try:
            for s in range(0, len(maps), 256):
                x = to_input(kind, maps[s : s + 256]).to(self.device)
                total += float((m.decoder(m.encoder(x)) - x).abs().sum())
        finally:
            m.train()
        return total / (len(maps) * int(np.prod(maps.shape[1:])))

    # -- epochs ---------------------------------------------------------------------------------
    def _epoch_order(self) -> np.ndarray:
        n = len(self.data)
        sampled = len(self.kinds) > 1 and self.cfg.reweight == "sample" and self.epoch > 0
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
        factor = self.cfg.lr_factor(self.epoch)
        for opts, base in ((self.opt_d, self.cfg.d_lr), (self.opt_eg, self.cfg.lr)):
            for o in opts.values():
                for g in o.param_groups:
                    g["lr"] = base * factor
        order = self._epoch_order()
        n = len(self.data)
        batches = np.array_split(order, max(1, int(np.ceil(n / self.cfg.batch_size))))
        sync = len(self.kinds) > 1
        lw_all = None
        if sync and self.cfg.reweight == "loss" and self.epoch > 0:
            lw_all = torch.from_numpy(rw.loss_weights(self.weights, self.cfg.w_cap)).float()
        sums: dict[str, float] = {}
        for idx in progress(batches, desc=f"train {self.cfg.descriptor} epoch {self.epoch + 1}/{self.cfg.epochs}", unit="batch"):
            lw = None if lw_all is None else lw_all[idx].to(self.device)
            for k in self.kinds:
                x = to_input(k, self.data.array(k)[idx]).to(self.device)
                for key, v in self.step(k, x, lw).items():
                    sums[f"{k}_{key}"] = sums.get(f"{k}_{key}", 0.0) + v * len(idx)
        row: dict[str, float] = {"epoch": float(self.epoch + 1), "lr_factor": factor}
        row.update({key: v / len(order) for key, v in sums.items()})
        for k in self.kinds:
            self.recalibrate_batch_norm(k)
            row[f"{k}_recon_l1"] = self.reconstruction_error(k, self.data.array(k)[:RECON_PROBE])
            if self.heldout is not None:
                row[f"{k}_heldout_recon_mae"] = self.reconstruction_error(k, self.heldout.array(k))
        if sync:
            self.reweight()
            row["w_max"] = float(self.weights.max())
            row["w_ess"] = rw.effective_sample_size(self.weights)
            row["w_temperature"] = self.temperature
        self.epoch += 1
        dt = time.perf_counter() - t0
        self.wall_s += dt
        row["epoch_s"] = dt
        self.history.append(row)
        return row

    @torch.no_grad()
    def recalibrate_batch_norm(self, kind: str) -> None:
        """Recompute the running statistics of En's and De's batch norms as exact averages over
        BN_RECALIBRATION_MAPS training maps (En on x, then De on En(x)), so that eval mode (the
        descriptor, the held-out figures) uses the final weights' statistics instead of an
        exponential average over the last few batches."""
        m = self.models[kind]
        maps = self.data.array(kind)
        idx = np.linspace(0, len(maps) - 1, min(len(maps), BN_RECALIBRATION_MAPS)).astype(np.int64)
        for net, feed in ((m.encoder, None), (m.decoder, m.encoder)):
            bns = [b for b in net.modules() if isinstance(b, torch.nn.modules.batchnorm._BatchNorm)]
            saved = [b.momentum for b in bns]
            for b in bns:
                b.reset_running_stats()
                b.momentum = None  # cumulative average
            net.train()
            if feed is not None:
                feed.eval()
            for s in range(0, len(idx), 256):
                x = to_input(kind, maps[idx[s : s + 256]]).to(self.device)
                net(feed(x) if feed is not None else x)
            for b, mom in zip(bns, saved):
                b.momentum = mom
        m.train()

    def reweight(self) -> None:
        """Algorithm 1's end of epoch: D of every sample (one eval pass), then W (module docstring)."""
        for k in self.kinds:
            self.d_record[k] = self.discriminate(k, self.data.array(k))
        d3, d2 = self.d_record["3d"], self.d_record["2d"]
        c = self.cfg
        if c.reweight == "sample":
            self.weights, self.temperature = rw.literal_weights(d3, d2), 1.0
        elif c.reweight == "loss":
            self.weights, self.temperature = rw.guarded_weights(d3, d2, c.d_floor, c.temperature, c.ess_min)
        else:
            self.weights = np.full(len(d3), 1.0 / len(d3))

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
            "format": CHECKPOINT_FORMAT,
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
            "temperature": self.temperature,
            "d_record": {k: torch.from_numpy(v) for k, v in self.d_record.items()},
            "history": self.history,
            "wall_s": self.wall_s,
        }

    def save_checkpoint(self) -> Path:
        """Write the checkpoint atomically into the out folder."""
        return save_torch(self.out / CHECKPOINT, self.state())

    def _load_checkpoint(self) -> None:
        path = self.out / CHECKPOINT
        st = load_torch(path, CHECKPOINT_FORMAT, "BiGAN checkpoint", self.device)
        check_resumable(path, st, self.cfg.identity(), self.data.data_hash)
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
        self.temperature = float(st.get("temperature", self.cfg.temperature))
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
        write_history_csv(self.history, csv_path)
        _plot_curves(self.history, self.kinds, self.cfg.descriptor, data_label(self.data.info.get("dataset")), png_path)
        return csv_path, png_path


def _plot_curves(history: list[dict[str, float]], kinds: tuple[str, ...], name: str, label: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [r["epoch"] for r in history]
    sync = any("w_ess" in r for r in history)
    n_ax = len(kinds) + int(sync)
    fig, axes = plt.subplots(1, n_ax, figsize=(5.5 * n_ax, 3.6), squeeze=False)
    curves = (("d_loss", "D loss"), ("eg_loss", "En+De loss"), ("cycle_loss", "cycle L1"),
              ("recon_l1", "|De(En(x)) - x| train"), ("heldout_recon_mae", "|De(En(x)) - x| held-out"))
    for ax, k in zip(axes[0], kinds):
        for key, label in curves:
            vals = [r.get(f"{k}_{key}", np.nan) for r in history]
            if np.isfinite(vals).any():
                ax.plot(ep, vals, marker="o", label=label)
        ax.set_title(f"{name}: {k.upper()} BiGAN ({label})")
        ax.set_xlabel("epoch")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    if sync:
        ax = axes[0][-1]
        ax.plot(ep, [r.get("w_ess", np.nan) for r in history], marker="o", label="ESS of W")
        ax.set_yscale("log")
        ax.set_title(f"{name}: Algorithm 1 effective sample size")
        ax.set_xlabel("epoch")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    save_png(fig, path)
