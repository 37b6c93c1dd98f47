"""Trajectory files and pairing poses with scans by timestamp.

Two formats, told apart by the number of values a line:

    KITTI  12 values: a 3x4 row-major sensor-to-world transform, one line a frame, no time
    TUM     8 values: `t x y z qx qy qz qw` (quaternion last, scalar last), lines starting with
            `#` are comments

`pair_poses` gives each scan time the pose of a trajectory: interpolated (linear position,
spherical rotation) when the trajectory has a pose within the tolerance on both sides of the
scan, else the nearest pose when it lies within the tolerance, else none (the scan is dropped).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DataError

log = logging.getLogger(__name__)

#: Pose file formats, named by the number of values on a line.
FORMATS = {"kitti": 12, "tum": 8}
#: Seconds between a scan and the poses it may take (interpolated or nearest); one place.
POSE_TOLERANCE_S = 0.1
#: A trajectory that gives poses to fewer than this share of the scans is an error, not a drop.
MIN_COVERAGE = 0.5
#: Frame period assumed when a recording gives no scan times (KITTI's 10 Hz).
DEFAULT_PERIOD_S = 0.1


@dataclass
class Trajectory:
    """Poses (n, 4, 4) sensor-to-world, their times (n,) seconds or None (KITTI files carry
    none), the format read and the file."""

    poses: np.ndarray
    times: np.ndarray | None
    format: str
    path: Path | None = None

    def __len__(self) -> int:
        return int(self.poses.shape[0])


def _rows(path: Path) -> list[tuple[int, list[str]]]:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise DataError(f"{path}: missing poses file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise DataError(f"{path}: cannot read poses file ({e})") from None
    out = []
    for k, ln in enumerate(text.splitlines()):
        s = ln.strip()
        if s and not s.startswith("#"):
            out.append((k + 1, s.replace(",", " ").split()))
    if not out:
        raise DataError(f"{path}: empty poses file")
    return out


def detect_format(path: str | Path) -> str:
    """`kitti` or `tum` from the first data line of a poses file; DataError otherwise."""
    path = Path(path)
    lineno, vals = _rows(path)[0]
    for name, count in FORMATS.items():
        if len(vals) == count:
            return name
    raise DataError(f"{path}:{lineno}: unknown pose format: {len(vals)} values a line "
                    "(expected 12 for KITTI or 8 for TUM 't x y z qx qy qz qw')")


def quat_to_matrix(xyz: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    """(n, 4, 4) transforms from positions (n, 3) and unit quaternions (n, 4) x, y, z, w."""
    from scipy.spatial.transform import Rotation

    out = np.tile(np.eye(4), (len(xyz), 1, 1))
    if len(xyz):
        out[:, :3, :3] = Rotation.from_quat(quat_xyzw).as_matrix()
        out[:, :3, 3] = xyz
    return out


def matrix_to_quat(poses: np.ndarray) -> np.ndarray:
    """Unit quaternions (n, 4) x, y, z, w of transforms (n, 4, 4)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.asarray(poses)[:, :3, :3]).as_quat()


def read_trajectory(path: str | Path, fmt: str = "auto") -> Trajectory:
    """A KITTI or TUM poses file (`fmt`: kitti, tum or auto); a bad line is a DataError naming
    the file and line."""
    path = Path(path)
    if fmt == "auto":
        fmt = detect_format(path)
    if fmt not in FORMATS:
        raise DataError(f"{path}: unknown pose format {fmt!r}; known: auto, {', '.join(FORMATS)}")
    count = FORMATS[fmt]
    rows = _rows(path)
    vals = []
    for lineno, parts in rows:
        if len(parts) != count:
            raise DataError(f"{path}:{lineno}: expected {count} values ({fmt}), got {len(parts)}")
        try:
            row = [float(v) for v in parts]
        except ValueError:
            raise DataError(f"{path}:{lineno}: not a list of numbers") from None
        if not np.isfinite(row).all():
            raise DataError(f"{path}:{lineno}: non-finite value")
        vals.append(row)
    data = np.array(vals, dtype=np.float64).reshape(-1, count)
    if fmt == "kitti":
        poses = np.tile(np.eye(4), (len(data), 1, 1))
        poses[:, :3, :] = data.reshape(-1, 3, 4)
        return Trajectory(poses, None, fmt, path)
    norms = np.linalg.norm(data[:, 4:8], axis=1)
    bad = np.nonzero(np.abs(norms - 1.0) > 1e-3)[0]
    if len(bad):
        raise DataError(f"{path}:{rows[bad[0]][0]}: quaternion norm {norms[bad[0]]:.4g} is not 1")
    times = data[:, 0]
    back = np.nonzero(np.diff(times) <= 0)[0]
    if len(back):
        raise DataError(f"{path}:{rows[back[0] + 1][0]}: timestamps not increasing")
    return Trajectory(quat_to_matrix(data[:, 1:4], data[:, 4:8] / norms[:, None]), times, fmt, path)


def _fmt(vals) -> str:
    return " ".join(f"{v:.17g}" for v in vals)


def write_tum(path: str | Path, times: np.ndarray, poses: np.ndarray) -> None:
    """Write a TUM trajectory (`t x y z qx qy qz qw` a line), atomically."""
    from ..storage import atomic_write_bytes

    q = matrix_to_quat(poses)
    lines = [_fmt([t, *p[:3, 3], *qq]) for t, p, qq in zip(times, poses, q)]
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())


def write_kitti(path: str | Path, poses: np.ndarray) -> None:
    """Write a KITTI trajectory (12 values a line, 3x4 row-major), atomically."""
    from ..storage import atomic_write_bytes

    atomic_write_bytes(path, "".join(_fmt(p[:3].reshape(-1)) + "\n" for p in poses).encode())


def interpolate(times: np.ndarray, poses: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Poses at times `at` (inside [times[0], times[-1]]): linear position, slerp rotation."""
    from scipy.spatial.transform import Rotation

    times = np.asarray(times, dtype=np.float64)
    at = np.asarray(at, dtype=np.float64)
    hi = np.clip(np.searchsorted(times, at, side="left"), 1, max(1, len(times) - 1))
    lo = hi - 1
    if len(times) == 1:
        return np.repeat(poses[:1], len(at), axis=0)
    span = times[hi] - times[lo]
    a = np.clip((at - times[lo]) / np.where(span > 0, span, 1.0), 0.0, 1.0)
    r_lo = Rotation.from_matrix(poses[lo, :3, :3])
    r_hi = Rotation.from_matrix(poses[hi, :3, :3])
    rel = (r_lo.inv() * r_hi).as_rotvec()
    out = np.tile(np.eye(4), (len(at), 1, 1))
    out[:, :3, :3] = (r_lo * Rotation.from_rotvec(rel * a[:, None])).as_matrix()
    out[:, :3, 3] = poses[lo, :3, 3] + a[:, None] * (poses[hi, :3, 3] - poses[lo, :3, 3])
    return out


def pair_poses(scan_times: np.ndarray, times: np.ndarray, poses: np.ndarray,
               tolerance_s: float = POSE_TOLERANCE_S) -> tuple[np.ndarray, np.ndarray]:
    """Poses for scans at `scan_times` from a timed trajectory: (poses (m, 4, 4), indices (m,)
    of the scans that got one). A scan with trajectory poses within `tolerance_s` before and
    after it gets their interpolation; else the nearest pose if within `tolerance_s`; else none."""
    scan_times = np.asarray(scan_times, dtype=np.float64)
    times = np.asarray(times, dtype=np.float64)
    if len(times) == 0 or len(scan_times) == 0:
        return np.zeros((0, 4, 4)), np.zeros(0, dtype=np.int64)
    after = np.searchsorted(times, scan_times, side="left")  # first pose at or after the scan
    before = after - 1
    exact = (after < len(times)) & (times[np.minimum(after, len(times) - 1)] == scan_times)
    has_b = before >= 0
    has_a = after < len(times)
    dt_b = np.where(has_b, scan_times - times[np.maximum(before, 0)], np.inf)
    dt_a = np.where(has_a, times[np.minimum(after, len(times) - 1)] - scan_times, np.inf)
    inside = ~exact & (dt_b <= tolerance_s) & (dt_a <= tolerance_s)
    near = ~exact & ~inside & (np.minimum(dt_b, dt_a) <= tolerance_s)
    out = np.zeros((len(scan_times), 4, 4))
    out[exact] = poses[after[exact]]  # as given, not re-rounded through a quaternion
    if inside.any():
        out[inside] = interpolate(times, poses, scan_times[inside])
    if near.any():
        pick = np.where(dt_b[near] <= dt_a[near], before[near], after[near])
        out[near] = poses[pick]
    keep = np.nonzero(exact | inside | near)[0]
    return out[keep], keep


def attach_poses(where: str, scan_times: np.ndarray | None, traj: Trajectory, n: int,
                 tolerance_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses for n scans from a trajectory: (poses, times, kept scan indices). A KITTI trajectory
    has one pose a scan; a timed one is paired by timestamp. Too few poses is a DataError."""
    src = traj.path or where
    if traj.times is None:
        if len(traj) != n:
            raise DataError(f"{src}: {len(traj)} poses but {n} scans in {where}")
        times = scan_times if scan_times is not None else np.arange(n) * DEFAULT_PERIOD_S
        return traj.poses, times, np.arange(n)
    if scan_times is None:
        if len(traj) != n:
            raise DataError(f"{src}: a timed trajectory of {len(traj)} poses for {n} scans without times "
                            f"(add times.txt to {where} or name the scans by timestamp)")
        return traj.poses, traj.times, np.arange(n)
    poses, keep = pair_poses(scan_times, traj.times, traj.poses, tolerance_s)
    if len(keep) < max(2, MIN_COVERAGE * n):
        raise DataError(
            f"{src}: poses do not cover the scans: {len(keep)} of {n} scans have a pose within {tolerance_s:g} s "
            f"(poses {traj.times[0]:.3f}..{traj.times[-1]:.3f} s, scans {scan_times[0]:.3f}..{scan_times[-1]:.3f} s)"
        )
    if len(keep) < n:
        log.warning("%s: %d of %d scans have no pose within %g s in %s and are dropped", where, n - len(keep), n,
                    tolerance_s, src)
    return poses, scan_times[keep], keep
