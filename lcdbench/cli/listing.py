"""`lcdbench list`: every plugin and protocol found, with its kind and origin."""

from __future__ import annotations

import click


@click.command("list")
def command() -> None:
    """List every descriptor, matcher and dataset plugin (and protocol) with its origin."""
    from tabulate import tabulate

    from ..protocol import available_protocols
    from ..registry import list_plugins

    rows = [(p.kind, p.name, p.distribution, p.target) for p in list_plugins()]
    rows += [("protocol", name, "file", str(path)) for name, path in available_protocols().items()]
    click.echo(tabulate(rows, headers=["kind", "name", "distribution", "target"], tablefmt="github"))
