"""`lcdbench list`: every plugin and protocol found, with its kind and origin."""

from __future__ import annotations

import click


PROTOCOL_NOTE = (
    "Viewpoint protocols T{t}_R{r}: the reference is each test sequence at its true poses; every query is a "
    "copy of its own frame seen from a perturbed viewpoint: dx and dy each uniform in [-t, t] metres, "
    "heading uniform in [-r, r] radians, drawn per frame from the protocol's seed. A match is correct "
    "within d_thresh_m of the query's true position. revisit: earlier frames outside the exclusion "
    "window are the references (revisit_T{t}_R{r}: seen from perturbed viewpoints). Any T{t}_R{r}, revisit_d{d} "
    "or revisit_T{t}_R{r} name works, not only the files listed. A family name runs all its protocols "
    "(bench --protocols sweep-heading); lcdbench report draws robustness curves for the sweeps."
)


@click.command("list")
def command() -> None:
    """List every descriptor, matcher and dataset plugin, and every protocol with what it means."""
    from tabulate import tabulate

    from ..protocol import available_families, available_protocols, load_protocol_file
    from ..registry import list_plugins

    rows = [(p.kind, p.name, p.distribution, p.target) for p in list_plugins()]
    click.echo(tabulate(rows, headers=["kind", "name", "distribution", "target"], tablefmt="github"))
    prows = []
    for name, path in available_protocols().items():
        p = load_protocol_file(path)
        prows.append((name, p.mode, p.translation_m, p.heading_rad, p.d_thresh_m, p.description, str(path)))
    click.echo("")
    click.echo(tabulate(prows, headers=["protocol", "mode", "T (m)", "R (rad)", "d_thresh (m)", "description", "file"],
                        tablefmt="github"))
    frows = [(f.name, f.axis or "", ", ".join(f.members), f.description, f.source)
             for f in available_families().values()]
    click.echo("")
    click.echo(tabulate(frows, headers=["family", "sweep axis", "protocols", "description", "file"], tablefmt="github"))
    click.echo("")
    click.echo(PROTOCOL_NOTE)
