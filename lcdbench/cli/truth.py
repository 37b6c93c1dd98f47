"""`lcdbench truth`: which frames of a sequence are true loops under a protocol, counted."""

from __future__ import annotations

import click

from ..errors import ConfigError


@click.command("truth")
@click.option("--dataset", "-d", default=None, help="Dataset spec (sim, kitti:ROOT, folder:PATH, ...); default sim "
                                                   "unless --poses is given.")
@click.option("--sequence", "-s", "sequences", default=None,
              help="Comma-separated sequences of the dataset (default: the dataset's, else the protocol's test sequences).")
@click.option("--poses", "-P", default=None, type=click.Path(dir_okay=False),
              help="Instead of a dataset: a poses file, KITTI (12 values a line) or TUM (t x y z qx qy qz qw).")
@click.option("--calib", type=click.Path(dir_okay=False), default=None,
              help="With --poses: KITTI calib.txt whose Tr turns camera poses into LiDAR poses (default: calib.txt beside them).")
@click.option("--times", default=None, type=click.Path(dir_okay=False),
              help="With KITTI --poses: the frames' times.txt (needed by a seconds exclusion).")
@click.option("--pose-frame", "pose_frame", type=click.Choice(["auto", "camera", "lidar"]), default="auto",
              show_default=True, help="With --poses: the poses' frame (as `lcdbench score` takes it).")
@click.option("--protocol", "-p", "protocols", default="revisit", show_default=True,
              help="Comma-separated revisit protocols or families (revisit, revisit_d3, revisit_ov0.3, truth-kitti, ...).")
@click.option("--frames", type=click.IntRange(min=1), default=None, metavar="N", help="Only the first N frames of each sequence.")
@click.option("--csv", "csv_path", default=None, type=click.Path(dir_okay=False),
              help="Write every loop pair (protocol, sequence, query, reference, distance, overlap, heading, reverse) here.")
@click.option("--json", "json_path", default=None, type=click.Path(dir_okay=False), help="Write the counts as JSON here.")
def command(dataset: str | None, sequences: str | None, poses: str | None, calib: str | None, times: str | None,
            pose_frame: str, protocols: str, frames: int | None, csv_path: str | None, json_path: str | None) -> None:
    """Count the true loops of each sequence under each protocol: frames with a true loop,
    loop pairs, the share of reverse-direction loops (headings more than 90 degrees apart) and the
    loops' offsets (as `lcdbench simulate --revisit-stats`), and write the pairs as CSV.

    The pairs are the ones the protocol scores: a query with a pair has a true match, and a
    matched reference is correct when it forms a pair (within the radius under a distance rule).

    \b
    lcdbench truth --poses ../shared/kitti/poses/00.txt --calib calib.txt -p truth-kitti
    lcdbench truth --dataset sim -s 00 -p revisit,revisit_ov0.3 --csv pairs.csv
    """
    from tabulate import tabulate

    from ..protocol import expand_protocols
    from ..storage import atomic_write_json
    from ..truth.pairs_csv import pairs_rows, write_pairs_csv
    from ..truth.stats import truth_counts

    protos = expand_protocols(protocols)
    for p in protos:
        if p.mode != "revisit":
            raise ConfigError(f"protocol {p.name}: a viewpoint protocol has no loop ground truth; give revisit protocols")
    opened, label = _sequences(dataset, sequences, poses, calib, times, pose_frame, protos, frames)
    table, rows, counts = [], [], []
    for seq_id, seq in opened:
        for p in protos:
            gt = p.ground_truth_of(seq.poses, seq.times) if seq.points is None else p.ground_truth(seq)
            c = truth_counts(seq_id, gt, seq.poses)
            g = c.geometry
            counts.append({"protocol": p.name, "rule": gt.rule.describe(), **c.as_dict()})
            rows += pairs_rows(p.name, seq_id, gt, seq.poses)
            table.append([seq_id, p.name, c.frames, c.loop_frames, c.loop_pairs, _pct(g.opposite_share),
                          _pct(c.reverse_pair_share), f"{g.planar_median_m:.2f} / {g.planar_p90_m:.2f}",
                          f"{g.lateral_median_m:.2f} / {g.lateral_p90_m:.2f}",
                          f"{g.heading_median_deg:.1f} / {g.heading_p90_deg:.1f}"])
    click.echo(f"true loops of {label}")
    for p in protos:
        click.echo(f"  {p.name}: {p.truth_rule.describe()}")
    click.echo(tabulate(table, tablefmt="github", headers=[
        "sequence", "protocol", "frames", "loop frames", "loop pairs", "reverse (frames)", "reverse (pairs)",
        "planar median / p90 m", "lateral median / p90 m", "heading median / p90 deg"]))
    if csv_path:
        write_pairs_csv(csv_path, rows)
        click.echo(f"wrote {len(rows)} loop pairs to {csv_path}")
    if json_path:
        atomic_write_json(json_path, {"source": label, "counts": counts})
        click.echo(f"wrote the counts to {json_path}")


def _pct(x: float) -> str:
    return "-" if x != x else f"{x:.0%}"


class _PosesOnly:
    """A trajectory read from a poses file, standing in for a sequence (no scans)."""

    points = None

    def __init__(self, poses, times) -> None:
        self.poses, self.times = poses, times


def _sequences(dataset: str | None, sequences: str | None, poses: str | None, calib: str | None, times: str | None,
               pose_frame: str, protos: list, frames: int | None) -> tuple[list[tuple[str, object]], str]:
    """(sequence id, sequence) pairs to count, and how to name their source."""
    if poses is not None:
        if dataset is not None or sequences is not None:
            raise ConfigError("give --poses or --dataset [--sequence], not both")
        from pathlib import Path

        from ..datasets.pose_frames import to_lidar_frame
        from ..datasets.poses import read_trajectory

        traj = read_trajectory(poses)
        if calib is not None and traj.format != "kitti":
            raise ConfigError(f"{poses}: --calib turns KITTI camera poses into LiDAR poses; these are {traj.format} poses")
        to_lidar_frame(traj, None if calib is None else Path(calib), pose_frame,
                       hint="pass --calib FILE (a KITTI calib.txt with Tr), put calib.txt beside the poses file, or "
                            "--pose-frame lidar if they are LiDAR poses")
        t = traj.times
        if times is not None:
            if t is not None:
                raise ConfigError(f"{poses}: TUM poses carry their times; --times goes with KITTI poses")
            t = _read_times(times, len(traj))
        p = traj.poses[:frames] if frames else traj.poses
        return [(Path(poses).stem, _PosesOnly(p, None if t is None else t[: len(p)]))], str(poses)
    if calib is not None or times is not None or pose_frame != "auto":
        raise ConfigError("--calib, --times and --pose-frame go with --poses")
    from .. import registry
    from ..frames import HeadSequence

    spec = dataset or "sim"
    ds = registry.create_dataset(spec)
    if sequences:
        ids = [s.strip() for s in sequences.split(",") if s.strip()]
    else:
        default = getattr(ds, "default_sequences", None)
        ids = list(default()) if callable(default) else list(dict.fromkeys(s for p in protos for s in p.test_sequences))
    out = []
    for s in ids:
        seq = ds.open(s)
        out.append((s, HeadSequence(seq, frames) if frames else seq))
    simulated = spec.partition(":")[0] == "sim"
    return out, f"dataset {spec}" + (" (SIMULATED)" if simulated else "")


def _read_times(path: str, n: int):
    """A times.txt (one time a line, seconds) of n frames."""
    import numpy as np

    from ..errors import DataError

    try:
        t = np.loadtxt(path, dtype=np.float64, ndmin=1)
    except (OSError, ValueError) as e:
        raise DataError(f"{path}: cannot read times ({e})") from None
    if t.shape != (n,):
        raise DataError(f"{path}: {t.shape[0] if t.ndim else 0} times for {n} poses")
    return t
