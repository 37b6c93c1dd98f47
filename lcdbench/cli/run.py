"""`lcdbench run`: one descriptor under one protocol, end to end."""

from __future__ import annotations

import click

from .. import defaults
from ._common import dataset_option, not_implemented


@click.command("run")
@click.option("--descriptor", "-d", required=True, help="Descriptor plugin name (see `lcdbench list`).")
@click.option("--protocol", "-p", required=True, help="Protocol name (T{t}_R{r}, revisit, ...) or .toml path.")
@dataset_option
@click.option("--sequence", "-s", "sequences", multiple=True, help="Sequence id (repeatable); default: the protocol's test sequences.")
@click.option("--matcher", "-m", default=defaults.MATCHER, show_default=True, help="Matcher plugin name.")
@click.option("--seed", type=int, default=None, help="Noise seed (default: the protocol's).")
@click.option("--out", "-o", type=click.Path(), default=None, help="Run folder (default: results/<descriptor>/<protocol>/...).")
def command(**kwargs) -> None:
    """Run DESCRIPTOR under PROTOCOL: maps, features, matching, metrics; saves a run folder."""
    not_implemented("lcdbench run", 5)
