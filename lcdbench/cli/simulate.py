"""`lcdbench simulate`: write simulated scans in the KITTI odometry layout."""

from __future__ import annotations

import click

from ._common import not_implemented


@click.command("simulate")
@click.option("--sequence", "-s", default=None, help="Simulator sequence id (00-10).")
@click.option("--poses", type=click.Path(exists=True, dir_okay=False), default=None, help="Drive along a KITTI poses file instead.")
@click.option("--calib", type=click.Path(exists=True, dir_okay=False), default=None, help="calib.txt with Tr for --poses.")
@click.option("--frames", "-n", type=int, default=None, help="Number of frames (default: the sequence's length).")
@click.option("--out", "-o", type=click.Path(), required=True, help="Dataset root to write (KITTI layout).")
def command(**kwargs) -> None:
    """Simulate a sequence (SIMULATED data) and write it as KITTI velodyne/calib/times/poses."""
    not_implemented("lcdbench simulate", 3)
