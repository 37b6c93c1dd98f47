"""Which frame a trajectory file's poses are in: LiDAR (z up, the convention every run needs) or
KITTI's left camera (y down, z forward), and turning the latter into the former with a calib.txt.

KITTI ships camera poses; read as LiDAR poses they put the ground plane on x-z and the revisit
distance on the wrong plane, silently. So a KITTI-format trajectory that looks like camera poses
(`looks_like_camera_frame`) and comes with no calibration is an error, unless `frame=lidar` says
the poses are LiDAR poses. TUM trajectories are taken as given: TUM is the robotics convention
(poses of the sensor, z up), and the check does not look at them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ConfigError, DataError
from .poses import Trajectory

#: The calibration file looked for beside a KITTI-format poses file.
CALIB_NAME = "calib.txt"
#: Metres of travel below which a trajectory's frame is not judged (too little motion to tell).
MIN_TRAVEL_M = 1.0
#: Camera-like: the poses' y axes agree to this (norm of their mean) ...
AXIS_AGREEMENT = 0.9
#: ... the spread of positions along that axis is at most this share of the spread across it ...
PLANE_FLATNESS = 0.25
#: ... and, where the poses share one heading (x axes agreeing too), the main direction of motion
#: is not along their x axes (more than this many times as along their z axes): a LiDAR driving
#: straight (x forward, z up) also moves in its own x-z plane.
FORWARD_RATIO = 2.0
#: What a dataset's error message tells the user to do.
DATASET_HINT = (f"pass calib=FILE (a KITTI calib.txt with Tr) or put {CALIB_NAME} beside the poses file; "
                "frame=lidar if they are LiDAR poses (z up)")


def looks_like_camera_frame(poses: np.ndarray) -> bool:
    """Whether sensor-to-world poses (n, 4, 4) move like a KITTI camera's: in a plane normal to
    the poses' (shared) y axis, turning about it or else not moving along their x axes. False when they travel less
    than MIN_TRAVEL_M (nothing to judge) and for planar x-y motion with z up. Needs no order:
    any subset of a trajectory's frames is judged alike."""
    poses = np.asarray(poses, dtype=np.float64)
    if len(poses) < 2:
        return False
    p, R = poses[:, :3, 3], poses[:, :3, :3]
    if np.linalg.norm(np.diff(p, axis=0), axis=1).sum() < MIN_TRAVEL_M:
        return False
    y_mean = R[:, :, 1].mean(axis=0)
    if np.linalg.norm(y_mean) < AXIS_AGREEMENT:
        return False
    u = y_mean / np.linalg.norm(y_mean)
    c = p - p.mean(axis=0)
    h = c @ u
    across = np.sqrt(np.mean(np.sum((c - h[:, None] * u) ** 2, axis=1)))
    if h.std() > PLANE_FLATNESS * across:
        return False
    if np.linalg.norm(R[:, :, 0].mean(axis=0)) < AXIS_AGREEMENT:
        return True  # turning about the y axis
    d = np.linalg.svd(c, full_matrices=False)[2][0]  # one heading: the main direction of motion
    along_x, along_z = np.abs(d @ R[:, :, 0].T).mean(), np.abs(d @ R[:, :, 2].T).mean()
    return bool(along_x <= FORWARD_RATIO * along_z)


def check_pose_frame(path: str | Path, poses: np.ndarray, calib_given: bool, frame: str = "auto",
                     fmt: str = "kitti", hint: str = DATASET_HINT) -> None:
    """DataError naming `path` when poses read from it cannot be taken as LiDAR poses: KITTI-format
    poses (`fmt`) that look like camera poses with no calibration (`frame` auto), or `frame`
    camera without a calibration. `frame` lidar, a calibration, or a TUM file pass. `hint`
    says what to do (the dataset's options by default)."""
    if calib_given or frame == "lidar":
        return
    if frame == "camera":
        raise DataError(f"{path}: frame=camera needs the camera-to-LiDAR calibration: {hint}")
    if fmt == "kitti" and looks_like_camera_frame(poses):
        raise DataError(f"{path}: these KITTI poses look like camera poses (y down, moving in the x-z plane) "
                        f"and no calibration was found: {hint}")


def find_calib(traj: Trajectory, calib: Path | None, frame: str) -> Path | None:
    """The calibration that applies to a trajectory: `calib` when given, else `calib.txt` beside a
    KITTI-format poses file (beside any with frame=camera), else None; never one with frame=lidar
    (ConfigError when `calib` is given with it)."""
    if frame == "lidar":
        if calib is not None:
            raise ConfigError(f"{traj.path}: calib= and frame=lidar contradict each other (calib turns camera "
                              "poses into LiDAR poses); give one")
        return None
    if calib is not None:
        return calib
    if traj.path is not None and (traj.format == "kitti" or frame == "camera"):
        beside = traj.path.parent / CALIB_NAME
        if beside.is_file():
            return beside
    return None


def to_lidar_frame(traj: Trajectory, calib: Path | None = None, frame: str = "auto",
                   hint: str = DATASET_HINT) -> Path | None:
    """Turn `traj.poses` into LiDAR poses in place: with the calibration `find_calib` finds (KITTI
    camera poses -> LiDAR poses with its Tr), else as given after `check_pose_frame` (whose error
    tells the user `hint`). Returns the calibration file used (None when none)."""
    from .kitti import camera_to_lidar, read_calib

    used = find_calib(traj, calib, frame)
    if used is None:
        check_pose_frame(traj.path or "poses", traj.poses, False, frame, traj.format, hint)
        return None
    traj.poses = camera_to_lidar(traj.poses, read_calib(used)["Tr"])
    return used
