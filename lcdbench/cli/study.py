"""`lcdbench study-matchers`: one descriptor's distances under many matchers (lcdbench.study)."""

from __future__ import annotations

import click

from ._common import dataset_option


@click.command("study-matchers")
@click.option("--descriptors", default="sad,mix,scancontext", show_default=True, help="Comma-separated descriptor names.")
@click.option("--protocols", default="T1_R0.1,revisit", show_default=True, help="Comma-separated protocol names.")
@dataset_option
@click.option("--sequence", "-s", "sequences", multiple=True,
              help="Sequence id (repeatable); default: each protocol's test sequences. Choose matcher "
                   "settings on sequences other than those the results are reported on.")
@click.option("--frames", "-n", type=int, default=None, help="Use only the first N frames of each sequence (quick studies).")
@click.option("--full-grid", is_flag=True, help="Also run sequence length x contrast window x score (36 SeqSLAM variants).")
@click.option("--out", "-o", type=click.Path(file_okay=False), required=True,
              help="Folder for study.json, study.md and study.png.")
def command(descriptors: str, protocols: str, dataset: str, sequences: tuple[str, ...], frames: int | None,
            full_grid: bool, out: str) -> None:
    """Compare nearest, OpenSeqSLAM's defaults and a SeqSLAM sweep (sequence length in metres x
    score definition, contrast window) on the same distance matrices.

    Maps and features come from the cache like any run; only matching is repeated, so the
    study isolates what the matcher does. Writes study.json (every metric), study.md (tables)
    and study.png (R@100P and max F1 against the sequence length); with --full-grid also
    study_contrast.png (R@100P against the contrast window).
    """
    from pathlib import Path

    from .. import registry
    from ..protocol import load_protocol
    from ..storage import atomic_write_bytes, atomic_write_json
    from ..study import (contrast_figure, default_variants, grid_variants, run_study, study_figure, study_markdown,
                         study_provenance)

    names = [d.strip() for d in descriptors.split(",") if d.strip()]
    protos = [load_protocol(p.strip()) for p in protocols.split(",") if p.strip()]
    variants = default_variants() + (grid_variants() if full_grid else [])
    simulated = bool(getattr(registry.load("dataset", dataset.partition(":")[0]), "simulated", False))
    per_protocol = {p.name: tuple(sequences) for p in protos} if sequences else None
    rows = run_study(names, protos, dataset=dataset, sequences=per_protocol, frames=frames, variants=variants)
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_json(folder / "study.json", {"dataset": dataset, "simulated": simulated, "frames": frames,
                                              "sequences": list(sequences) or None,
                                              "provenance": study_provenance(names, protos, dataset, per_protocol),
                                              "rows": rows})
    atomic_write_bytes(folder / "study.md", study_markdown(rows, simulated).encode())
    study_figure(rows, folder / "study.png", simulated)
    if full_grid:
        contrast_figure(rows, folder / "study_contrast.png", simulated)
    click.echo(f"wrote {folder / 'study.json'}, study.md, study.png ({len(rows)} rows)", err=True)
