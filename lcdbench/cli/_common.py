"""Options and helpers shared by several commands."""

from __future__ import annotations

import click

from .. import defaults
from ..errors import NotImplementedYet

dataset_option = click.option(
    "--dataset", default=defaults.DATASET, show_default=True,
    help="Dataset spec: 'sim' (embedded simulator, SIMULATED data) or 'kitti:ROOT'.",
)


def not_implemented(what: str, issue: int) -> None:
    """Fail honestly for a command a later issue fills in."""
    raise NotImplementedYet(f"{what} is not implemented yet (issue #{issue})")
