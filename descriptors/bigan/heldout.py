"""Held-out quality of a trained BiGAN: how well De(En(x)) reproduces maps it never saw.

Computed on maps of a test sequence in frame order (sim 09 at its true poses by default) and
written into each weights `.json` under `heldout`:

- `recon_mae`: mean |De(En(x)) - x| on the [-1, 1] input scale;
- `mean_image_mae`: the same error for predicting the mean training map for every x (what a
  collapsed decoder achieves at best);
- `self_retrieval`: fraction of maps x whose reconstruction has x itself, or a frame within
  FRAME_TOLERANCE of it, as its L1-nearest original among the held-out maps (a collapsed
  decoder scores about (2 * FRAME_TOLERANCE + 1) / n);
- `voxel_f1` (3D): De(En(x)) thresholded at 0 against the occupied voxels of x, pooled F1.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: A reconstruction retrieves "itself" when its nearest original is within this many frames.
FRAME_TOLERANCE = 2


def reconstruct(kind: str, encoder, decoder, maps: np.ndarray, batch: int = 128) -> np.ndarray:
    """De(En(x)) for every map, float32 (n, *map shape), [-1, 1] scale (networks in eval mode)."""
    import torch

    from .nets import to_input

    encoder.eval()
    decoder.eval()
    out = []
    with torch.inference_mode():
        for s in range(0, len(maps), batch):
            out.append(decoder(encoder(to_input(kind, maps[s : s + batch]))).squeeze(1).float().numpy())
    return np.concatenate(out) if out else np.zeros((0, *maps.shape[1:]), np.float32)


def as_input_scale(kind: str, maps: np.ndarray) -> np.ndarray:
    """Maps on the networks' [-1, 1] scale, float32 (numpy twin of nets.to_input)."""
    a = np.asarray(maps)
    if kind == "2d":
        return a.astype(np.float32) * np.float32(2.0 / 255.0) - np.float32(1.0)
    return a.astype(np.float32) * np.float32(2.0) - np.float32(1.0)


def quality_metrics(kind: str, x: np.ndarray, recon: np.ndarray, mean_image: np.ndarray) -> dict[str, Any]:
    """The held-out figures of the module docstring from originals x and reconstructions, both on
    the [-1, 1] scale, in frame order; `mean_image` is the mean training map on that scale."""
    import torch

    n = x.shape[0]
    if n < 2 or recon.shape != x.shape:
        raise ValueError(f"need >= 2 held-out maps and reconstructions of the same shape, got {x.shape}, {recon.shape}")
    xf = torch.from_numpy(np.ascontiguousarray(x.reshape(n, -1), dtype=np.float32))
    rf = torch.from_numpy(np.ascontiguousarray(recon.reshape(n, -1), dtype=np.float32))
    nearest = np.empty(n, np.int64)
    for s in range(0, n, 256):
        nearest[s : s + 256] = torch.cdist(rf[s : s + 256], xf, p=1.0).argmin(1).numpy()
    out: dict[str, Any] = {
        "n_maps": int(n),
        "recon_mae": float(np.abs(recon - x).mean()),
        "mean_image_mae": float(np.abs(mean_image[None] - x).mean()),
        "self_retrieval": float(np.mean(np.abs(nearest - np.arange(n)) <= FRAME_TOLERANCE)),
        "distinct_nearest": int(np.unique(nearest).size),
        "frame_tolerance": FRAME_TOLERANCE,
    }
    out["recon_to_mean_ratio"] = out["recon_mae"] / out["mean_image_mae"] if out["mean_image_mae"] > 0 else float("nan")
    if kind == "3d":
        pred, true = recon > 0, x > 0
        tp = int(np.sum(pred & true))
        fp = int(np.sum(pred & ~true))
        fn = int(np.sum(~pred & true))
        out["voxel_f1"] = 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else float("nan")
    return out


def heldout_quality(kind: str, encoder, decoder, maps: np.ndarray, train_maps: np.ndarray) -> dict[str, Any]:
    """Held-out figures of one BiGAN on `maps` (raw top views or voxels), against the mean of
    `train_maps`."""
    x = as_input_scale(kind, maps)
    mean_image = as_input_scale(kind, train_maps).mean(0)
    return quality_metrics(kind, x, reconstruct(kind, encoder, decoder, maps), mean_image)
