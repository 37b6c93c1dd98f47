"""`lcdbench simulate`: write simulated scans in the KITTI odometry layout, compare the
simulator with real KITTI data (revisit geometry, top views of local maps), or fingerprint its
output (lcdbench.simcheck)."""

from __future__ import annotations

from pathlib import Path

import click

#: Real KITTI sequences with loops whose revisit geometry --revisit-stats reports.
KITTI_LOOP_SEQUENCES = ("00", "05", "06", "08")


@click.command("simulate")
@click.option("--sequence", "-s", default=None, help="Simulator sequence id (00-10).")
@click.option("--poses", type=click.Path(exists=True, dir_okay=False), default=None, help="Drive along a KITTI poses file instead.")
@click.option("--calib", type=click.Path(exists=True, dir_okay=False), default=None, help="calib.txt with Tr for --poses.")
@click.option("--frames", "-n", type=int, default=None, help="Number of frames (default: the sequence's length).")
@click.option("--out", "-o", type=click.Path(), default=None, help="Dataset root to write (KITTI layout).")
@click.option("--revisit-stats", is_flag=True,
              help="Print the revisit geometry (offsets, headings, opposite share, counts) of the simulated "
                   "sequences (--sequence: that one) and, with --kitti, of real KITTI 00, 05, 06, 08; write nothing.")
@click.option("--topview-stats", is_flag=True,
              help="Print top-view statistics (occupied share, value histogram, edge density, reflectance) of "
                   "2-scan local maps of the simulator (--sequence, default 00) and, with --kitti, of the real "
                   "scans 94-95 and 198-199 of KITTI 00; write nothing.")
@click.option("--fingerprint", is_flag=True,
              help="Print digests of the poses and of freshly simulated scans (scan cache bypassed) of every "
                   "sequence (--sequence: that one) and of a route scenario, to compare the simulator's output "
                   "before and after a code change on one machine; write nothing.")
@click.option("--kitti", "kitti_root", type=click.Path(exists=True, file_okay=False), default=None,
              help="KITTI root with poses/SS.txt (and sequences/00/velodyne, calib/) for the comparisons.")
def command(sequence: str | None, poses: str | None, calib: str | None, frames: int | None, out: str | None,
            revisit_stats: bool, topview_stats: bool, fingerprint: bool, kitti_root: str | None) -> None:
    """Simulate a sequence (SIMULATED data) and write it as KITTI velodyne/calib/times/poses.

    \b
    lcdbench simulate --sequence 00 --out data/sim
    lcdbench simulate --poses poses/08.txt --calib calib.txt --out data/sim08
    lcdbench simulate --revisit-stats --kitti ../shared/kitti
    lcdbench simulate --topview-stats --kitti ../shared/kitti
    lcdbench simulate --fingerprint

    With --poses the simulated car drives along the file's trajectory (camera poses turned into
    LiDAR poses with Tr from --calib, or the simulator's own mounting) through a city built around
    it, with parked cars that come and go and traffic along the route; x, y and heading follow
    the file, height and tilt a ground plane fitted under the route.

    A revisit (for --revisit-stats) is a frame with an earlier frame within 5 m on the ground
    plane, the 50 frames before it excluded (lcdbench/simcheck/revisit_stats.py).
    """
    from ..errors import ConfigError

    if frames is not None and frames < 1:
        raise ConfigError("--frames must be >= 1")
    if calib is not None and poses is None:
        raise ConfigError("--calib only applies with --poses")
    if revisit_stats or topview_stats or fingerprint:
        if out is not None or poses is not None:
            raise ConfigError("--revisit-stats / --topview-stats / --fingerprint write nothing: drop --out and --poses")
        if fingerprint:
            click.echo(_fingerprint_table(sequence))
        if revisit_stats:
            click.echo(_revisit_table(sequence, kitti_root))
        if topview_stats:
            click.echo(_topview_table(sequence or "00", kitti_root))
        return
    if out is None:
        raise ConfigError("--out is required to write scans")
    _write(sequence, poses, calib, frames, out)


def _write(sequence: str | None, poses: str | None, calib: str | None, frames: int | None, out: str) -> None:
    from ..datasets.kitti import SIM_CALIB, camera_to_lidar, read_calib, read_poses, write_sequence
    from ..datasets.sim import SimDataset, SimSequence
    from ..errors import ConfigError
    from ..sim import config as C
    from ..sim.scenario import along_route

    if poses is None:
        seq_id = sequence or "00"
        seq = SimDataset().open(seq_id)
        cal = SIM_CALIB
    else:
        cal = read_calib(calib) if calib else SIM_CALIB
        cam = read_poses(poses)
        if len(cam) == 0:
            raise ConfigError(f"{poses}: no poses")
        seq_id = sequence or (Path(poses).stem if Path(poses).stem.isdigit() else "00")
        seq = SimSequence(seq_id, along_route(camera_to_lidar(cam, cal["Tr"]), seq=seq_id, frames=frames))
    n = len(seq) if frames is None else min(frames, len(seq))
    seq_dir = write_sequence(out, seq_id, seq, frames=n, calib=cal)
    click.echo(f"wrote {n} SIMULATED scans ({C.SIM_VERSION}) of sequence {seq_id} to {seq_dir}")


def _revisit_table(sequence: str | None, kitti_root: str | None) -> str:
    from ..datasets.kitti import read_poses
    from ..errors import ConfigError
    from ..protocol import Protocol
    from ..sim import config as C
    from ..simcheck import revisit_stats as R
    from ..sim.scenario import procedural

    if sequence is not None and sequence not in C.SEQUENCES:
        raise ConfigError(f"sim dataset has no sequence {sequence!r}; known: {', '.join(C.SEQUENCES)}")
    rows, real, sim = [], [], []
    if kitti_root is not None:
        for s in KITTI_LOOP_SEQUENCES:
            path = Path(kitti_root) / "poses" / f"{s}.txt"
            if not path.is_file():
                raise ConfigError(f"{path}: no such poses file")
            xy, yaw = R.xy_yaw_from_kitti_camera(read_poses(path))
            pairs = R.revisit_pairs(xy, yaw)
            real.append((pairs, len(xy)))
            rows.append((f"KITTI {s} (real)", R.summarize(pairs, len(xy))))
        rows.append(("KITTI 00, 05, 06, 08 pooled", R.pooled([p for p, _ in real], sum(n for _, n in real))))
    ids = [sequence] if sequence else [s for s, spec in C.SEQUENCES.items() if spec.revisit != "none"]
    for s in ids:
        xy, yaw = R.xy_yaw_from_z_up(procedural(s).poses)
        pairs = R.revisit_pairs(xy, yaw)
        sim.append((pairs, len(xy)))
        rows.append((f"sim {s} ({C.SEQUENCES[s].revisit}, SIMULATED)", R.summarize(pairs, len(xy))))
    if len(sim) > 1:
        rows.append((f"sim {', '.join(ids)} pooled (SIMULATED)", R.pooled([p for p, _ in sim], sum(n for _, n in sim))))
        test_ids = Protocol.test_sequences  # the default protocol's
        test = [(p, n) for s, (p, n) in zip(ids, sim) if s in test_ids]
        rows.append((f"sim {', '.join(test_ids)} pooled: the test sequences (SIMULATED)",
                     R.pooled([p for p, _ in test], sum(n for _, n in test))))
    return f"Revisit geometry ({C.SIM_VERSION}; revisit: an earlier frame within 5 m, 50 frames excluded)\n\n" + R.markdown_table(rows)


def _topview_table(sequence: str, kitti_root: str | None) -> str:
    from ..sim import config as C
    from ..simcheck import topview_stats as T

    rows = []
    if kitti_root is not None:
        rows.append(("KITTI 00 frames 95, 199 (real)", T.summarize(T.kitti_frames(kitti_root))))
    spec = C.SEQUENCES.get(sequence)
    n = spec.frames if spec else 1
    ends = [int(v) for v in (n * (k + 0.5) / T.SIM_VIEWS for k in range(T.SIM_VIEWS))]
    rows.append((f"sim {sequence} frames {', '.join(map(str, ends))} (SIMULATED)", T.summarize(T.sim_frames(sequence, ends))))
    return (f"Top views of 2-scan local maps ({C.SIM_VERSION}; default MapSpec and mapper)\n\n" + T.markdown_table(rows))


def _fingerprint_table(sequence: str | None) -> str:
    from ..errors import ConfigError
    from ..sim import config as C
    from ..simcheck.fingerprint import fingerprints
    from ..simcheck.sources import source_digest

    if sequence is not None and sequence not in C.SEQUENCES:
        raise ConfigError(f"sim dataset has no sequence {sequence!r}; known: {', '.join(C.SEQUENCES)}")
    prints = fingerprints([sequence] if sequence else None, route=sequence is None)
    lines = [f"Fingerprints ({C.SIM_VERSION}, code {source_digest()}; poses, times, first, middle and last scan)"]
    lines += [f"{k:6s} {v}" for k, v in prints.items()]
    return "\n".join(lines)
