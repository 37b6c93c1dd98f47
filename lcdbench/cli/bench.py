"""`lcdbench bench`: the resumable grid of runs."""

from __future__ import annotations

import click

from .. import defaults
from ._common import dataset_option, not_implemented


@click.command("bench")
@click.option("--descriptors", default="sad,2d,3d,mix", show_default=True, help="Comma-separated descriptor names, or 'all'.")
@click.option("--protocols", default="paper", show_default=True, help="'paper', 'all' or comma-separated protocol names.")
@dataset_option
@click.option("--seeds", type=int, default=1, show_default=True, help="Number of noise seeds per cell.")
@click.option("--jobs", "-j", type=int, default=1, show_default=True, help="Parallel local processes.")
@click.option("--matcher", "-m", default=defaults.MATCHER, show_default=True, help="Matcher plugin name.")
@click.option("--out", "-o", type=click.Path(), default=defaults.RESULTS_DIR, show_default=True, help="Results folder.")
def command(**kwargs) -> None:
    """Run the descriptor x protocol x seed grid; killing and rerunning resumes it."""
    not_implemented("lcdbench bench", 7)
