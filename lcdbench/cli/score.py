"""`lcdbench score`: score features computed elsewhere under lcdbench's protocols and matchers."""

from __future__ import annotations

import functools

import click

from .. import defaults
from ..errors import LcdError
from ._common import parse_settings


@click.command("score")
@click.option("--features", "-f", required=True, type=click.Path(dir_okay=False),
              help="Features: .npy (n, d), or .npz with arrays 'ref' and 'query' (noisy viewpoint protocols).")
@click.option("--poses", "-P", required=True, type=click.Path(dir_okay=False),
              help="Poses of the n frames: KITTI (12 values a line) or TUM (t x y z qx qy qz qw), sensor-to-world, z up.")
@click.option("--protocol", "-p", default=defaults.SCORE_PROTOCOL, show_default=True,
              help="Protocol name (revisit, revisit_d3, T{t}_R{r}, ...) or a .toml path.")
@click.option("--matcher", "-m", default=defaults.MATCHER, show_default=True, help="Matcher plugin (seqslam, nearest, ...).")
@click.option("--matcher-set", "msets", multiple=True, metavar="KEY=VALUE", help="Matcher parameter (repeatable).")
@click.option("--calib", type=click.Path(dir_okay=False), default=None,
              help="KITTI calib.txt: KITTI camera poses become LiDAR poses with its Tr (as the kitti dataset does).")
@click.option("--pose-frame", "pose_frame", type=click.Choice(["auto", "camera", "lidar"]), default="auto",
              show_default=True, help="The poses' frame: auto (KITTI poses that move like a camera's need a "
                                      "calibration), camera (a calibration is required) or lidar (taken as given).")
@click.option("--overwrite", is_flag=True, help="Replace a finished run in the run folder (without it, that is an error).")
@click.option("--name", default=None, help="Descriptor name in the result (external:<name>; default: the features file's stem).")
@click.option("--sequence", "-s", default=None, help="Sequence id in the result (default: the poses file's stem).")
@click.option("--distance", default=defaults.SCORE_DISTANCE, show_default=True,
              help="'sqeuclidean' (eq. 6 of the paper), or a descriptor plugin whose distance to use (e.g. sad, scancontext).")
@click.option("--seed", type=int, default=None, help="Noise seed of the protocol (default: the protocol's).")
@click.option("--simulated", is_flag=True, help="The features come from simulated data: label the result SIMULATED.")
@click.option("--streaming", type=click.Choice(["auto", "on", "off"]), default="auto", show_default=True,
              help="Match blocks of query rows without the full distance matrix (memory O(block x n)): "
                   f"auto = above {defaults.STREAMING_FRAMES} frames.")
@click.option("--prefilter", type=click.IntRange(min=1), default=None, metavar="K",
              help="SeqSLAM searches trajectories only near each query's K nearest references (faiss; approximate, "
                   "for 10^5+ frames; needs the faiss extra).")
@click.option("--band", type=click.IntRange(min=0), default=None, metavar="FRAMES",
              help="With --prefilter: anchors within FRAMES of a top-K reference (default: SeqSLAM's ds).")
@click.option("--executor", type=click.Choice(["local", "dask"]), default=None,
              help="Where the streaming path's query blocks run: local threads, or a dask.distributed cluster "
                   "(needs the dask extra). Default: local, or dask when --scheduler is given.")
@click.option("--scheduler", metavar="ADDRESS", default=None,
              help="Address of a running dask scheduler (tcp://host:port); without it --executor dask starts a LocalCluster.")
@click.option("--jobs", "-j", type=int, default=2, show_default=True, help="Worker processes of the LocalCluster of --executor dask.")
@click.option("--out", "-o", type=click.Path(file_okay=False), default=None,
              help=f"Run folder (default: {defaults.RESULTS_DIR}/file-<poses>/external-<name>__<protocol>__<matcher>__...).")
def command(features: str, poses: str, protocol: str, matcher: str, msets: tuple[str, ...], calib: str | None,
            pose_frame: str, overwrite: bool, name: str | None, sequence: str | None, distance: str, seed: int | None, simulated: bool,
            streaming: str, prefilter: int | None, band: int | None, executor: str | None, scheduler: str | None,
            jobs: int, out: str | None) -> None:
    """Score FEATURES computed anywhere against POSES under a protocol and matcher.

    Writes result.json and arrays.npz as `lcdbench run` does (descriptor external:<name>), so
    `lcdbench report` shows the run beside ordinary ones, and prints the table. Long sequences
    (10^5 frames) are matched by the streaming path, on this machine or, with --executor dask,
    on dask.distributed workers (a lost worker's blocks are computed again).
    """
    from ..protocol import load_protocol
    from ..score import score
    from ..tables import run_summary

    proto = load_protocol(protocol)
    if seed is not None:
        proto = proto.with_seed(seed)
    from ._common import invocation

    executor = executor or ("dask" if scheduler else "local")
    if scheduler and executor != "dask":
        raise LcdError("--scheduler needs --executor dask")
    if jobs < 1:
        raise LcdError(f"--jobs must be >= 1, got {jobs}")
    run = functools.partial(score, features, poses, proto, matcher=matcher,
                            matcher_conf=parse_settings(msets, "--matcher-set"), out_dir=out, calib=calib, name=name,
                            sequence=sequence, distance=distance, simulated=simulated, command=invocation(),
                            streaming=streaming, prefilter=prefilter, band=band, frame=pose_frame, overwrite=overwrite)
    if executor == "dask":
        from ..executors_dask import DaskExecutor

        with DaskExecutor(scheduler, jobs) as ex:
            click.echo(ex.dashboard_note, err=True)
            result = run(executor=ex)
    else:
        result = run()
    click.echo(run_summary(result))
    click.echo(f"\nsaved {result.info['run_dir']}")
