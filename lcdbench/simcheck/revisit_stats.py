"""Revisit geometry of a trajectory: how far from, and at what heading to, its earlier visit a
revisit passes (to compare simulated routes with real KITTI ones).

A frame i revisits when some frame j < i - exclude lies within `radius_m` of it on the ground
plane; its earlier visit is the nearest such j. Per revisit:

- planar offset: |p_i - p_j| on the ground plane;
- lateral offset: the distance of p_i from the earlier trajectory's polyline (segments j-1..j+1),
  i.e. the offset across the earlier direction of travel (lane choice, position within the lane),
  free of the along-track error of 10 Hz sampling;
- heading difference: |yaw_i - yaw_j| folded to [0, 90] degrees, i.e. the deviation from
  parallel for a same-direction revisit and from anti-parallel for an opposite-direction one;
- opposite: |yaw_i - yaw_j| > 90 degrees.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

#: Defaults of the revisit definition (the KITTI convention used throughout lcdbench's docs).
RADIUS_M = 5.0
EXCLUDE_FRAMES = 50


@dataclass(frozen=True)
class RevisitStats:
    """Summary of the revisits of one trajectory (offsets in metres, headings in degrees)."""

    frames: int
    revisits: int
    planar_median_m: float
    planar_p90_m: float
    lateral_median_m: float
    lateral_p90_m: float
    heading_median_deg: float
    heading_p90_deg: float
    opposite_share: float

    def as_dict(self) -> dict:
        """Plain-data form (JSON-able)."""
        return asdict(self)


def xy_yaw_from_kitti_camera(cam_poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ground-plane positions (n, 2) and headings (n,) of KITTI camera poses (camera x and z:
    the camera's y axis points down, so x-z is the ground plane)."""
    p = np.asarray(cam_poses, dtype=np.float64)
    xy = np.stack([p[:, 0, 3], p[:, 2, 3]], axis=1)
    return xy, np.arctan2(p[:, 2, 2], p[:, 0, 2])


def xy_yaw_from_z_up(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ground-plane positions (n, 2) and headings (n,) of z-up sensor-to-world poses."""
    p = np.asarray(poses, dtype=np.float64)
    return p[:, :2, 3].copy(), np.arctan2(p[:, 1, 0], p[:, 0, 0])


def point_to_polyline(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance of point q from segment a-b."""
    ab = b - a
    den = float(ab @ ab)
    t = 0.0 if den == 0 else float(np.clip((q - a) @ ab / den, 0.0, 1.0))
    return float(np.linalg.norm(q - (a + t * ab)))


def revisit_pairs(xy: np.ndarray, yaw: np.ndarray, radius_m: float = RADIUS_M,
                  exclude: int = EXCLUDE_FRAMES) -> dict[str, np.ndarray]:
    """Per revisiting frame: its index "i", earlier visit "j", "planar" and "lateral" offsets (m),
    folded "heading" difference (rad) and "opposite" flag (see the module doc)."""
    from scipy.spatial import cKDTree

    xy = np.asarray(xy, dtype=np.float64)
    yaw = np.asarray(yaw, dtype=np.float64)
    n = len(xy)
    tree = cKDTree(xy)
    rows = []
    for i in range(exclude + 1, n):
        js = [j for j in tree.query_ball_point(xy[i], radius_m) if j < i - exclude]
        if not js:
            continue
        js = np.array(js)
        j = int(js[np.argmin(np.linalg.norm(xy[js] - xy[i], axis=1))])
        planar = float(np.linalg.norm(xy[i] - xy[j]))
        segs = [(xy[k], xy[k + 1]) for k in (j - 1, j) if 0 <= k and k + 1 < i - exclude]
        lateral = min([point_to_polyline(xy[i], a, b) for a, b in segs], default=planar)
        d = abs(float(np.angle(np.exp(1j * (yaw[i] - yaw[j])))))
        rows.append((i, j, planar, lateral, min(d, np.pi - d), d > np.pi / 2))
    if not rows:
        empty = np.zeros(0)
        return {"i": empty.astype(np.int64), "j": empty.astype(np.int64), "planar": empty, "lateral": empty,
                "heading": empty, "opposite": empty.astype(bool)}
    cols = list(zip(*rows))
    return {"i": np.array(cols[0], np.int64), "j": np.array(cols[1], np.int64), "planar": np.array(cols[2]),
            "lateral": np.array(cols[3]), "heading": np.array(cols[4]), "opposite": np.array(cols[5], bool)}


def summarize(pairs: dict[str, np.ndarray], frames: int) -> RevisitStats:
    """The RevisitStats of revisit_pairs() output (NaN statistics when there is no revisit)."""
    k = len(pairs["i"])

    def q(a: np.ndarray, p: float, scale: float = 1.0) -> float:
        return float(np.percentile(a, p) * scale) if k else float("nan")

    deg = 180.0 / np.pi
    return RevisitStats(
        frames=int(frames), revisits=k,
        planar_median_m=q(pairs["planar"], 50), planar_p90_m=q(pairs["planar"], 90),
        lateral_median_m=q(pairs["lateral"], 50), lateral_p90_m=q(pairs["lateral"], 90),
        heading_median_deg=q(pairs["heading"], 50, deg), heading_p90_deg=q(pairs["heading"], 90, deg),
        opposite_share=float(pairs["opposite"].mean()) if k else float("nan"),
    )


def revisit_stats(xy: np.ndarray, yaw: np.ndarray, radius_m: float = RADIUS_M,
                  exclude: int = EXCLUDE_FRAMES) -> RevisitStats:
    """Revisit statistics of a ground-plane trajectory (see the module doc)."""
    return summarize(revisit_pairs(xy, yaw, radius_m, exclude), len(xy))


def pooled(pairs: list[dict[str, np.ndarray]], frames: int) -> RevisitStats:
    """Statistics over the revisits of several trajectories together."""
    keys = ("i", "j", "planar", "lateral", "heading", "opposite")
    return summarize({k: np.concatenate([p[k] for p in pairs]) for k in keys}, frames)


STAT_COLUMNS = ("frames", "revisits", "lateral_median_m", "lateral_p90_m", "planar_median_m", "planar_p90_m",
                "heading_median_deg", "heading_p90_deg", "opposite_share")


def markdown_table(rows: list[tuple[str, RevisitStats]]) -> str:
    """A markdown table of named RevisitStats."""
    head = "| trajectory | frames | revisits | lateral median / p90 (m) | planar median / p90 (m) | heading median / p90 (deg) | opposite |"
    out = [head, "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for name, s in rows:
        out.append(f"| {name} | {s.frames} | {s.revisits} | {s.lateral_median_m:.2f} / {s.lateral_p90_m:.2f} | "
                   f"{s.planar_median_m:.2f} / {s.planar_p90_m:.2f} | {s.heading_median_deg:.1f} / "
                   f"{s.heading_p90_deg:.1f} | {s.opposite_share:.0%} |")
    return "\n".join(out)
