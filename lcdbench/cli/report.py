"""`lcdbench report`: markdown tables and figures from saved runs."""

from __future__ import annotations

import click

from ._common import not_implemented


@click.command("report")
@click.argument("results", nargs=-1, required=True, type=click.Path(exists=True))
@click.option("--output", "-o", type=click.Path(), required=True, help="Output file (e.g. report.md).")
@click.option("--format", "fmt", type=click.Choice(["md", "csv", "json"]), default="md", show_default=True)
def command(**kwargs) -> None:
    """Tables (recall at 100% precision, AUC, F1, AP, timings) and figures from RESULTS folders."""
    not_implemented("lcdbench report", 7)
