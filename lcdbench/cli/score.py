"""`lcdbench score`: score features computed elsewhere under lcdbench's protocols and matchers."""

from __future__ import annotations

import functools

import click

from .. import defaults
from ..errors import LcdError
from ._common import parse_settings


@click.command("score")
@click.option("--features", "-f", default=None, type=click.Path(dir_okay=False),
              help="Features: .npy (n, d), or .npz with arrays 'ref' and 'query' (noisy viewpoint protocols).")
@click.option("--matches", default=None, type=click.Path(dir_okay=False),
              help="Instead of --features: a whole system's matches, CSV (header query,ref,score or "
                   "query_time,ref_time,score) or .npz with those arrays; every query with a candidate listed once.")
@click.option("--times", default=None, type=click.Path(dir_okay=False),
              help="With --matches by timestamp and KITTI poses: the frames' times.txt (default: times.txt beside the poses).")
@click.option("--time-tol", "time_tol", type=float, default=None, metavar="SECONDS",
              help="With --matches by timestamp: farthest a time may lie from its frame's (default: 1/4 of the median frame interval).")
@click.option("--lower-is-better", "lower_is_better", is_flag=True,
              help="With --matches: the score column is a distance (lower = more confident).")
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
def command(features: str | None, matches: str | None, times: str | None, time_tol: float | None,
            lower_is_better: bool, poses: str, protocol: str, matcher: str, msets: tuple[str, ...], calib: str | None,
            pose_frame: str, overwrite: bool, name: str | None, sequence: str | None, distance: str, seed: int | None, simulated: bool,
            streaming: str, prefilter: int | None, band: int | None, executor: str | None, scheduler: str | None,
            jobs: int, out: str | None) -> None:
    """Score FEATURES computed anywhere against POSES under a protocol and matcher, or with
    --matches a whole system's MATCHES (per query a reference and a score) under a protocol.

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

    if (features is None) == (matches is None):
        raise LcdError("give exactly one of --features FILE and --matches FILE")
    if matches is not None:
        _score_matches(matches, poses, proto, times, time_tol, lower_is_better, calib, pose_frame, overwrite, name,
                       sequence, simulated, out, matcher=matcher, msets=msets, distance=distance, streaming=streaming,
                       prefilter=prefilter, executor=executor, scheduler=scheduler)
        return
    if times is not None or time_tol is not None or lower_is_better:
        raise LcdError("--times, --time-tol and --lower-is-better go with --matches")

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


def _score_matches(matches: str, poses: str, proto, times: str | None, time_tol: float | None, lower_is_better: bool,
                   calib: str | None, pose_frame: str, overwrite: bool, name: str | None, sequence: str | None,
                   simulated: bool, out: str | None, **feature_options) -> None:
    """`score --matches`: refuses the options that only features take (a matcher, a distance,
    streaming), then scores and prints the table."""
    from ..score_matches import score_matches
    from ..tables import run_summary
    from ._common import invocation

    given = {"matcher": feature_options["matcher"] != defaults.MATCHER, "matcher-set": bool(feature_options["msets"]),
             "distance": feature_options["distance"] != defaults.SCORE_DISTANCE,
             "streaming": feature_options["streaming"] != "auto", "prefilter": feature_options["prefilter"] is not None,
             "executor": feature_options["executor"] is not None, "scheduler": feature_options["scheduler"] is not None}
    bad = [f"--{k}" for k, v in given.items() if v]
    if bad:
        raise LcdError(f"--matches scores a system's own matches: {', '.join(bad)} apply to --features only")
    result = score_matches(matches, poses, proto, out_dir=out, calib=calib, times=times, time_tol=time_tol,
                           lower_is_better=lower_is_better, name=name, sequence=sequence, simulated=simulated,
                           command=invocation(), frame=pose_frame, overwrite=overwrite)
    click.echo(run_summary(result))
    click.echo(f"\nsaved {result.info['run_dir']}")
