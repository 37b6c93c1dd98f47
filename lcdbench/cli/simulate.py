"""`lcdbench simulate`: write simulated scans in the KITTI odometry layout."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("simulate")
@click.option("--sequence", "-s", default=None, help="Simulator sequence id (00-10).")
@click.option("--poses", type=click.Path(exists=True, dir_okay=False), default=None, help="Drive along a KITTI poses file instead.")
@click.option("--calib", type=click.Path(exists=True, dir_okay=False), default=None, help="calib.txt with Tr for --poses.")
@click.option("--frames", "-n", type=int, default=None, help="Number of frames (default: the sequence's length).")
@click.option("--out", "-o", type=click.Path(), required=True, help="Dataset root to write (KITTI layout).")
def command(sequence: str | None, poses: str | None, calib: str | None, frames: int | None, out: str) -> None:
    """Simulate a sequence (SIMULATED data) and write it as KITTI velodyne/calib/times/poses.

    \b
    lcdbench simulate --sequence 00 --out data/sim
    lcdbench simulate --poses poses/08.txt --calib calib.txt --out data/sim08

    With --poses the simulated car drives along the file's trajectory (camera poses turned into
    LiDAR poses with Tr from --calib, or the simulator's own mounting) through a city built around
    it; x, y and heading follow the file, height and tilt a ground plane fitted under the route.
    """
    from ..datasets.kitti import SIM_CALIB, camera_to_lidar, read_calib, read_poses, write_sequence
    from ..datasets.sim import SimDataset, SimSequence
    from ..errors import ConfigError
    from ..sim import config as C
    from ..sim.scenario import along_route

    if frames is not None and frames < 1:
        raise ConfigError("--frames must be >= 1")
    if calib is not None and poses is None:
        raise ConfigError("--calib only applies with --poses")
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
