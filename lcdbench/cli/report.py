"""`lcdbench report`: markdown tables and figures from saved runs."""

from __future__ import annotations

import logging
from pathlib import Path

import click

log = logging.getLogger(__name__)


def _sample_figures(ctx: click.Context, sequence: str, frames: str):
    """Figure makers that reuse `lcdbench show maps` and `show recon` (paper Figs. 1 and 8)."""
    from ..errors import LcdError
    from . import show

    def maps_fig(out_dir: Path, runs: list) -> list[tuple[str, str]]:
        dataset = runs[0].info.get("dataset", "sim")
        ctx.invoke(show.maps, sequence=sequence, frames=frames, output=str(out_dir / "maps.png"), dataset=dataset)
        return [(f"Sample local maps of {dataset} sequence {sequence}: top views beside voxel grids (as the paper's Fig. 1)",
                 "maps.png")]

    def recon_fig(out_dir: Path, runs: list) -> list[tuple[str, str]]:
        made = []
        for d in ("2d", "mix"):
            if not any(r.info["descriptor"] == d for r in runs):
                continue
            name = f"recon_{d}.png"
            try:
                ctx.invoke(show.recon, descriptor=d, output=str(out_dir / name))
            except LcdError as e:
                log.warning("no reconstruction figure for %s: %s", d, e)
                continue
            made.append((f"Top views of the test sequences beside De(En(x)) of the {d} BiGAN (as the paper's Fig. 8)", name))
        return made

    return [maps_fig, recon_fig]


@click.command("report")
@click.argument("results", nargs=-1, required=True, type=click.Path(exists=True))
@click.option("--output", "-o", type=click.Path(dir_okay=False), required=True, help="Output file (e.g. reports/sim/README.md).")
@click.option("--format", "fmt", type=click.Choice(["md", "csv", "json", "latex"]), default="md", show_default=True,
              help="md: page one, appendix pages (tables/, every table also CSV and LaTeX) and PNG figures beside "
                   "the file; latex: every table as booktabs floats in one file; csv/json: the aggregated table.")
@click.option("--figures/--no-figures", default=True, show_default=True, help="Write PR-curve and AUC figures (md only).")
@click.option("--samples/--no-samples", default=False, show_default=True,
              help="Also draw sample maps (Fig. 1) and BiGAN reconstructions (Fig. 8); needs the dataset.")
@click.option("--sample-sequence", default="00", show_default=True, help="Sequence of the sample figures.")
@click.option("--sample-frames", default="100,400,700", show_default=True, help="Frames of the sample-map figure.")
@click.option("--notes", type=click.Path(exists=True, dir_okay=False), default=None,
              help="A markdown file with your discussion, placed after the header; {{ ... }} placeholders take "
                   "their numbers from the results (docs/report.md).")
@click.option("--export", type=click.Path(file_okay=False), default=None,
              help="Also write the runs read (upper bounds included) in compact form to this folder: result.json "
                   "and curves.json per run, no arrays; `lcdbench report` of that folder gives the same report.")
@click.pass_context
def command(ctx: click.Context, results: tuple[str, ...], output: str, fmt: str, figures: bool, samples: bool,
            sample_sequence: str, sample_frames: str, notes: str | None, export: str | None) -> None:
    """Tables (recall at 100% precision in both conventions, ROC AUC, max F1, AP, EP, Recall@N,
    timings), mean ± std over noise seeds, and figures, from RESULTS (run folders, folders of
    runs, or a compact folder written by --export).

    Page one (OUTPUT) holds the paper's Table I and Table III side by side with ours and the
    revisit summary; the appendix pages under tables/ beside it hold every table, each also as
    CSV and LaTeX (booktabs).

    Each dataset has a part of its own (runs of different datasets are never averaged); the
    SIMULATED notice heads the report only when every run is simulated, else one line per
    dataset says what it is. Timings (Table III): one row per network, CPU, batch and threads,
    the median and range over its runs; stages taken from a cache are shown as `cached`.

    Sections: the paper grid; the rotation search (K) and the map frames beside the plain rows;
    the revisit grid; robustness curves and tables for every protocol family sweep with two or
    more members present (sweep-heading, sweep-translation; PNG and PDF), with the cost of each
    K; the protocol ceiling. Every table has an ORACLE upper-bound row, recomputed from the
    runs' saved viewpoints (true poses), never a method."""
    from ..reporting import make_report
    from ._common import invocation

    extra = _sample_figures(ctx, sample_sequence, sample_frames) if (samples and figures) else None
    text = Path(notes).read_text() if notes else None
    path = make_report(list(results), output, fmt=fmt, figures=figures, sample_figures=extra, notes=text,
                       command=invocation(), export=export, notes_name=notes or "notes")
    click.echo(f"wrote {path}")
