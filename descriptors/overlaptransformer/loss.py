"""The lazy triplet loss of OverlapTransformer (the paper's eq. 3; the authors' `triplet_loss`
with use_min=False, lazy=False):

    L(q, P, N) = sum over n in N of max(0, margin + max over p in P of d(q, p) - d(q, n))

with d the squared Euclidean distance of the (L2-normalised) descriptors and margin 0.5. "Lazy":
only the hardest (farthest) positive enters; each negative closer than it plus the margin adds
its violation. A batch of several queries averages their losses.
"""

from __future__ import annotations

import torch

#: The authors' margin (MARGIN_1).
MARGIN = 0.5


def lazy_triplet_loss(q: torch.Tensor, pos: torch.Tensor, neg: torch.Tensor, margin: float = MARGIN) -> torch.Tensor:
    """Loss of one query: q (dim,), pos (n_pos >= 1, dim), neg (n_neg >= 1, dim); a scalar."""
    d_pos = ((pos - q) ** 2).sum(1).max()
    d_neg = ((neg - q) ** 2).sum(1)
    return (margin + d_pos - d_neg).clamp(min=0.0).sum()
