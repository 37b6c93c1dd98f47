"""One training run of a BiGAN descriptor, end to end: training data (extracted and frozen, or
read from a frozen snapshot), training with resume, held-out quality, provenance metadata and
the export of the weights. `lcdbench train` parses its options and calls `run_training`."""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

#: What each objective is, in the exported metadata.
OBJECTIVE_NOTES = {
    "ali": "the authors' ALI recipe: least squares, joint + marginal discriminators, L1 cycle losses",
    "bce": "BiGAN (the paper's eq.); D: BCE; En+De: standard non-saturating form",
}


def run_training(
    descriptor: str,
    dataset: str,
    sequences: str,
    out_dir: str | Path,
    *,
    seed: int,
    config: dict[str, Any] | None = None,
    device: str = "auto",
    max_samples: int | None = None,
    augment: bool = True,
    heldout_sequence: str = "",
    threads: int = 1,
    data_file: str | Path | None = None,
    export_dir: str | Path | None = None,
    command: str = "",
    say: Callable[[str], None] = log.info,
) -> list[Path]:
    """Train `descriptor` (one of kinds.TRAINABLE) and export it; returns the weights files written.

    `config`: TrainConfig fields beyond descriptor and seed (absent = the model's defaults).
    Rerunning with the same `out_dir` resumes from its checkpoint. The training maps are
    frozen into out_dir/train_data.npz unless they come from `data_file` (such a snapshot).
    The encoder weights and a metadata JSON (provenance: `command`, data hash, versions,
    held-out quality on `heldout_sequence` unless '') go to out_dir/export and `export_dir`.
    `say` receives the progress lines.
    """
    import shutil
    import time

    import torch

    from lcdbench.training import parse_sequences

    from . import data as bigan_data
    from .training import CURVES_CSV, CURVES_PNG, Trainer, TrainConfig
    from .weights import export_weights

    if threads:
        torch.set_num_threads(threads)
    t_start = time.perf_counter()
    cfg = TrainConfig(**{**(config or {}), "descriptor": descriptor, "seed": seed})
    out_dir = Path(out_dir)
    if data_file:
        data = bigan_data.load_training_snapshot(data_file)
        dataset, seqs = data.info.get("dataset", dataset), list(data.info.get("sequences", []))
    else:
        seqs = parse_sequences(sequences)
        data = bigan_data.load_training_set(dataset, seqs, seed=seed, augment=augment, max_samples=max_samples)
        bigan_data.save_training_set(data, out_dir / "train_data.npz")
    t_data = time.perf_counter() - t_start
    say(f"training data: {len(data)} samples from {dataset} {','.join(seqs)} (hash {data.data_hash}), {t_data:.0f} s")
    heldout = bigan_data.load_heldout_set(dataset, heldout_sequence) if heldout_sequence else None
    trainer = Trainer(cfg, data, out_dir, device=device, heldout=heldout)
    if trainer.resumed_from is not None:
        say(f"resuming from {out_dir / 'checkpoint.pt'} at epoch {trainer.resumed_from}")
    trainer.fit()
    trainer.write_curves()
    meta = provenance(trainer, data, dataset, command, t_data)
    if heldout is not None:
        meta["heldout"] = heldout_figures(trainer, heldout, data)
        meta["n_maps"] = len(data)
        say(f"held-out quality on {heldout_sequence}: " + "; ".join(
            f"{k}: " + ", ".join(f"{key} {v:.3f}" for key, v in q.items() if isinstance(v, float))
            for k, q in meta["heldout"].items()
        ))
    written = []
    for target in [out_dir / "export"] + ([Path(export_dir)] if export_dir else []):
        pt, js = export_weights(trainer, target, meta)
        if target != out_dir:
            for name in (CURVES_CSV, CURVES_PNG):
                shutil.copyfile(out_dir / name, target / f"{descriptor}_{name}")
        say(f"wrote {pt} ({pt.stat().st_size / 1e6:.2f} MB) and {js}")
        written.append(pt)
    return written


def provenance(trainer: Any, data: Any, dataset: str, command: str, t_data: float) -> dict[str, Any]:
    """The metadata of a finished run: what was trained on what, how long, with which versions."""
    from lcdbench.training import run_provenance

    from .nets import n_params

    cfg = trainer.cfg
    return {
        "descriptor": cfg.descriptor,
        **run_provenance(trainer, data, dataset, command, t_data),
        "objective": OBJECTIVE_NOTES[cfg.objective],
        "parameters": {
            k: {"encoder": n_params(m.encoder), "decoder": n_params(m.decoder),
                "discriminators": sum(n_params(d) for d in m.discriminators())}
            for k, m in trainer.models.items()
        },
        "final_losses": trainer.history[-1] if trainer.history else {},
    }


def heldout_figures(trainer: Any, heldout: Any, data: Any) -> dict[str, dict[str, Any]]:
    """Held-out quality of every trained BiGAN (heldout.heldout_quality); the models are left
    in training mode, as the trainer keeps them."""
    from .heldout import heldout_quality

    out = {k: {**heldout_quality(k, m.encoder, m.decoder, heldout.array(k), data.array(k)), **heldout.info}
           for k, m in trainer.models.items()}
    for m in trainer.models.values():
        m.train()
    return out
