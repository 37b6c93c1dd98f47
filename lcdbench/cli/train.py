"""`lcdbench train`: BiGAN training (2D, 3D, synchronous Mix) and OverlapTransformer's; each run
itself is its plugin's (lcdbench.descriptors.bigan.training_run,
lcdbench.descriptors.overlaptransformer.training_run)."""

from __future__ import annotations

import click

from .. import defaults
from ..descriptors.bigan.kinds import TRAINABLE
from ..descriptors.overlaptransformer import NAME as OVERLAPTRANSFORMER
from ._common import dataset_option, parse_settings


@click.command("train")
@click.option("--descriptor", "-d", required=True, type=click.Choice((*TRAINABLE, OVERLAPTRANSFORMER)))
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
@click.option("--set", "settings", multiple=True, metavar="KEY=VALUE",
              help="overlaptransformer only: a training setting (TrainConfig field, e.g. pos_num=6; arch.FIELD "
                   "for a network size, e.g. arch.clusters=32), repeatable.")
def command(descriptor, dataset, sequences, epochs, device, seed, out, batch_size, max_samples, no_augment,
            reweight, objective, lr, d_lr, lr_schedule, lr_final, grad_clip, cycle_weight, latent_cycle_weight,
            gen_updates, width, d_floor, temperature, ess_min, w_cap, heldout_sequence, threads, data_file, export_dir,
            settings) -> None:
    """Train a BiGAN descriptor; checkpoints each epoch and resumes after interruption.

    Rerunning the same command continues from the last checkpoint in --out. The training maps
    are frozen into --out/train_data.npz; `--data` trains on such a snapshot, so several models
    see the very same maps. After the last epoch the encoder weights (float16) and a metadata
    JSON are written to --out/export and, with --export, to that folder too.
    """
    import shlex
    import sys
    from pathlib import Path

    given = {"epochs": epochs, "batch_size": batch_size, "reweight": reweight, "objective": objective, "lr": lr,
             "d_lr": d_lr, "lr_schedule": lr_schedule, "lr_final": lr_final, "grad_clip": grad_clip, "w_cap": w_cap,
             "cycle_weight": cycle_weight, "latent_cycle_weight": latent_cycle_weight, "gen_updates": gen_updates,
             "width": width, "d_floor": d_floor, "temperature": temperature, "ess_min": ess_min}
    if descriptor == OVERLAPTRANSFORMER:
        _train_overlaptransformer(given, no_augment, settings, dataset, sequences, out, seed, device, max_samples,
                                  heldout_sequence, threads, data_file, export_dir)
        return
    if settings:
        from ..errors import ConfigError

        raise ConfigError(f"--set applies to {OVERLAPTRANSFORMER} only; {descriptor} has options of its own")
    from ..descriptors.bigan.training_run import run_training

    run_training(
        descriptor, dataset, sequences, out or Path(defaults.RESULTS_DIR) / "train" / descriptor,
        seed=seed, config={k: v for k, v in given.items() if v is not None}, device=device,
        max_samples=max_samples, augment=not no_augment, heldout_sequence=heldout_sequence, threads=threads,
        data_file=data_file, export_dir=export_dir, command="lcdbench " + shlex.join(sys.argv[1:]),
        say=lambda line: click.echo(line, err=True),
    )


def _train_overlaptransformer(given, no_augment, settings, dataset, sequences, out, seed, device, max_samples,
                              heldout_sequence, threads, data_file, export_dir) -> None:
    """`lcdbench train --descriptor overlaptransformer`: its own settings through --set, the
    shared options as they are; BiGAN-only options are refused."""
    import shlex
    import sys
    from pathlib import Path

    from ..descriptors.overlaptransformer.training_run import run_training
    from ..errors import ConfigError

    bigan_only = sorted(k for k, v in given.items() if v is not None and k not in ("epochs", "lr"))
    if bigan_only or no_augment:
        flags = ", ".join("--" + k.replace("_", "-") for k in bigan_only + (["no_augment"] if no_augment else []))
        raise ConfigError(f"{flags}: BiGAN options; {OVERLAPTRANSFORMER} takes --set KEY=VALUE (lcdbench train --help)")
    config: dict = {}
    arch: dict = {}
    for key, value in parse_settings(settings, f"{OVERLAPTRANSFORMER} --set").items():
        if key.startswith("arch."):
            arch[key[5:]] = value
        else:
            config[key] = value
    config.update({k: given[k] for k in ("epochs", "lr") if given[k] is not None})
    if arch:
        config["arch"] = {**config.get("arch", {}), **arch}
    run_training(
        dataset, sequences, out or Path(defaults.RESULTS_DIR) / "train" / OVERLAPTRANSFORMER, seed=seed,
        config=config, device=device, max_samples=max_samples, heldout_sequence=heldout_sequence,
        threads=threads, data_file=data_file, export_dir=export_dir,
        command="lcdbench " + shlex.join(sys.argv[1:]), say=lambda line: click.echo(line, err=True),
    )
