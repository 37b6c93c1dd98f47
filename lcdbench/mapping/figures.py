"""Sample-map figures (as the paper's Fig. 1): top views beside 3-D voxel renderings."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..frames import HeadSequence, Sequence, pose_xy_yaw
from ..maps import MapBatch, MapSpec
from .build import cached_maps, extract_maps

log = logging.getLogger(__name__)


def maps_at_frames(sequence: Sequence, frames: list[int], spec: MapSpec = MapSpec(),
                   mapper_conf: dict | None = None) -> MapBatch:
    """Top views and voxels at the true poses of `frames`: from the full sequence's cache entry
    when there is one, else from a pass over frames 0..max(frames) (cached too)."""
    n = len(sequence)
    bad = [f for f in frames if not 0 <= f < n]
    if bad or not frames:
        raise ConfigError(f"frames {bad or frames} out of range for sequence {sequence.id} ({n} frames)")
    inputs = ("top_view", "voxels")
    full = cached_maps(sequence, {"ref": pose_xy_yaw(sequence.poses)}, spec, inputs, mapper_conf)
    if full is not None:
        return full["ref"].select(np.array(frames))
    prefix = HeadSequence(sequence, max(frames) + 1)
    maps = extract_maps(prefix, {"ref": pose_xy_yaw(prefix.poses)}, spec, inputs, mapper_conf)["ref"]
    return maps.select(np.array(frames))


def draw_maps(maps: MapBatch, frames: list[int], spec: MapSpec, title: str, output: str | Path) -> None:
    """One row per frame: the top view (forward up) and the voxel grid in 3-D, coloured by height."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = len(frames)
    fig = plt.figure(figsize=(10, 3.8 * k))
    grid = fig.add_gridspec(k, 2, width_ratios=(1, 1.6))
    e = spec.extent_xy_m
    z0, z1 = spec.z_range_m
    X, Y, Z = spec.voxel_shape
    for r, f in enumerate(frames):
        ax = fig.add_subplot(grid[r, 0])
        ax.imshow(maps.top_view[r], cmap="gray", vmin=0, vmax=255, extent=(e, -e, -e, e))
        ax.plot([0], [0], marker="^", color="tab:red", markersize=6)
        ax.set_xlabel("y (m, left is +)")
        ax.set_ylabel("x (m, forward)")
        ax.set_title(f"frame {f}: top view {spec.top_view_shape[0]}x{spec.top_view_shape[1]}", fontsize=9)

        ax3 = fig.add_subplot(grid[r, 1], projection="3d")
        vox = maps.voxels[r]
        # one square marker per occupied voxel at its centre (ax.voxels takes ~4 s a grid)
        i, j, h = np.nonzero(vox)
        ax3.scatter((i + 0.5) / X * 2 * e - e, (j + 0.5) / Y * 2 * e - e, z0 + (h + 0.5) / Z * (z1 - z0),
                    c=h, cmap="viridis", vmin=0, vmax=Z - 1, marker="s", s=9, depthshade=True, linewidths=0)
        ax3.set_xlim(-e, e)
        ax3.set_ylim(-e, e)
        ax3.set_zlim(z0, z1)
        ax3.set_box_aspect((1, 1, 2.5 * (z1 - z0) / (2 * e)))  # heights exaggerated 2.5x
        ax3.tick_params(labelsize=6)
        ax3.set_zticks([z0, 0, z1])
        ax3.set_xlabel("x (m, forward)", fontsize=7)
        ax3.set_ylabel("y (m, left)", fontsize=7)
        ax3.set_zlabel("z (m)", fontsize=7)
        ax3.view_init(elev=40, azim=-135)
        ax3.set_title(f"frame {f}: voxels {X}x{Y}x{Z} ({int(vox.sum())} occupied)", fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(output, dpi=110)
    plt.close(fig)
    log.info("wrote %s", output)
