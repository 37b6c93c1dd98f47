"""SAD: SeqSLAM's own image difference on downsampled, patch-normalised top-view maps.

Following OpenSeqSLAM's preprocessing (doPreprocessing / patchNormalize) on the 2D top view:

1. Downsample the (H, W) top view to `size` by averaging equal blocks (64 x 64 -> 32 x 32 by
   default, the resolution of OpenSeqSLAM's 32 x 64 images); H and W must be multiples of
   `size`.
2. Patch normalisation: every `patch_side` x `patch_side` patch minus its mean, divided by its
   sample standard deviation (ddof 1, Matlab's `std`). A flat patch (std 0, e.g. empty ground)
   becomes all 0 instead of a division by zero. OpenSeqSLAM then rounds to uint8 (127 + round);
   here the values stay float32, which keeps more of the signal.
3. The feature is the normalised image flattened, float32 (size[0] * size[1] values).

Distance: sum of absolute differences divided by the number of pixels (OpenSeqSLAM's
doDifferenceMatrix), summed in float64 on all cores (`cityblock.py`, numba), the same float32
values as scipy's cityblock cdist.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lcdbench.descriptor import Descriptor
from lcdbench.errors import ConfigError
from lcdbench.maps import MapBatch


class SAD(Descriptor):
    """Sum of absolute differences of downsampled, patch-normalised top views (SeqSLAM)."""

    name = "sad"
    inputs = ("top_view",)
    default_conf: dict[str, Any] = {"size": [32, 32], "patch_side": 8}
    param_docs = {
        "size": "[rows, cols] the top view is block-averaged down to (pixels; the top view's shape must be a multiple)",
        "patch_side": "side of the square patches normalised to mean 0, std 1 (downsampled pixels; divides size)",
    }

    def _init(self, conf: dict[str, Any]) -> None:
        size, side = conf["size"], conf["patch_side"]
        ok_int = lambda v: isinstance(v, int) and not isinstance(v, bool) and v > 0  # noqa: E731
        if not isinstance(size, (list, tuple)) or len(size) != 2 or not all(ok_int(v) for v in size):
            raise ConfigError(f"descriptor 'sad': size must be two integers > 0, got {size!r}")
        if not ok_int(side):
            raise ConfigError(f"descriptor 'sad': patch_side must be an integer > 0, got {side!r}")
        h, w = int(size[0]), int(size[1])
        if h % side or w % side:
            raise ConfigError(f"descriptor 'sad': size {h}x{w} is not a multiple of patch_side {side}")
        if side * side < 2:
            raise ConfigError("descriptor 'sad': patch_side must be >= 2 (a std needs two pixels)")
        self.size = (h, w)
        self.side = int(side)
        self._check_shape(tuple(self.map_spec.top_view_shape))

    def _check_shape(self, shape: tuple[int, ...]) -> None:
        H, W = shape
        h, w = self.size
        if H % h or W % w:
            raise ConfigError(f"descriptor 'sad': top view {H}x{W} cannot be block-downsampled to {h}x{w}")

    def preprocess(self, top_view: np.ndarray) -> np.ndarray:
        """Downsampled, patch-normalised images (n, h, w) float32 of top views (n, H, W)."""
        n, H, W = top_view.shape
        self._check_shape((H, W))
        h, w = self.size
        s = self.side
        img = top_view.astype(np.float64).reshape(n, h, H // h, w, W // w).mean(axis=(2, 4))
        p = img.reshape(n, h // s, s, w // s, s)
        mean = p.mean(axis=(2, 4), keepdims=True)
        std = p.std(axis=(2, 4), ddof=1, keepdims=True)
        # Inputs are uint8 block means (multiples of 1 / block size): any non-flat patch has a
        # std far above this; a flat one has std 0 up to rounding.
        flat = std <= 1e-6 * np.maximum(1.0, np.abs(p).max(axis=(2, 4), keepdims=True))
        z = np.where(flat, 0.0, (p - mean) / np.where(flat, 1.0, std))
        return z.reshape(n, h, w).astype(np.float32)

    def _describe(self, maps: MapBatch) -> np.ndarray:
        tv = np.asarray(maps.top_view)
        if tv.ndim != 3:
            raise ConfigError(f"descriptor 'sad': top_view must be (n, H, W), got shape {tv.shape}")
        return self.preprocess(tv).reshape(tv.shape[0], -1)

    def _distance(self, query: np.ndarray, ref: np.ndarray) -> np.ndarray:
        from .cityblock import cityblock

        return cityblock(query, ref, divisor=max(1, query.shape[1]))
