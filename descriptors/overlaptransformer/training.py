"""Training of OverlapTransformer in the harness: the authors' objective and optimiser, seeded,
checkpointed after every epoch and resumable.

The authors' settings (train/training_overlap_transformer_kitti.py) are the defaults: Adam at
lr 5e-6, StepLR (x 0.9 every 5 epochs), 100 epochs, one query per update with 6 positives and
6 negatives, the lazy triplet loss at margin 0.5 (loss.py), the network at the authors' sizes
(nets.Arch). An epoch visits every query that has a positive and a negative once, in a seeded
random order (the authors visit each query of OverlapNet's pair list once an epoch; with
`epoch_queries` an epoch is that many of them, drawn afresh each epoch); positives
and negatives come from data.pairs_by_distance, drawn without replacement from a seeded
torch.Generator (fewer positives than `pos_num`: all of them).

Everything random flows from `seed`: the initialisation (nets.build_network) and one
generator for the epoch order and the draws; its state goes into the checkpoint, so a resumed
run ends where an uninterrupted one does (on CPU, same thread count). The network has no
dropout and no batch norm, so there is no other randomness.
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

from .data import RangeSet, pairs_by_distance
from .loss import MARGIN, lazy_triplet_loss
from .nets import Arch, build_network, to_input

log = logging.getLogger(__name__)

CHECKPOINT = "checkpoint.pt"
CURVES_CSV = "losses.csv"
CURVES_PNG = "losses.png"
CHECKPOINT_FORMAT = "lcdbench-overlaptransformer-checkpoint-1"


@dataclass
class TrainConfig:
    """Hyper-parameters of one training run (all of it goes into the checkpoint and metadata)."""

    epochs: int = 100
    lr: float = 5e-6
    lr_step_epochs: int = 5
    lr_gamma: float = 0.9
    margin: float = MARGIN
    pos_num: int = 6
    neg_num: int = 6
    queries_per_step: int = 1
    #: Queries an epoch visits, a fresh seeded draw each epoch (0 = every eligible query, the
    #: authors'); shorter epochs checkpoint and log more often on a small budget.
    epoch_queries: int = 0
    #: Where negatives come from: "all" (beyond data.NEGATIVE_RADIUS_M in the query's sequence
    #: or any frame of another) or "sequence" (the query's sequence only, as the authors'
    #: per-sequence pair lists; a frame of another simulated city is an easy negative).
    negatives_from: str = "all"
    #: Epochs between the held-out figures on the loss curve (0 = none; the weights JSON has them anyway).
    heldout_every: int = 1
    seed: int = 0
    arch: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.epochs < 0 or self.lr_step_epochs < 1 or min(self.pos_num, self.neg_num, self.queries_per_step) < 1:
            raise ConfigError("overlaptransformer training: need epochs >= 0, lr_step_epochs >= 1 and "
                              "pos_num, neg_num, queries_per_step >= 1")
        if self.negatives_from not in ("all", "sequence"):
            raise ConfigError(f"overlaptransformer training: negatives_from must be 'all' or 'sequence', got {self.negatives_from!r}")
        if self.epoch_queries < 0 or self.heldout_every < 0:
            raise ConfigError("overlaptransformer training: need epoch_queries >= 0 and heldout_every >= 0")
        if not self.lr > 0 or not 0 < self.lr_gamma <= 1 or not self.margin > 0:
            raise ConfigError("overlaptransformer training: need lr > 0, 0 < lr_gamma <= 1 and margin > 0")
        self.arch = Arch.from_dict(dict(self.arch)).as_dict()

    @property
    def network_arch(self) -> Arch:
        """The network's sizes."""
        return Arch.from_dict(self.arch)

    def identity(self) -> dict[str, Any]:
        """The fields a checkpoint must share to be resumed (all but epochs: a run may be extended)."""
        d = asdict(self)
        d.pop("epochs")
        return d

    def lr_at(self, epoch: int) -> float:
        """Learning rate of epoch `epoch` (0-based): StepLR."""
        return float(self.lr * self.lr_gamma ** (epoch // self.lr_step_epochs))


class Trainer:
    """Trains one OverlapTransformer on a data.RangeSet, checkpointing into `out_dir`; `fit()`
    continues from a checkpoint of the same configuration and data found there."""

    def __init__(self, config: TrainConfig, data: RangeSet, out_dir: str | Path, device: str = "cpu",
                 heldout: Any = None) -> None:
        self.cfg = config
        self.data = data
        self.heldout = heldout
        self.out = Path(out_dir)
        self.device = resolve_device(device)
        arch = config.network_arch
        if data.images.shape[1:] != (arch.rows, arch.cols):
            raise ConfigError(f"training range images are {data.images.shape[1:]}, the network reads {(arch.rows, arch.cols)}")
        self.net = build_network(arch, config.seed).to(self.device)
        self.opt = torch.optim.Adam(self.net.parameters(), config.lr)
        self.gen = torch.Generator().manual_seed(config.seed + 1)
        self.positives, self.near = pairs_by_distance(data.xy, data.seq)
        n = len(data)
        self._same_seq = {int(q): np.nonzero(data.seq == q)[0] for q in np.unique(data.seq)}
        pool = (lambda i: len(self._same_seq[int(data.seq[i])])) if config.negatives_from == "sequence" else (lambda i: n)
        self.queries = np.asarray([i for i in range(n) if len(self.positives[i]) and len(self.near[i]) < pool(i)], np.int64)
        if len(self.queries) == 0:
            raise ConfigError("no training frame has both a positive and a negative (see data.py's radii)")
        self.epoch = 0
        self.history: list[dict[str, float]] = []
        self.wall_s = 0.0
        self.resumed_from: int | None = None
        if (self.out / CHECKPOINT).exists():
            self._load_checkpoint()

    # -- one update -------------------------------------------------------------------------
    def _draw(self, pool: np.ndarray, k: int) -> np.ndarray:
        if len(pool) <= k:
            return pool
        return pool[torch.randperm(len(pool), generator=self.gen)[:k].numpy()]

    def negatives(self, i: int) -> np.ndarray:
        """`neg_num` negatives of frame i, drawn uniformly (rejecting its near frames) from every
        frame or, under negatives_from = "sequence", from its sequence's (without replacement)."""
        n, k, near = len(self.data), self.cfg.neg_num, self.near[i]
        if self.cfg.negatives_from == "sequence":
            same = self._same_seq[int(self.data.seq[i])]
            return self._draw(same[~np.isin(same, near)], k)
        out: list[int] = []
        while len(out) < k:
            cand = torch.randint(0, n, (4 * k,), generator=self.gen).numpy()
            ok = cand[~np.isin(cand, near)]
            out += [int(c) for c in ok if c not in out][: k - len(out)]
        return np.asarray(out, np.int64)

    def step(self, queries: np.ndarray) -> dict[str, float]:
        """One Adam update on the lazy triplet loss of `queries` (frame indices)."""
        groups = [(int(i), self._draw(self.positives[int(i)], self.cfg.pos_num), self.negatives(int(i))) for i in queries]
        idx = np.concatenate([np.concatenate([[i], p, n]) for i, p, n in groups])
        self.net.train()
        f = self.net(to_input(self.data.images[idx]).to(self.device))
        losses, s = [], 0
        for _, p, n in groups:
            q, fp, fn = f[s], f[s + 1 : s + 1 + len(p)], f[s + 1 + len(p) : s + 1 + len(p) + len(n)]
            losses.append(lazy_triplet_loss(q, fp, fn, self.cfg.margin))
            s += 1 + len(p) + len(n)
        loss = torch.stack(losses).mean()
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        return {"loss": float(loss.detach()), "active": float(np.mean([float(v.detach()) > 0 for v in losses]))}

    # -- epochs -----------------------------------------------------------------------------
    def run_epoch(self) -> dict[str, float]:
        """One pass over every eligible query (or `epoch_queries` of them) in a seeded random order."""
        t0 = time.perf_counter()
        lr = self.cfg.lr_at(self.epoch)
        for g in self.opt.param_groups:
            g["lr"] = lr
        order = self.queries[torch.randperm(len(self.queries), generator=self.gen).numpy()]
        if self.cfg.epoch_queries:
            order = order[: self.cfg.epoch_queries]
        steps = np.array_split(order, max(1, int(np.ceil(len(order) / self.cfg.queries_per_step))))
        total = active = 0.0
        for qs in progress(steps, desc=f"train overlaptransformer epoch {self.epoch + 1}/{self.cfg.epochs}", unit="step"):
            out = self.step(qs)
            total += out["loss"] * len(qs)
            active += out["active"] * len(qs)
        row: dict[str, float] = {"epoch": float(self.epoch + 1), "lr": lr, "loss": total / len(order),
                                 "active_queries": active / len(order), "steps": float(len(steps))}
        every = self.cfg.heldout_every
        if self.heldout is not None and every and (self.epoch + 1) % every == 0:
            from .heldout import curve_columns, heldout_quality

            row.update(curve_columns(heldout_quality(self.net, self.heldout, str(self.device))))
        self.epoch += 1
        dt = time.perf_counter() - t0
        self.wall_s += dt
        row["epoch_s"] = dt
        self.history.append(row)
        return row

    def fit(self, epochs: int | None = None) -> list[dict[str, float]]:
        """Train up to `epochs` (default: the config's), checkpointing after each epoch."""
        target = self.cfg.epochs if epochs is None else epochs
        while self.epoch < target:
            row = self.run_epoch()
            log.info("epoch %d: %s", self.epoch, {k: round(v, 4) for k, v in row.items()})
            self.save_checkpoint()
            self.write_curves()
        return self.history

    # -- checkpoints ------------------------------------------------------------------------
    def save_checkpoint(self) -> Path:
        """Everything needed to resume (tensors and plain data: loads with weights_only)."""
        return save_torch(self.out / CHECKPOINT, {
            "format": CHECKPOINT_FORMAT, "config": self.cfg.identity(), "data_hash": self.data.data_hash,
            "epoch": self.epoch, "model": self.net.state_dict(), "opt": self.opt.state_dict(),
            "gen_state": self.gen.get_state(), "history": self.history, "wall_s": self.wall_s})

    def _load_checkpoint(self) -> None:
        path = self.out / CHECKPOINT
        st = load_torch(path, CHECKPOINT_FORMAT, "OverlapTransformer checkpoint", self.device)
        check_resumable(path, st, self.cfg.identity(), self.data.data_hash)
        try:
            self.net.load_state_dict(st["model"])
            self.opt.load_state_dict(st["opt"])
        except (KeyError, RuntimeError, ValueError) as e:
            raise WeightsError(f"{path}: checkpoint does not fit the network: {e}") from e
        self.gen.set_state(st["gen_state"])
        self.history, self.epoch, self.wall_s = list(st["history"]), int(st["epoch"]), float(st["wall_s"])
        self.resumed_from = self.epoch
        log.info("resumed overlaptransformer from %s at epoch %d", path, self.epoch)

    def write_curves(self) -> Path:
        """The per-epoch rows so far as CSV in the out folder, and their figure beside it."""
        path = write_history_csv(self.history, self.out / CURVES_CSV)
        plot_curves(self.history, self.out / CURVES_PNG, data_label(self.data.info.get("dataset")))
        return path


def plot_curves(history: list[dict[str, float]], path: Path, label: str) -> None:
    """The loss curve (training loss and the fraction of queries with a violated margin, per
    epoch) and the held-out Recall@1 columns where the rows have them, as a PNG; `label` names the
    training data in the title."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    updates = np.cumsum([r["steps"] for r in history])
    held = sorted({k for r in history for k in r if k.startswith("heldout_") and k.endswith("recall_at_1")})
    fig, axes = plt.subplots(1, 1 + bool(held), figsize=(5.5 * (1 + bool(held)), 3.6), squeeze=False)
    ax = axes[0][0]
    ax.plot(updates, [r["loss"] for r in history], marker=".", label="lazy triplet loss")
    ax.plot(updates, [r["active_queries"] for r in history], marker=".", label="queries with a loss > 0")
    ax.set_title(f"overlaptransformer training ({label})")
    ax.set_xlabel("updates")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    if held:
        ax = axes[0][1]
        for key in held:
            ax.plot(*zip(*[(u, r[key]) for u, r in zip(updates, history) if key in r]), marker="o", label=key)
        ax.set_title("held-out Recall@1")
        ax.set_xlabel("updates")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    save_png(fig, path)
