"""`lcdbench show`: figures of maps and reconstructions."""

from __future__ import annotations

import click

from ._common import not_implemented


@click.group("show")
def command() -> None:
    """Figures: sample maps (as paper Fig 1) and BiGAN reconstructions (Fig 8)."""


@command.command("maps")
@click.option("--sequence", "-s", default="00", show_default=True)
@click.option("--frames", default="0,100,200", show_default=True, help="Comma-separated frame indices.")
@click.option("--output", "-o", type=click.Path(), required=True)
def maps(**kwargs) -> None:
    """Top-view maps and voxel renderings side by side."""
    not_implemented("lcdbench show maps", 4)


@command.command("recon")
@click.option("--descriptor", "-d", default="2d", show_default=True)
@click.option("--output", "-o", type=click.Path(), required=True)
def recon(**kwargs) -> None:
    """Originals next to De(En(x))."""
    not_implemented("lcdbench show recon", 6)
