"""`lcdbench bench`: the resumable grid of runs."""

from __future__ import annotations

import click

from .. import defaults
from ..errors import LcdError
from ._common import dataset_option


@click.command("bench")
@click.option("--descriptors", default="sad,2d,3d,mix", show_default=True, help="Comma-separated descriptor names, or 'all'.")
@click.option("--protocols", default="paper", show_default=True, help="'paper' (the six), 'all' (every protocol file) or comma-separated names.")
@dataset_option
@click.option("--seeds", type=int, default=1, show_default=True, help="Noise seeds per cell (the protocol's seed, +1, ...).")
@click.option("--jobs", "-j", type=int, default=1, show_default=True, help="Parallel local worker processes.")
@click.option("--matcher", "-m", default=defaults.MATCHER, show_default=True, help="Matcher plugin name.")
@click.option("--sequence", "-s", "sequences", multiple=True, help="Sequence id (repeatable); default: each protocol's test sequences.")
@click.option("--frames", "-n", type=int, default=None, help="Use only the first N frames of each sequence (quick grids).")
@click.option("--out", "-o", type=click.Path(file_okay=False), default=defaults.RESULTS_DIR, show_default=True, help="Results folder.")
def command(descriptors: str, protocols: str, dataset: str, seeds: int, jobs: int, matcher: str,
            sequences: tuple[str, ...], frames: int | None, out: str) -> None:
    """Run the descriptor x protocol x seed grid, one run folder per cell.

    Killing it and running the same command again computes only the unfinished cells. Maps are
    computed once per sequence for every protocol and shared through the cache.
    """
    from ..bench import expand_descriptors, grid, run_grid
    from ..executors import local_executor
    from ..protocol import expand_protocols
    from . import INVOCATION

    if jobs < 1:
        raise LcdError(f"--jobs must be >= 1, got {jobs}")
    cells = grid(expand_descriptors(descriptors), expand_protocols(protocols), seeds, out,
                 dataset=dataset, matcher=matcher, sequences=tuple(sequences), frames=frames, command=INVOCATION)
    with local_executor(jobs) as ex:
        outcome = run_grid(cells, ex)
    click.echo(f"{len(cells)} cells: {len(outcome.finished_before)} finished before, "
               f"{len(outcome.ran)} run now, {len(outcome.failed)} failed; results in {out}")
    if outcome.failed:
        first = next(iter(outcome.failed.items()))
        raise LcdError(f"{len(outcome.failed)} cell(s) failed, e.g. {first[0]}: {first[1]} (rerun to retry them)")
