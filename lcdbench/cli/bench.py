"""`lcdbench bench`: the resumable grid of runs."""

from __future__ import annotations

import os

import click

from .. import defaults
from ..errors import LcdError
from ._common import dataset_option


@click.command("bench")
@click.option("--descriptors", default="sad,2d,3d,mix", show_default=True, help="Comma-separated descriptor names, or 'all'.")
@click.option("--protocols", default="paper", show_default=True, help="Comma-separated protocol and family names: 'paper' (the six), 'sweep-heading', 'sweep-translation', "
                   "'revisit-grid' (lcdbench list shows them), 'all' (every protocol file), T{t}_R{r}, ...")
@dataset_option
@click.option("--seeds", type=int, default=1, show_default=True, help="Noise seeds per cell (the protocol's seed, +1, ...).")
@click.option("--jobs", "-j", type=int, default=1, show_default=True, help="Parallel local worker processes (also the LocalCluster size with --executor dask).")
@click.option("--executor", type=click.Choice(["local", "dask"]), default=None,
              help="Where cells run: local processes, or a dask.distributed cluster (needs the dask extra). "
                   "Default: local, or dask when --scheduler is given.")
@click.option("--scheduler", metavar="ADDRESS", default=None,
              help="Address of a running dask scheduler (tcp://host:port); without it --executor dask starts a LocalCluster.")
@click.option("--matcher", "-m", default=defaults.BENCH_MATCHERS, show_default=True,
              help="Matcher plugin name(s), comma-separated: every cell runs under each.")
@click.option("--set", "dsets", multiple=True, metavar="KEY=VALUE",
              help="Descriptor parameter for every cell (repeatable), e.g. --set weights=untrained; values parse as JSON.")
@click.option("--matcher-set", "msets", multiple=True, metavar="KEY=VALUE", help="Matcher parameter for every cell (repeatable).")
@click.option("--sequence", "-s", "sequences", multiple=True, help="Sequence id (repeatable); default: each protocol's test sequences.")
@click.option("--frames", "-n", type=int, default=None, help="Use only the first N frames of each sequence (quick grids).")
@click.option("--rotations", "-k", default=str(defaults.ROTATIONS), show_default=True,
              help="Test-time rotation search, comma-separated K values (e.g. 1,48): every cell runs at each K "
                   "(rotation-invariant descriptors once, at K = 1).")
@click.option("--map-frame", "map_frames", default=defaults.MAP_FRAME, show_default=True,
              help="Map frame(s), comma-separated: heading, world.")
@click.option("--out", "-o", type=click.Path(file_okay=False), default=defaults.RESULTS_DIR, show_default=True, help="Results folder.")
@click.option("--replace-stale", is_flag=True,
              help="Rerun stale cells (other frames, weights, simulator, ...) in place instead of into a folder of their own.")
def command(descriptors: str, protocols: str, dataset: str, seeds: int, jobs: int, executor: str | None,
            scheduler: str | None, matcher: str, dsets: tuple[str, ...], msets: tuple[str, ...],
            sequences: tuple[str, ...], frames: int | None, rotations: str, map_frames: str, out: str,
            replace_stale: bool) -> None:
    """Run the descriptor x protocol x seed grid, one run folder per cell.

    Killing it and running the same command again computes only the unfinished cells. Maps are
    computed once per sequence for every protocol and shared through the cache. With
    --executor dask, --out and the cache (LCDBENCH_CACHE) must be on a path every worker sees.
    """
    from ..bench import expand_descriptors, grid, run_grid
    from ..executors import local_executor
    from ..protocol import expand_protocols
    from ._common import invocation

    if jobs < 1:
        raise LcdError(f"--jobs must be >= 1, got {jobs}")
    executor = executor or ("dask" if scheduler else "local")
    if scheduler and executor != "dask":
        raise LcdError("--scheduler needs --executor dask")
    if executor == "dask":
        out = os.path.abspath(out)  # workers may run elsewhere, in another folder
    from ._common import parse_settings

    matchers = [m.strip() for m in matcher.split(",") if m.strip()]
    cells = grid(expand_descriptors(descriptors), expand_protocols(protocols), seeds, out,
                 dataset=dataset, matcher=matchers, sequences=tuple(sequences), frames=frames, command=invocation(),
                 descriptor_conf=parse_settings(dsets, "--set"), matcher_conf=parse_settings(msets, "--matcher-set"),
                 rotations=_int_list(rotations, "--rotations"), map_frames=_frame_list(map_frames))
    if executor == "dask":
        from ..executors_dask import DaskExecutor

        ex = DaskExecutor(scheduler, jobs)
        click.echo(ex.dashboard_note, err=True)
    else:
        ex = local_executor(jobs)
    with ex:
        outcome = run_grid(cells, ex, replace_stale=replace_stale)
    for label, why in outcome.stale.items():
        click.echo(f"rerun {label}: {why}", err=True)
    click.echo(_summary_table(cells, outcome))
    click.echo(f"{len(cells)} cells: {len(outcome.finished_before)} finished before, "
               f"{len(outcome.ran)} run now, {len(outcome.failed)} failed; results in {out}")
    if outcome.failed:
        for label, why in outcome.failed.items():
            click.echo(f"failed {label}: {why}", err=True)
        raise LcdError(f"{len(outcome.failed)} cell(s) failed (listed above and in {os.path.join(out, 'bench_failures.json')}; "
                       "rerun to retry them)")


def _summary_table(cells: list, outcome: object) -> str:
    """Every cell's AP, strict recall at 100% precision and max F1 (pooled over its sequences)."""
    from tabulate import tabulate

    from ..bench import summary_rows
    from ..tables import num, pct

    rows = [[label, status, num(ap), pct(strict), num(f1)] for label, status, ap, strict, f1, _ in summary_rows(cells, outcome)]
    return tabulate(rows, headers=["cell", "result", "AP", "R@100P strict", "max F1"], tablefmt="github",
                    disable_numparse=True) + "\n"


def _int_list(text: str, option: str) -> list[int]:
    """Comma-separated integers, e.g. `1,48` (each checked where the run configuration is made)."""
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise LcdError(f"{option}: expected comma-separated integers, got {text!r}") from None
    if not values:
        raise LcdError(f"{option}: expected comma-separated integers, got {text!r}")
    return list(dict.fromkeys(values))


def _frame_list(text: str) -> list[str]:
    """Comma-separated map frames (each checked where the run configuration is made)."""
    values = [v.strip() for v in text.split(",") if v.strip()]
    if not values:
        raise LcdError(f"--map-frame: expected some of heading, world, got {text!r}")
    return list(dict.fromkeys(values))
