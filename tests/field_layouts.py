"""Test fixtures of the field's datasets, written at test time in each dataset's own layout from
simulated frames (`recordings.sim_frames`): each writer returns the dataset spec and the scans as
the layout stores them (NCLT quantises to 5 mm), the frames' poses being the LiDAR poses the
reader must give back. The frames' first pose is the identity, as the readers that re-base their
poses on the first one (mulran, boreas, newer-college, kitti-raw) give it."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np
from recordings import T0, Frames
from scipy.spatial.transform import Rotation

from lcdbench.datasets.poses import matrix_to_quat


def rebased(frames: Frames) -> Frames:
    """The frames with poses relative to the first one."""
    first = np.linalg.inv(frames.poses[0])
    return Frames(frames.id, frames.scans, first @ frames.poses, frames.times)


def _rows(path: Path, rows: list[str], header: str = "") -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(header + "".join(r + "\n" for r in rows))


def _f(vals) -> str:
    return " ".join(f"{v:.17g}" for v in np.ravel(vals))


def _datetime(t: float) -> str:
    whole = int(np.floor(t))
    day = dt.datetime.fromtimestamp(whole, tz=dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S")
    return f"{day}.{int(round((t - whole) * 1e9)):09d}"


def _bins(folder: Path, scans: list[np.ndarray], names: list[str], cols: int = 4) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name, pts in zip(names, scans):
        rec = np.zeros((len(pts), cols), "<f4")
        rec[:, :4] = pts
        rec.tofile(folder / name)


def ns(frames: Frames) -> list[int]:
    """The frames' times as integer nanoseconds (microsecond steps, so µs names agree)."""
    return [int(round((T0 + t) * 1e6)) * 1000 for t in frames.times]


def mulran(root: Path, frames: Frames) -> tuple[str, list[np.ndarray]]:
    from kiss_icp.datasets.mulran import MulranDataset

    seq = root / "00"
    _bins(seq / "Ouster", frames.scans, [f"{t}.bin" for t in ns(frames)])
    e = MulranDataset._get_calibration(None)[0]
    base = frames.poses @ np.linalg.inv(e)
    _rows(seq / "global_pose.csv", [f"{t}," + ",".join(f"{v:.17g}" for v in b[:3].ravel()) for t, b in zip(ns(frames), base)])
    return f"mulran:{root}", frames.scans


def nclt(root: Path, frames: Frames) -> tuple[str, list[np.ndarray]]:
    from lcdbench.datasets.nclt import write_velodyne_sync

    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    seq = root / "00" / "velodyne_sync"
    seq.mkdir(parents=True)
    us = [t // 1000 for t in ns(frames)]
    scans = [write_velodyne_sync(seq / f"{u}.bin", pts) for u, pts in zip(us, frames.scans)]
    body = flip @ frames.poses @ flip  # velodyne_sync's points are in the body frame: NED, flipped
    ypr = Rotation.from_matrix(body[:, :3, :3]).as_euler("ZYX")
    rows = [f"{u}," + ",".join(f"{v:.17g}" for v in (*b[:3, 3], r, p, y)) for u, b, (y, p, r) in zip(us, body, ypr)]
    first, last = rows[0].split(",", 1)[1], rows[-1].split(",", 1)[1]
    rows = [f"{us[0] - 5000},{first}", *rows, f"{us[-1] + 5000},{last}"]  # the ground truth spans the scans
    _rows(root / "ground_truth" / "groundtruth_00.csv", rows)
    return f"nclt:{root}", scans


#: KITTI-360-like calibration: camera 0 looks forward 0.8 m ahead of the GPS/IMU, the LiDAR sits 0.3 m above it.
CAM_TO_POSE = np.array([[0.0, 0, 1, 0.8], [-1, 0, 0, 0.3], [0, -1, 0, 1.0]])
CAM_TO_VELO = np.array([[0.0, -1, 0, 0.05], [0, 0, -1, -0.3], [1, 0, 0, -0.25]])


def _h(m34: np.ndarray) -> np.ndarray:
    return np.vstack([m34, [0, 0, 0, 1]])


def kitti360(root: Path, frames: Frames, posed: slice = slice(None)) -> tuple[str, list[np.ndarray]]:
    vel = root / "data_3d_raw" / "00" / "velodyne_points"
    _bins(vel / "data", frames.scans, [f"{i:010d}.bin" for i in range(len(frames.scans))])
    _rows(vel / "timestamps.txt", [_datetime(T0 + t) for t in frames.times])
    imu_velo = _h(CAM_TO_POSE) @ np.linalg.inv(_h(CAM_TO_VELO))
    imu = frames.poses @ np.linalg.inv(imu_velo)
    idx = np.arange(len(imu))[posed]
    _rows(root / "data_poses" / "00" / "poses.txt", [f"{i} " + _f(imu[i][:3]) for i in idx])
    _rows(root / "calibration" / "calib_cam_to_pose.txt", ["image_00: " + _f(CAM_TO_POSE), "image_01: " + _f(CAM_TO_POSE)])
    _rows(root / "calibration" / "calib_cam_to_velo.txt", [_f(CAM_TO_VELO)])
    return f"kitti360:{root}", frames.scans


#: The IMU 0.8 m behind and 0.9 m below the Velodyne, yawed by 1 degree.
def imu_to_velo() -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = Rotation.from_euler("z", 1.0, degrees=True).as_matrix()
    out[:3, 3] = [-0.8, 0.0, 0.9]
    return out


def kitti_raw(root: Path, frames: Frames, drive: str = "2011_10_03/2011_10_03_drive_0027_sync") -> tuple[str, list[np.ndarray]]:
    """The frames as a KITTI raw drive (by default odometry sequence 00's)."""
    date = root / drive.split("/")[0]
    drive = root / drive
    n = len(frames.scans)
    _bins(drive / "velodyne_points" / "data", frames.scans, [f"{i:010d}.bin" for i in range(n)])
    _rows(drive / "velodyne_points" / "timestamps.txt", [_datetime(T0 + t) for t in frames.times])
    tvi = imu_to_velo()
    _rows(date / "calib_imu_to_velo.txt", ["calib_time: 25-May-2012 16:47:16", "R: " + _f(tvi[:3, :3]), "T: " + _f(tvi[:3, 3])])
    _rows(date / "calib_velo_to_cam.txt", ["calib_time: 15-Mar-2012 11:37:16", "R: 0 -1 0 0 0 -1 1 0 0",
                                           "T: 0 -0.08 -0.27"])
    cam = ["calib_time: 09-Jan-2012 13:57:47"]
    for k in range(4):
        cam += [f"R_rect_0{k}: 1 0 0 0 1 0 0 0 1", f"P_rect_0{k}: 720 0 620 {-388.8 * k} 0 720 188 0 0 0 1 0"]
    _rows(date / "calib_cam_to_cam.txt", cam)
    er, lat0, lon0 = 6378137.0, 49.0, 8.4
    scale = np.cos(np.deg2rad(lat0))
    origin = np.array([scale * lon0 * np.pi * er / 180.0, scale * er * np.log(np.tan((90.0 + lat0) * np.pi / 360.0)), 110.0])
    w_imu = frames.poses @ tvi
    ypr = Rotation.from_matrix(w_imu[:, :3, :3]).as_euler("ZYX")
    for i in range(n):
        t = w_imu[i, :3, 3] + origin
        lon = t[0] * 180.0 / (scale * np.pi * er)
        lat = 360.0 / np.pi * np.arctan(np.exp(t[1] / (scale * er))) - 90.0
        yaw, pitch, roll = ypr[i]
        vals = [lat, lon, t[2], roll, pitch, yaw] + [0.0] * 19
        _rows(drive / "oxts" / "data" / f"{i:010d}.txt", [_f(vals) + " 4 10 5 5 6"])
    return f"kitti-raw:{root},range=drive", frames.scans


def boreas(root: Path, frames: Frames) -> tuple[str, list[np.ndarray]]:
    seq = root / "00"
    us = [t // 1000 for t in ns(frames)]
    _bins(seq / "lidar", frames.scans, [f"{u}.bin" for u in us], cols=6)
    ypr = Rotation.from_matrix(np.transpose(frames.poses[:, :3, :3], (0, 2, 1))).as_euler("ZYX")  # kiss-icp's C is R^T
    rows = [",".join(f"{v:.17g}" for v in (u, *p[:3, 3], 0, 0, 0, r, pi, y, 0, 0, 0))
            for u, p, (y, pi, r) in zip(us, frames.poses, ypr)]
    _rows(seq / "applanix" / "lidar_poses.csv", rows, "GPSTime,easting,northing,altitude,vel_east,vel_north,vel_up,"
          "roll,pitch,heading,angvel_z,angvel_y,angvel_x\n")
    return f"boreas:{root}", frames.scans


def newer_college(root: Path, frames: Frames) -> tuple[str, list[np.ndarray]]:
    from pypcd4 import PointCloud
    from pyquaternion import Quaternion

    seq = root / "00"
    scans = seq / "raw_format" / "ouster_scan"
    scans.mkdir(parents=True)
    stamps = [divmod(t, 10**9) for t in ns(frames)]
    for (s, nsec), pts in zip(stamps, frames.scans):
        PointCloud.from_points(pts, ("x", "y", "z", "intensity"), (np.float32,) * 4).save(scans / f"cloud_{s}_{nsec:09d}.pcd")
    t_cl = np.eye(4, dtype=np.float32)  # kiss-icp's base-to-LiDAR extrinsic, as float32 as it keeps it
    t_cl[:3, :3] = Quaternion(x=0, y=0, z=0.924, w=0.383).rotation_matrix
    t_cl[:3, 3] = np.array([-0.084, -0.025, 0.050], dtype=np.float32)
    base = frames.poses @ np.linalg.inv(t_cl.astype(np.float64))
    q = matrix_to_quat(base)
    _rows(seq / "ground_truth" / "registered_poses.csv",
          [f"{s},{nsec}," + ",".join(f"{v:.17g}" for v in (*b[:3, 3], *qq)) for (s, nsec), b, qq in zip(stamps, base, q)],
          "#sec,nsec,x,y,z,qx,qy,qz,qw\n")
    return f"newer-college:{root}", frames.scans


HELIPR_OUSTER = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("t", "<u4"),
                          ("reflectivity", "<u2"), ("ring", "<u2"), ("ambient", "<u2")])


def helipr(root: Path, frames: Frames) -> tuple[str, list[np.ndarray]]:
    seq = root / "00"
    folder = seq / "LiDAR" / "Ouster"
    folder.mkdir(parents=True)
    for t, pts in zip(ns(frames), frames.scans):
        rec = np.zeros(len(pts), HELIPR_OUSTER)
        for k, name in enumerate(("x", "y", "z", "intensity")):
            rec[name] = pts[:, k]
        rec["t"] = np.arange(len(pts))
        rec.tofile(folder / f"{t}.bin")
    q = matrix_to_quat(frames.poses)
    _rows(seq / "LiDAR_GT" / "global_Ouster_gt.txt",
          [f"{t} " + _f((*p[:3, 3], *qq)) for t, p, qq in zip(ns(frames), frames.poses, q)])
    return f"helipr:{root}", frames.scans


WRITERS = {"mulran": mulran, "nclt": nclt, "kitti360": kitti360, "kitti-raw": kitti_raw, "boreas": boreas,
           "newer-college": newer_college, "helipr": helipr}
