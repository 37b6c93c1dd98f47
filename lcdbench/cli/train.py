"""`lcdbench train`: BiGAN training (2D, 3D, synchronous Mix)."""

from __future__ import annotations

import click

from .. import defaults
from ._common import dataset_option


@click.command("train")
@click.option("--descriptor", "-d", required=True, type=click.Choice(["2d", "3d", "mix"]))
@dataset_option
@click.option("--sequences", default=defaults.TRAIN_SEQUENCES, show_default=True, help="Training sequences, e.g. 01-08 or 01,02.")
@click.option("--epochs", type=int, default=None, help="Epochs (default: the model's).")
@click.option("--device", type=click.Choice(["auto", "cpu", "cuda"]), default="auto", show_default=True)
@click.option("--seed", type=int, default=defaults.SEED, show_default=True)
@click.option("--out", "-o", type=click.Path(), default=None, help="Training folder (checkpoints, loss curves) [default: results/train/DESCRIPTOR].")
@click.option("--batch-size", type=int, default=None, help="Mini-batch size (default: the model's, 64).")
@click.option("--max-samples", type=int, default=None, help="Subsample the training maps to at most this many (seeded).")
@click.option("--no-augment", is_flag=True, help="Train on the true viewpoints only (no perturbed copies).")
@click.option("--reweight", type=click.Choice(["loss", "sample", "none"]), default=None,
              help="mix only: how Algorithm 1's weights act: loss = guarded per-sample loss weights (default), "
                   "sample = the literal weights as sampling probabilities, none = not used.")
@click.option("--objective", type=click.Choice(["ali", "bce"]), default=None,
              help="ali = the authors' recipe (least squares, marginal discriminators, cycle loss; default); bce = plain BiGAN.")
@click.option("--lr", type=float, default=None, help="Adam learning rate of En and De (default 1e-3).")
@click.option("--d-lr", type=float, default=None, help="Adam learning rate of the discriminators (default 2e-4).")
@click.option("--lr-schedule", type=click.Choice(["cosine", "constant"]), default=None,
              help="cosine: both lrs decay to --lr-final x their start over the epochs (default); constant: no decay.")
@click.option("--lr-final", type=float, default=None, help="cosine: final lr as a fraction of the first (default 0.1).")
@click.option("--grad-clip", type=float, default=None, help="Global gradient-norm clip of every update (default 10; 0 = off).")
@click.option("--cycle-weight", type=float, default=None, help="ali: weight of |x - De(En(x))| (default 50).")
@click.option("--latent-cycle-weight", type=float, default=None, help="ali: weight of |z - En(De(z))| (default 1).")
@click.option("--gen-updates", type=int, default=None, help="ali: En + De updates per discriminator update (default 1).")
@click.option("--width", type=float, default=None, help="Channel multiplier of every network (default 1; 4 = the authors' 2D widths).")
@click.option("--d-floor", type=float, default=None, help="mix, reweight=loss: floor of D before U = 2 / (D3D + D2D) (default 0.05).")
@click.option("--temperature", type=float, default=None, help="mix, reweight=loss: softmax temperature on U (default 1).")
@click.option("--ess-min", type=float, default=None,
              help="mix, reweight=loss: raise the temperature until ESS >= this fraction of N (default 0.25; 0 = off).")
@click.option("--w-cap", type=float, default=None, help="mix, reweight=loss: cap of the per-sample loss weights N*W (default 5).")
@click.option("--heldout-sequence", default=defaults.HELDOUT_SEQUENCE, show_default=True,
              help="Test sequence whose true-pose maps give the held-out quality figures ('' = none; never trained on).")
@click.option("--threads", type=int, default=1, show_default=True, help="torch CPU threads (0 = torch's default).")
@click.option("--data", "data_file", type=click.Path(dir_okay=False), default=None,
              help="Train on a frozen training-set snapshot (the train_data.npz another run wrote) instead of --dataset.")
@click.option("--export", "export_dir", type=click.Path(file_okay=False), default=None,
              help="Also write the encoder weights + metadata JSON here (e.g. descriptors/bigan/weights).")
def command(descriptor, dataset, sequences, epochs, device, seed, out, batch_size, max_samples, no_augment,
            reweight, objective, lr, d_lr, lr_schedule, lr_final, grad_clip, cycle_weight, latent_cycle_weight,
            gen_updates, width, d_floor, temperature, ess_min, w_cap, heldout_sequence, threads, data_file, export_dir) -> None:
    """Train a BiGAN descriptor; checkpoints each epoch and resumes after interruption.

    Rerunning the same command continues from the last checkpoint in --out. The training maps
    are frozen into --out/train_data.npz; `--data` trains on such a snapshot, so several models
    see the very same maps. After the last epoch the encoder weights (float16) and a metadata
    JSON are written to --out/export and, with --export, to that folder too.
    """
    import platform
    import shlex
    import shutil
    import sys
    import time
    from dataclasses import asdict
    from datetime import datetime, timezone
    from pathlib import Path

    import torch

    from .. import __version__
    from ..descriptors.bigan.data import (
        load_heldout_set, load_training_set, load_training_snapshot, parse_sequences, save_training_set,
    )
    from ..descriptors.bigan.heldout import heldout_quality
    from ..descriptors.bigan.nets import n_params
    from ..descriptors.bigan.training import CURVES_CSV, CURVES_PNG, Trainer, TrainConfig
    from ..descriptors.bigan.weights import export_weights

    if threads:
        torch.set_num_threads(threads)
    t_start = time.perf_counter()
    cfg_kwargs = {"descriptor": descriptor, "seed": seed}
    if epochs is not None:
        cfg_kwargs["epochs"] = epochs
    if batch_size is not None:
        cfg_kwargs["batch_size"] = batch_size
    given = {"reweight": reweight, "objective": objective, "lr": lr, "d_lr": d_lr, "lr_schedule": lr_schedule,
             "lr_final": lr_final, "grad_clip": grad_clip, "w_cap": w_cap, "cycle_weight": cycle_weight,
             "latent_cycle_weight": latent_cycle_weight, "gen_updates": gen_updates, "width": width,
             "d_floor": d_floor, "temperature": temperature, "ess_min": ess_min}
    cfg_kwargs.update({k: v for k, v in given.items() if v is not None})
    cfg = TrainConfig(**cfg_kwargs)
    out_dir = Path(out or Path(defaults.RESULTS_DIR) / "train" / descriptor)
    if data_file:
        data = load_training_snapshot(data_file)
        dataset, seqs = data.info.get("dataset", dataset), list(data.info.get("sequences", []))
    else:
        seqs = parse_sequences(sequences)
        data = load_training_set(dataset, seqs, seed=seed, augment=not no_augment, max_samples=max_samples)
        save_training_set(data, out_dir / "train_data.npz")
    t_data = time.perf_counter() - t_start
    click.echo(f"training data: {len(data)} samples from {dataset} {','.join(seqs)} (hash {data.data_hash}), "
               f"{t_data:.0f} s", err=True)
    heldout = load_heldout_set(dataset, heldout_sequence) if heldout_sequence else None
    trainer = Trainer(cfg, data, out_dir, device=device, heldout=heldout)
    if trainer.resumed_from is not None:
        click.echo(f"resuming from {out_dir / 'checkpoint.pt'} at epoch {trainer.resumed_from}", err=True)
    trainer.fit()
    trainer.write_curves()
    final = trainer.history[-1] if trainer.history else {}
    meta = {
        "descriptor": descriptor,
        "command": "lcdbench " + shlex.join(sys.argv[1:]),
        "seed": seed,
        "epochs": trainer.epoch,
        "config": asdict(cfg),
        "objective": {
            "ali": "the authors' ALI recipe: least squares, joint + marginal discriminators, L1 cycle losses",
            "bce": "BiGAN (PAPER.md eq.); D: BCE; En+De: standard non-saturating form",
        }[cfg.objective],
        "parameters": {
            k: {"encoder": n_params(m.encoder), "decoder": n_params(m.decoder),
                "discriminators": sum(n_params(d) for d in m.discriminators())}
            for k, m in trainer.models.items()
        },
        "training_data": {"hash": data.data_hash, **data.info},
        "final_losses": final,
        "training_wall_s": round(trainer.wall_s, 1),
        "data_extraction_s": round(t_data, 1),
        "device": str(trainer.device),
        "torch_threads": torch.get_num_threads(),
        "lcdbench_version": __version__,
        "torch_version": torch.__version__,
        "python": platform.python_version(),
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "simulated": dataset.split(":")[0] == "sim",
    }
    if heldout is not None:
        meta["heldout"] = {
            k: {**heldout_quality(k, m.encoder, m.decoder, heldout.array(k), data.array(k)), **heldout.info}
            for k, m in trainer.models.items()
        }
        for m in trainer.models.values():
            m.train()
        meta["n_maps"] = len(data)
        click.echo(f"held-out quality on {heldout_sequence}: " + "; ".join(
            f"{k}: " + ", ".join(f"{key} {v:.3f}" for key, v in q.items() if isinstance(v, float)) for k, q in meta["heldout"].items()
        ), err=True)
    targets = [out_dir / "export"] + ([Path(export_dir)] if export_dir else [])
    for target in targets:
        pt, js = export_weights(trainer, target, meta)
        for name in (CURVES_CSV, CURVES_PNG):
            if target != out_dir:
                shutil.copyfile(out_dir / name, target / f"{descriptor}_{name}")
        click.echo(f"wrote {pt} ({pt.stat().st_size / 1e6:.2f} MB) and {js}", err=True)
