"""The OverlapTransformer network (Ma et al., RA-L 2022), written from the paper and the facts of
the authors' code (haomo-ai/OverlapTransformer, modules/overlap_transformer.py, netvlad.py).

Input: a range image (batch, 1, rows, cols), ranges in metres. Layers, at the authors' sizes:

- stem: 11 convolutions without bias, each followed by a ReLU, kernels spanning rows only
  (k x 1), so every column is processed alone: (5, 1) stride 1 to 16 channels, three (3, 1)
  stride 2 to 32, 64, 64, (2, 1) stride 2 to 128, then (1, 1) stride 2 convolutions at 128
  until one row is left (six at 64 rows, as the authors'); the authors build batch norms but
  never call them, so there are none here;
- a 1 x 1 convolution to d_model = 256 channels and ReLU: one token per column;
- a transformer encoder (1 layer, 4 heads, feed-forward 1024, ReLU, no dropout) over the cols
  tokens, with no positional encoding; its output is concatenated with its input (512), a
  1 x 1 convolution to 1024 channels, ReLU, L2 normalisation per column;
- NetVLAD (64 clusters, no batch norm: soft assignment with biases, intra- then L2
  normalisation), a linear projection of the 64 x 1024 VLAD to 256 and context gating
  (x * sigmoid(W x + b)); the 256-d output is L2 normalised.

Yaw invariance by construction: the stem and the 1 x 1 convolutions act on each column alone,
self-attention without positional encoding commutes with a permutation of the tokens and NetVLAD
sums over them, so a circular shift of the columns (a turn of the scan by a multiple of
360 / cols degrees) leaves the descriptor unchanged up to float rounding.

`Arch` holds every size; its defaults are the authors'. Narrower settings (fewer channels,
clusters) are for CPU budgets and are recorded in the weights file. The authors' module also
holds parameters its forward pass never uses (the batch norms, a Linear(128 * 900, 256) and
three Linear(256, 256) with their batch norms: 29.7 M in all); `AUTHORS_UNUSED_PARAMS` counts them.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from lcdbench.errors import ConfigError

#: The authors' stem: (out channels, kernel rows, stride) of the first five convolutions; then
#: (1, 1) stride 2 convolutions at the last width, at least MIN_POINTWISE of them.
STEM = ((16, 5, 1), (32, 3, 2), (64, 3, 2), (64, 3, 2), (128, 2, 2))
MIN_POINTWISE = 6
#: Ranges enter the network in units of this many metres (order 1, as LayerNorm's input).
INPUT_SCALE_M = 10.0
#: Parameters of the authors' featureExtracter that its forward pass never uses (bn1-bn11,
#: bnLast1-2, linear, linear1-3, bnl1-3, NetVLAD's bn2), at 900 columns.
AUTHORS_UNUSED_PARAMS = (
    2 * (16 + 32 + 64 + 64 + 128 * 7) + 2 * (256 + 1024)  # conv batch norms
    + 128 * 900 * 256 + 256  # linear
    + 3 * (256 * 256 + 256) + 3 * 2 * 256  # linear1-3, bnl1-3
    + 2 * 256  # NetVLAD bn2
)


@dataclass(frozen=True)
class Arch:
    """Every size of the network; the defaults are the authors' (KITTI, 64 x 900)."""

    rows: int = 64
    cols: int = 900
    stem_width: float = 1.0  # multiplier of the stem's channels (16 ... 128)
    d_model: int = 256
    heads: int = 4
    ff: int = 1024
    layers: int = 1
    vlad_features: int = 1024
    clusters: int = 64
    out_dim: int = 256

    def __post_init__(self) -> None:
        ints = [f.name for f in fields(self) if f.name != "stem_width"]
        for k in ints:
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"overlaptransformer arch: {k} must be a positive integer, got {v!r}")
        if not self.stem_width > 0:
            raise ConfigError(f"overlaptransformer arch: stem_width must be > 0, got {self.stem_width!r}")
        if self.d_model % self.heads:
            raise ConfigError(f"overlaptransformer arch: d_model {self.d_model} is not divisible by heads {self.heads}")
        h = self.rows
        for _, k, s in STEM:
            if h < k:
                raise ConfigError(f"overlaptransformer arch: {self.rows} rows are too few for the stem (need >= 32)")
            h = (h - k) // s + 1

    def as_dict(self) -> dict[str, Any]:
        """Plain data (weights file, metadata)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Arch":
        """The Arch of a dict (unknown keys are a ConfigError)."""
        known = {f.name for f in fields(cls)}
        bad = sorted(set(d) - known)
        if bad:
            raise ConfigError(f"overlaptransformer arch: unknown keys {bad}; known: {sorted(known)}")
        return cls(**d)

    def stem_layers(self) -> list[tuple[int, int, int]]:
        """(out channels, kernel rows, stride) of every stem convolution."""
        ch = lambda c: max(1, int(round(c * self.stem_width)))  # noqa: E731
        out = [(ch(c), k, s) for c, k, s in STEM]
        h = self.rows
        for _, k, s in STEM:
            h = (h - k) // s + 1
        n = 0
        while h > 1 or n < MIN_POINTWISE:
            out.append((out[-1][0], 1, 2))
            h = (h - 1) // 2 + 1
            n += 1
        return out


class NetVLAD(nn.Module):
    """NetVLAD with context gating (the authors' NetVLADLoupe, gating on, batch norm off)."""

    def __init__(self, features: int, clusters: int, out_dim: int) -> None:
        super().__init__()
        s = 1.0 / math.sqrt(features)
        self.cluster_weights = nn.Parameter(torch.randn(features, clusters) * s)
        self.cluster_biases = nn.Parameter(torch.randn(clusters) * s)
        self.centroids = nn.Parameter(torch.randn(1, features, clusters) * s)
        self.hidden = nn.Parameter(torch.randn(clusters * features, out_dim) * s)
        self.gating_weights = nn.Parameter(torch.randn(out_dim, out_dim) / math.sqrt(out_dim))
        self.gating_biases = nn.Parameter(torch.randn(out_dim) / math.sqrt(out_dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (batch, tokens, features) -> (batch, out_dim), not normalised."""
        a = torch.softmax(x @ self.cluster_weights + self.cluster_biases, dim=-1)  # (b, t, k)
        vlad = (a.transpose(1, 2) @ x).transpose(1, 2) - a.sum(1, keepdim=True) * self.centroids  # (b, f, k)
        vlad = F.normalize(vlad, dim=1)
        vlad = F.normalize(vlad.reshape(x.shape[0], -1), dim=1)
        v = vlad @ self.hidden
        return v * torch.sigmoid(v @ self.gating_weights + self.gating_biases)


class OverlapTransformer(nn.Module):
    """Range image (batch, 1, rows, cols) -> L2-normalised global descriptor (batch, out_dim)."""

    def __init__(self, arch: Arch = Arch()) -> None:
        super().__init__()
        self.arch = arch
        convs, c_in = [], 1
        for c_out, k, s in arch.stem_layers():
            convs.append(nn.Conv2d(c_in, c_out, kernel_size=(k, 1), stride=(s, 1), bias=False))
            c_in = c_out
        self.stem = nn.ModuleList(convs)
        self.to_tokens = nn.Conv1d(c_in, arch.d_model, 1, bias=False)
        layer = nn.TransformerEncoderLayer(arch.d_model, arch.heads, arch.ff, dropout=0.0, activation="relu",
                                           batch_first=True)
        self.transformer = nn.TransformerEncoder(layer, arch.layers, enable_nested_tensor=False)
        self.to_vlad = nn.Conv1d(2 * arch.d_model, arch.vlad_features, 1, bias=False)
        self.vlad = NetVLAD(arch.vlad_features, arch.clusters, arch.out_dim)
        for m in [*self.stem, self.to_tokens, self.to_vlad]:
            nn.init.kaiming_normal_(m.weight, nonlinearity="relu")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """See the module docstring."""
        x = x * (1.0 / INPUT_SCALE_M)
        for conv in self.stem:
            x = F.relu(conv(x))
        t = F.relu(self.to_tokens(x.squeeze(2)))  # (b, d_model, cols)
        y = self.transformer(t.transpose(1, 2)).transpose(1, 2)
        f = F.normalize(F.relu(self.to_vlad(torch.cat([t, y], dim=1))), dim=1)  # (b, vlad_features, cols)
        return F.normalize(self.vlad(f.transpose(1, 2)), dim=1)


def build_network(arch: Arch, seed: int) -> OverlapTransformer:
    """The network at its seeded initialisation (the same for a seed on every machine's CPU)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        return OverlapTransformer(arch)


def n_params(net: nn.Module) -> int:
    """Number of parameters."""
    return sum(p.numel() for p in net.parameters())


def to_input(images: Any) -> torch.Tensor:
    """(n, rows, cols) range images (numpy or tensor) -> float32 tensor (n, 1, rows, cols)."""
    t = images if isinstance(images, torch.Tensor) else torch.from_numpy(images)
    return t.float().unsqueeze(1)
