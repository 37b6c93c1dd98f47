"""ROS messages as arrays: sensor_msgs/PointCloud2 clouds and the /tf tree (any ROS version:
the messages are the ones `rosbags` deserializes)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..dataset import drop_invalid_points
from ..errors import DataError
from . import poses as P

#: PointField datatypes (sensor_msgs/PointField) as numpy type codes.
POINTFIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def stamp(header: Any) -> float:
    """A std_msgs/Header's stamp in seconds."""
    return float(header.stamp.sec) + 1e-9 * float(header.stamp.nanosec)


def transform_matrix(t: Any, q: Any) -> np.ndarray:
    """4x4 transform of a translation (x, y, z) and a quaternion (x, y, z, w) message."""
    return P.quat_to_matrix(np.array([[t.x, t.y, t.z]]), np.array([[q.x, q.y, q.z, q.w]]))[0]


def cloud_points(msg: Any, where: str) -> tuple[np.ndarray, int]:
    """x, y, z, intensity (N, 4) float32 of a PointCloud2 message without invalid points
    (non-finite or beyond MAX_RANGE_M: `drop_invalid_points`), and how many were dropped."""
    fields = {f.name: f for f in msg.fields}
    missing = [k for k in "xyz" if k not in fields]
    if missing:
        raise DataError(f"{where}: PointCloud2 has no field(s) {', '.join(missing)} (fields: {', '.join(fields)})")
    names = [k for k in ("x", "y", "z", "intensity") if k in fields]
    endian = ">" if msg.is_bigendian else "<"
    try:
        formats = [endian + POINTFIELD_TYPES[int(fields[k].datatype)] for k in names]
    except KeyError:
        raise DataError(f"{where}: PointCloud2 field of unknown datatype") from None
    dt = np.dtype({"names": names, "formats": formats, "offsets": [int(fields[k].offset) for k in names],
                   "itemsize": int(msg.point_step)})
    h, w, step, row = int(msg.height), int(msg.width), int(msg.point_step), int(msg.row_step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if w * step > row or len(data) < h * row:
        raise DataError(f"{where}: PointCloud2 data holds {len(data)} bytes, {h} x {row} expected (truncated?)")
    rows = data[: h * row].reshape(h, row)[:, : w * step]
    arr = np.ascontiguousarray(rows).view(dt).reshape(-1)
    pts = np.zeros((len(arr), 4), dtype=np.float32)
    for k, name in enumerate(names):
        pts[:, k] = arr[name]
    return drop_invalid_points(pts)


@dataclass
class TFTree:
    """Transforms of /tf and /tf_static: parent of each child frame, static transforms and
    time series of dynamic ones; `add` takes geometry_msgs/TransformStamped messages."""

    parent: dict[str, str] = field(default_factory=dict)
    static: dict[str, np.ndarray] = field(default_factory=dict)
    series: dict[str, tuple[list[float], list[np.ndarray]]] = field(default_factory=dict)

    def add(self, tf: Any, static: bool) -> None:
        """Record one geometry_msgs/TransformStamped (of /tf_static when `static`)."""
        child, par = tf.child_frame_id.strip("/"), tf.header.frame_id.strip("/")
        self.parent[child] = par
        m = transform_matrix(tf.transform.translation, tf.transform.rotation)
        if static:
            self.static[child] = m
        else:
            ts, ms = self.series.setdefault(child, ([], []))
            ts.append(stamp(tf.header))
            ms.append(m)

    def chain(self, frame: str) -> list[str]:
        """`frame` and its ancestors up to the root."""
        out = [frame]
        while out[-1] in self.parent and len(out) < 64:
            out.append(self.parent[out[-1]])
        return out

    def from_root(self, frame: str, times: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
        """T_root_frame at `times` and the mask of times at which every dynamic link has a pose."""
        out = np.tile(np.eye(4), (len(times), 1, 1))
        ok = np.ones(len(times), dtype=bool)
        for child in self.chain(frame)[:-1]:
            if child in self.static:
                link = np.broadcast_to(self.static[child], out.shape)
            else:
                ts, ms = self.series[child]
                order = np.argsort(ts, kind="stable")
                t_arr, m_arr = np.asarray(ts)[order], np.asarray(ms)[order]
                t_arr, first = np.unique(t_arr, return_index=True)
                got, keep = P.pair_poses(times, t_arr, m_arr[first], tol)
                link = np.tile(np.eye(4), (len(times), 1, 1))
                link[keep] = got
                mask = np.zeros(len(times), dtype=bool)
                mask[keep] = True
                ok &= mask
            out = link @ out
        return out, ok

    def static_between(self, a: str, b: str) -> np.ndarray | None:
        """T_a_b when a and b are joined by static links only, else None."""
        ca, cb = self.chain(a), self.chain(b)
        common = next((f for f in ca if f in cb), None)
        if common is None or any(f not in self.static for f in ca[: ca.index(common)] + cb[: cb.index(common)]):
            return None
        ra = self.from_root_static(ca[: ca.index(common) + 1])
        rb = self.from_root_static(cb[: cb.index(common) + 1])
        return np.linalg.inv(ra) @ rb

    def from_root_static(self, chain: list[str]) -> np.ndarray:
        """T_last_first for a chain of static links (first = the frame, last = an ancestor)."""
        out = np.eye(4)
        for child in chain[:-1]:
            out = self.static[child] @ out
        return out
