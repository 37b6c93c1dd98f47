"""The `lcdbench` command line (click). Heavy imports happen inside each command's body."""

from __future__ import annotations

import logging
import sys

import click

from .. import __version__
from ..errors import LcdError


class _Group(click.Group):
    """A group that turns any LcdError into a one-line error with exit code 2."""

    def invoke(self, ctx: click.Context):  # type: ignore[override]
        try:
            return super().invoke(ctx)
        except LcdError as e:
            if ctx.params.get("debug"):
                raise
            click.echo(f"lcdbench: error: {e}", err=True)
            ctx.exit(2)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="lcdbench")
@click.option("--debug", is_flag=True, help="Show full tracebacks instead of one-line errors.")
@click.option("-v", "--verbose", count=True, help="More log output (-v info, -vv debug).")
def cli(debug: bool, verbose: int) -> None:
    """lcdbench: benchmark LiDAR loop-closure detection descriptors under viewpoint noise.

    Reproduces Yin et al., "Synchronous Adversarial Feature Learning for LiDAR based Loop
    Closure Detection". The default dataset is the embedded LiDAR simulator: results on it are
    SIMULATED, not KITTI.

    \b
    Main job:   lcdbench run --descriptor mix --protocol T10_R1.5
    Grid:       lcdbench bench --descriptors sad,2d,3d,mix --protocols paper
    Report:     lcdbench report results/ -o report.md
    Plugins:    lcdbench list
    Caches:     lcdbench cache info | lcdbench cache clear [scans|maps|features|...]
    """
    level = logging.WARNING if verbose == 0 else logging.INFO if verbose == 1 else logging.DEBUG
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)


def _register() -> None:
    from . import bench, cache, listing, report, run, score, show, simulate, study, train, truth

    for mod in (listing, run, bench, score, report, train, simulate, show, study, cache, truth):
        cli.add_command(mod.command)


_register()


def main() -> None:
    """Console-script entry point."""
    import shlex

    from . import _common

    _common.INVOCATION = shlex.join(["lcdbench", *sys.argv[1:]])
    cli(prog_name="lcdbench")
