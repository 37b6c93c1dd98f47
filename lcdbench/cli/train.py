"""`lcdbench train`: BiGAN training (2D, 3D, synchronous Mix)."""

from __future__ import annotations

import click

from .. import defaults
from ._common import dataset_option, not_implemented


@click.command("train")
@click.option("--descriptor", "-d", required=True, type=click.Choice(["2d", "3d", "mix"]))
@dataset_option
@click.option("--sequences", default=defaults.TRAIN_SEQUENCES, show_default=True, help="Training sequences, e.g. 01-08 or 01,02.")
@click.option("--epochs", type=int, default=None, help="Epochs (default: the model's).")
@click.option("--device", type=click.Choice(["auto", "cpu", "cuda"]), default="auto", show_default=True)
@click.option("--seed", type=int, default=defaults.SEED, show_default=True)
@click.option("--out", "-o", type=click.Path(), default=None, help="Training folder (checkpoints, loss curves).")
def command(**kwargs) -> None:
    """Train a BiGAN descriptor; checkpoints each epoch and resumes after interruption."""
    not_implemented("lcdbench train", 6)
