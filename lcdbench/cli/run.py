"""`lcdbench run`: one descriptor under one protocol, end to end."""

from __future__ import annotations

import click

from .. import defaults
from ._common import dataset_option, frames_option, parse_settings


@click.command("run")
@click.option("--descriptor", "-d", required=True, help="Descriptor plugin name (see `lcdbench list`; `lcdbench list NAME` "
                                                        "shows its parameters).")
@click.option("--protocol", "-p", required=True, help="Protocol name (T{t}_R{r}, T0_R0, revisit, revisit_d3, ...) or a .toml path.")
@dataset_option
@click.option("--sequence", "-s", "sequences", multiple=True, help="Sequence id (repeatable); default: the protocol's test sequences.")
@click.option("--matcher", "-m", default=defaults.MATCHER, show_default=True, help="Matcher plugin name (seqslam, nearest).")
@click.option("--seed", type=int, default=None, help="Noise seed (default: the protocol's).")
@frames_option
@click.option("--d-thresh", "d_thresh", type=float, default=None, metavar="METRES",
              help="Override the protocol's match radius: a match is correct within METRES of the query's true "
                   "position (the protocol name gains @d<METRES>; recorded in the fingerprint).")
@click.option("--set", "dsets", multiple=True, metavar="KEY=VALUE",
              help="Descriptor parameter (repeatable), e.g. --set weights=untrained (mix, 2d, 3d) or --set input=points "
                   "(scancontext); values parse as JSON.")
@click.option("--matcher-set", "msets", multiple=True, metavar="KEY=VALUE", help="Matcher parameter (repeatable), e.g. --matcher-set ds=20.")
@click.option("--rotations", "-k", type=int, default=defaults.ROTATIONS, show_default=True,
              help="Test-time rotation search: query maps at K headings (+ 2 pi k / K), distance = the minimum over "
                   "them; skipped for rotation-invariant descriptors (scancontext, m2dp).")
@click.option("--map-frame", type=click.Choice(["heading", "world"]), default=defaults.MAP_FRAME, show_default=True,
              help="Map frame: axes turned with the viewpoint's heading, or the world's axes centred on the viewpoint.")
@click.option("--out", "-o", type=click.Path(file_okay=False), default=None,
              help=f"Run folder (default: {defaults.RESULTS_DIR}/<dataset>/<descriptor>__<protocol>__<matcher>__seed<k>).")
@click.option("--overwrite", is_flag=True, help="Replace a finished run in the run folder (without it, that is an error).")
def command(descriptor: str, protocol: str, dataset: str, sequences: tuple[str, ...], matcher: str,
            seed: int | None, frames: str | None, d_thresh: float | None, dsets: tuple[str, ...], msets: tuple[str, ...],
            rotations: int, map_frame: str, out: str | None, overwrite: bool) -> None:
    """Run DESCRIPTOR under PROTOCOL: local maps, features, matching and metrics.

    Writes result.json (metrics, timings, config, machine) and arrays.npz (per-query
    predictions) into the run folder, and prints the table. Maps and features are cached, so a
    rerun is fast; a finished run folder is kept unless --overwrite.

    \b
    Example:  lcdbench run --descriptor mix --protocol T10_R1.5
              lcdbench run -d sad -p revisit -s 00 --frames 0:1000 -m nearest --d-thresh 4
    """
    from ..pipeline import run
    from ..protocol import load_protocol
    from ..runconfig import RunConfig, with_d_thresh
    from ..tables import run_summary

    proto = load_protocol(protocol)
    if seed is not None:
        proto = proto.with_seed(seed)
    proto = with_d_thresh(proto, d_thresh)
    config = RunConfig(descriptor=descriptor, protocol=proto, dataset=dataset, sequences=tuple(sequences),
                       matcher=matcher, frames=frames, descriptor_conf=parse_settings(dsets, "--set"),
                       matcher_conf=parse_settings(msets, "--matcher-set"), rotations=rotations,
                       mapper_conf={} if map_frame == defaults.MAP_FRAME else {"frame": map_frame})
    from ._common import invocation

    result = run(config, out, command=invocation(), overwrite=overwrite)
    click.echo(run_summary(result))
    click.echo(f"\nsaved {result.info['run_dir']}")
