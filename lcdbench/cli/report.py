"""`lcdbench report`: markdown tables and figures from saved runs."""

from __future__ import annotations

import click


@click.command("report")
@click.argument("results", nargs=-1, required=True, type=click.Path(exists=True))
@click.option("--output", "-o", type=click.Path(dir_okay=False), required=True, help="Output file (e.g. reports/sim/README.md).")
@click.option("--format", "fmt", type=click.Choice(["md", "csv", "json"]), default="md", show_default=True,
              help="md: tables and PNG figures beside the file; csv/json: the aggregated table.")
@click.option("--figures/--no-figures", default=True, show_default=True, help="Write PR-curve and AUC figures (md only).")
def command(results: tuple[str, ...], output: str, fmt: str, figures: bool) -> None:
    """Tables (recall at 100% precision in both conventions, ROC AUC, max F1, AP, timings),
    mean ± std over noise seeds, and figures, from RESULTS (run folders or folders of runs)."""
    from ..reporting import make_report

    path = make_report(list(results), output, fmt=fmt, figures=figures)
    click.echo(f"wrote {path}")
