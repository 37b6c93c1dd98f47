"""Reading one scan file: `.pcd` (pypcd4, else Open3D), `.ply` (ascii or binary), KITTI `.bin`,
`.npy`, as (N, 4) float32 x, y, z, intensity without invalid points (non-finite or farther than
`lcdbench.dataset.MAX_RANGE_M`: dropped and counted)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..dataset import drop_invalid_points
from ..errors import DataError

SCAN_EXTENSIONS = (".pcd", ".ply", ".bin", ".npy")


def _finite_xyzi(path: Path, xyz: np.ndarray, intensity: np.ndarray | None) -> tuple[np.ndarray, int]:
    n = len(xyz)
    pts = np.zeros((n, 4), dtype=np.float32)
    pts[:, :3] = xyz
    if intensity is not None:
        pts[:, 3] = np.asarray(intensity, dtype=np.float32).reshape(n)
    return drop_invalid_points(pts)


def _read_npy(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    try:
        a = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise DataError(f"{path}: cannot read scan ({e})") from None
    if a.ndim != 2 or a.shape[1] < 3 or not np.issubdtype(a.dtype, np.number):
        raise DataError(f"{path}: expected a numeric (N, 3) or (N, 4+) array, got {a.dtype} {a.shape}")
    return a[:, :3], (a[:, 3] if a.shape[1] > 3 else None)


def _read_pcd(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    try:
        from pypcd4 import PointCloud
    except ImportError:
        return _read_open3d(path)
    try:
        pc = PointCloud.from_path(path)
        data = pc.pc_data
    except Exception as e:  # noqa: BLE001 - a broken file raises anything in the parser
        raise DataError(f"{path}: cannot read PCD scan ({type(e).__name__}: {e})") from None
    names = data.dtype.names or ()
    if not {"x", "y", "z"} <= set(names):
        raise DataError(f"{path}: PCD has no x, y, z fields (fields: {', '.join(names)})")
    xyz = np.stack([data[k].astype(np.float64).reshape(-1) for k in "xyz"], axis=1)
    return xyz, (data["intensity"].reshape(-1) if "intensity" in names else None)


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def _read_ply(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """The vertices of a PLY file (ascii or binary), checked against the header's count: Open3D
    returns a full-size cloud of garbage for a truncated file, so it is not used here."""
    data = path.read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise DataError(f"{path}: not a PLY file (no 'ply' ... 'end_header' header)")
    body = data.index(b"\n", end) + 1
    fmt, count, props = None, None, []
    for line in data[:end].decode("ascii", "replace").splitlines()[1:]:
        w = line.split()
        if not w or w[0] in ("comment", "obj_info"):
            continue
        if w[0] == "format":
            fmt = w[1]
        elif w[0] == "element":
            if count is not None:
                break  # only the vertex element (first) is read
            if w[1] != "vertex":
                raise DataError(f"{path}: PLY's first element is {w[1]!r}, not 'vertex'")
            count = int(w[2])
        elif w[0] == "property" and count is not None:
            if w[1] == "list" or w[1] not in _PLY_TYPES:
                raise DataError(f"{path}: PLY vertex property {' '.join(w[1:])!r} is not supported")
            props.append((w[2], _PLY_TYPES[w[1]]))
    names = [n for n, _ in props]
    if count is None or not {"x", "y", "z"} <= set(names):
        raise DataError(f"{path}: PLY has no vertex element with x, y, z")
    if fmt == "ascii":
        rows = data[body:].decode("ascii", "replace").split("\n")[:count]
        try:
            arr = np.array([r.split()[: len(props)] for r in rows], dtype=np.float64)
        except ValueError:
            arr = np.zeros((0, 0))
        if arr.shape != (count, len(props)):
            raise DataError(f"{path}: PLY holds fewer than its {count} vertices (truncated?)")
        cols = {n: arr[:, k] for k, n in enumerate(names)}
    elif fmt in ("binary_little_endian", "binary_big_endian"):
        e = "<" if fmt == "binary_little_endian" else ">"
        dt = np.dtype([(n, e + t) for n, t in props])
        if len(data) - body < count * dt.itemsize:
            raise DataError(f"{path}: PLY holds {len(data) - body} bytes of vertices, "
                            f"{count * dt.itemsize} expected (truncated?)")
        arr = np.frombuffer(data, dtype=dt, count=count, offset=body)
        cols = {n: arr[n] for n in names}
    else:
        raise DataError(f"{path}: unknown PLY format {fmt!r}")
    xyz = np.stack([cols[k].astype(np.float64) for k in "xyz"], axis=1)
    return xyz, cols.get("intensity")


def _read_open3d(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    import open3d as o3d

    if path.stat().st_size == 0:
        raise DataError(f"{path}: empty scan file")
    pc = o3d.t.io.read_point_cloud(str(path), remove_nan_points=False, remove_infinite_points=False)
    if "positions" not in pc.point or len(pc.point.positions) == 0:
        raise DataError(f"{path}: cannot read scan (no points parsed; truncated or not a point cloud?)")
    xyz = pc.point.positions.numpy()
    inten = pc.point.intensity.numpy() if "intensity" in pc.point else None
    return xyz, inten


def read_scan(path: str | Path) -> tuple[np.ndarray, int]:
    """A scan file (.pcd, .ply, .bin, .npy) as (N, 4) float32 x, y, z, intensity without its
    invalid points (non-finite or beyond MAX_RANGE_M), and how many were dropped. Intensity is 0 where the file has none."""
    from .kitti import read_bin

    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".bin":
        return read_bin(path)
    if not path.is_file():
        raise DataError(f"{path}: cannot read scan (no such file)")
    if ext == ".npy":
        xyz, inten = _read_npy(path)
    elif ext == ".pcd":
        xyz, inten = _read_pcd(path)
    elif ext == ".ply":
        xyz, inten = _read_ply(path)
    else:
        raise DataError(f"{path}: unknown scan format (known: {', '.join(SCAN_EXTENSIONS)})")
    return _finite_xyzi(path, xyz, inten)
