"""The paper's own numbers (Yin et al. 2018, Tables I, III): KITTI on a Titan X, for comparison only."""

from __future__ import annotations

from .protocol import PAPER_PROTOCOLS

#: Where these numbers come from, printed beside them in every report.
SOURCE = "Yin et al. 2018: KITTI 00, 09, 10 on a Titan X"

#: Table I: recall at 100% precision (fraction), descriptor -> protocol -> value.
RECALL_AT_100P = {
    "sad": dict(zip(PAPER_PROTOCOLS, (0.283, 0.445, 0.124, 0.013, 0.008, 0.009))),
    "2d": dict(zip(PAPER_PROTOCOLS, (0.519, 0.198, 0.357, 0.265, 0.038, 0.091))),
    "3d": dict(zip(PAPER_PROTOCOLS, (0.216, 0.155, 0.038, 0.052, 0.053, 0.081))),
    "mix": dict(zip(PAPER_PROTOCOLS, (0.522, 0.436, 0.438, 0.497, 0.182, 0.205))),
}

#: Table III: feature inference time per frame (ms), descriptor -> protocol -> value.
INFERENCE_MS = {
    "sad": dict(zip(PAPER_PROTOCOLS, (3.2, 3.3, 3.3, 3.3, 3.2, 3.3))),
    "2d": dict(zip(PAPER_PROTOCOLS, (18.4, 16.9, 17.6, 17.7, 17.7, 15.6))),
    "3d": dict(zip(PAPER_PROTOCOLS, (96.2, 105.7, 96.4, 94.8, 95.0, 92.5))),
    "mix": dict(zip(PAPER_PROTOCOLS, (110.6, 117.3, 110.9, 109.6, 110.4, 104.3))),
}
