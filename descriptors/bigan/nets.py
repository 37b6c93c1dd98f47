"""BiGAN networks: encoder En, decoder (generator) De and joint discriminator D(x, z), in 2D and 3D.

2D works on top views (n, 1, 64, 64), 3D on voxel grids (n, 1, 32, 32, 16); both map to a
512-d latent. The layout follows the authors' earlier top-view BiGAN code (stride-2 convolutions,
batch norm, leaky ReLU 0.2, dense to the latent; a mirrored decoder ending in tanh; a joint
discriminator whose image and latent branches are concatenated before dense layers) at reduced
widths so that training fits a 2-core CPU (see ARCH); `width` multiplies every channel count
(width 4 in 2D is the authors' 64-128-256-512). The authors' ALI objective also uses marginal
discriminators D_X(x) and D_Z(z) (`MarginalX`, `MarginalZ`). Inputs are scaled to [-1, 1].

This module imports torch at the top: import it lazily (inside functions) from anything the CLI
or the core imports.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

#: The one definition of the architectures (widths chosen for a 2-core CPU; see the README
#: of weights/ and issue 6). Changing a value here changes the shape of the weights.
ARCH: dict[str, dict[str, Any]] = {
    "2d": {
        "input_shape": (64, 64),
        "latent": 512,
        "channels": (16, 32, 64, 128),
        "kernel": 4,
        "disc_channels": (16, 32, 64, 128),
        "disc_latent": 256,
        "disc_hidden": 512,
        "dropout": 0.2,
    },
    "3d": {
        "input_shape": (32, 32, 16),
        "latent": 512,
        "channels": (8, 16, 32, 64),
        "kernel": 4,
        "disc_channels": (8, 16, 32, 64),
        "disc_latent": 256,
        "disc_hidden": 512,
        "dropout": 0.2,
    },
}


def scaled(channels: tuple[int, ...], width: float) -> tuple[int, ...]:
    """Channel counts multiplied by `width` (at least 1 each)."""
    return tuple(max(1, int(round(c * width))) for c in channels)


def _conv(dim: int):
    return nn.Conv2d if dim == 2 else nn.Conv3d


def _deconv(dim: int):
    return nn.ConvTranspose2d if dim == 2 else nn.ConvTranspose3d


def _bn(dim: int):
    return nn.BatchNorm2d if dim == 2 else nn.BatchNorm3d


def _strides(kind: str, n_layers: int) -> list[tuple[int, ...]]:
    """Per-layer strides: all 2 in 2D; in 3D the last layer keeps the (short) z axis."""
    if kind == "2d":
        return [(2, 2)] * n_layers
    return [(2, 2, 2)] * (n_layers - 1) + [(2, 2, 1)]


def _layer_geometry(kind: str) -> tuple[list[tuple], list[tuple], list[tuple], tuple[int, ...]]:
    """Kernels, paddings, transposed-conv output paddings and the final spatial shape of the
    stride-2 conv stack."""
    a = ARCH[kind]
    n = len(a["channels"])
    strides = _strides(kind, n)
    shape = list(a["input_shape"])
    kernels, pads, out_pads = [], [], []
    for s in strides:
        k = tuple(a["kernel"] if si == 2 else 3 for si in s)
        p = tuple((ki - si + 1) // 2 for ki, si in zip(k, s))
        new = [(d + 2 * pi - ki) // si + 1 for d, pi, ki, si in zip(shape, p, k, s)]
        out_pads.append(tuple(d - ((o - 1) * si - 2 * pi + ki) for d, o, pi, ki, si in zip(shape, new, p, k, s)))
        kernels.append(k)
        pads.append(p)
        shape = new
    return kernels, pads, out_pads, tuple(shape)


def _conv_stack(kind: str, channels: tuple[int, ...], batch_norm: bool, dropout: float) -> nn.Sequential:
    dim = 2 if kind == "2d" else 3
    kernels, pads, _, _ = _layer_geometry(kind)
    strides = _strides(kind, len(channels))
    layers: list[nn.Module] = []
    c_in = 1
    for i, c in enumerate(channels):
        layers.append(_conv(dim)(c_in, c, kernels[i], strides[i], pads[i], bias=not (batch_norm and i > 0)))
        if batch_norm and i > 0:
            layers.append(_bn(dim)(c))
        layers.append(nn.LeakyReLU(0.2, inplace=True))
        if dropout > 0:
            layers.append(nn.Dropout(dropout))
        c_in = c
    layers.append(nn.Flatten())
    return nn.Sequential(*layers)


def _flat_size(kind: str, channels: tuple[int, ...]) -> int:
    _, _, _, shape = _layer_geometry(kind)
    size = channels[-1]
    for d in shape:
        size *= d
    return size


class Encoder(nn.Module):
    """En: map (n, 1, *input_shape) in [-1, 1] -> latent (n, 512)."""

    def __init__(self, kind: str, width: float = 1.0) -> None:
        super().__init__()
        a = ARCH[kind]
        self.kind = kind
        chans = scaled(a["channels"], width)
        self.features = _conv_stack(kind, chans, batch_norm=True, dropout=0.0)
        self.fc = nn.Linear(_flat_size(kind, chans), a["latent"])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Latent codes of a batch of maps."""
        return self.fc(self.features(x))


class Decoder(nn.Module):
    """De (the generator): latent (n, 512) -> map (n, 1, *input_shape) in [-1, 1] (tanh)."""

    def __init__(self, kind: str, width: float = 1.0) -> None:
        super().__init__()
        a = ARCH[kind]
        dim = 2 if kind == "2d" else 3
        chans = scaled(a["channels"], width)
        kernels, pads, out_pads, shape = _layer_geometry(kind)
        strides = _strides(kind, len(chans))
        self.start_shape = (chans[-1], *shape)
        self.fc = nn.Linear(a["latent"], _flat_size(kind, chans))
        self.bn0 = nn.BatchNorm1d(_flat_size(kind, chans))
        layers: list[nn.Module] = []
        outs = list(reversed(chans[:-1])) + [1]
        c_in = chans[-1]
        for i, c_out in enumerate(outs):
            j = len(chans) - 1 - i  # mirrored conv layer
            layers.append(
                _deconv(dim)(c_in, c_out, kernels[j], strides[j], pads[j], out_pads[j], bias=(c_out == 1))
            )
            if c_out != 1:
                layers.append(_bn(dim)(c_out))
                layers.append(nn.ReLU(inplace=True))
            c_in = c_out
        layers.append(nn.Tanh())
        self.deconv = nn.Sequential(*layers)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """Maps generated from latent codes."""
        h = torch.relu(self.bn0(self.fc(z)))
        return self.deconv(h.view(-1, *self.start_shape))


class Discriminator(nn.Module):
    """D(x, z): probability logit that the pair comes from (x, En(x)) rather than (De(z), z).

    Image branch (stride-2 convs, leaky ReLU, dropout) and latent branch (dense) are
    concatenated, then dense layers. No batch norm, so D of one sample does not depend on the
    rest of the batch (Algorithm 1 records D per sample).
    """

    def __init__(self, kind: str, width: float = 1.0) -> None:
        super().__init__()
        a = ARCH[kind]
        p = a["dropout"]
        chans = scaled(a["disc_channels"], width)
        self.x_branch = _conv_stack(kind, chans, batch_norm=False, dropout=p)
        self.z_branch = nn.Sequential(
            nn.Linear(a["latent"], a["disc_latent"]), nn.LeakyReLU(0.2, inplace=True), nn.Dropout(p)
        )
        self.joint = nn.Sequential(
            nn.Linear(_flat_size(kind, chans) + a["disc_latent"], a["disc_hidden"]),
            nn.LeakyReLU(0.2, inplace=True),
            nn.Dropout(p),
            nn.Linear(a["disc_hidden"], 1),
        )

    def forward(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Logits (n,) of D(x, z)."""
        h = torch.cat([self.x_branch(x), self.z_branch(z)], dim=1)
        return self.joint(h).squeeze(1)


class MarginalX(nn.Module):
    """D_X(x): score that a map is real, from the image alone (the authors' side discriminator)."""

    def __init__(self, kind: str, width: float = 1.0) -> None:
        super().__init__()
        a = ARCH[kind]
        chans = scaled(a["disc_channels"], width)
        self.x_branch = _conv_stack(kind, chans, batch_norm=False, dropout=a["dropout"])
        self.out = nn.Linear(_flat_size(kind, chans), 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Scores (n,)."""
        return self.out(self.x_branch(x)).squeeze(1)


class MarginalZ(nn.Module):
    """D_Z(z): score that a code was drawn from the prior N(0, I) rather than produced by En."""

    def __init__(self, kind: str) -> None:
        super().__init__()
        a = ARCH[kind]
        p = a["dropout"]
        self.net = nn.Sequential(
            nn.Linear(a["latent"], a["disc_hidden"]), nn.LeakyReLU(0.2, inplace=True), nn.Dropout(p),
            nn.Linear(a["disc_hidden"], a["disc_hidden"]), nn.LeakyReLU(0.2, inplace=True), nn.Dropout(p),
            nn.Linear(a["disc_hidden"], 1),
        )

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """Scores (n,)."""
        return self.net(z).squeeze(1)


def init_weights(module: nn.Module) -> None:
    """DCGAN initialisation: conv/dense N(0, 0.02), batch-norm scale N(1, 0.02), biases 0."""
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.Conv3d, nn.ConvTranspose2d, nn.ConvTranspose3d, nn.Linear)):
            nn.init.normal_(m.weight, 0.0, 0.02)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, (nn.BatchNorm1d, nn.BatchNorm2d, nn.BatchNorm3d)):
            nn.init.normal_(m.weight, 1.0, 0.02)
            nn.init.zeros_(m.bias)


class BiGAN(nn.Module):
    """The networks of one BiGAN (kind '2d' or '3d'): En, De, joint D and, with `marginals`,
    the side discriminators D_X and D_Z of the authors' ALI objective."""

    def __init__(self, kind: str, width: float = 1.0, marginals: bool = False) -> None:
        super().__init__()
        if kind not in ARCH:
            raise ValueError(f"unknown BiGAN kind {kind!r}")
        self.kind = kind
        self.width = float(width)
        self.latent = ARCH[kind]["latent"]
        self.encoder = Encoder(kind, width)
        self.decoder = Decoder(kind, width)
        self.disc = Discriminator(kind, width)
        self.disc_x = MarginalX(kind, width) if marginals else None
        self.disc_z = MarginalZ(kind) if marginals else None
        init_weights(self)

    def discriminators(self) -> list[nn.Module]:
        """Every discriminator of this BiGAN (joint first)."""
        return [d for d in (self.disc, self.disc_x, self.disc_z) if d is not None]


def build_models(kinds: tuple[str, ...], seed: int, width: float = 1.0, marginals: bool = False) -> dict[str, BiGAN]:
    """The BiGANs of one training run at their seeded initialisation, built in `kinds` order.

    Training and the untrained control (`weights=untrained`) both build through here, so the
    control's encoders are exactly the networks a training run starts from.
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return {k: BiGAN(k, width, marginals) for k in kinds}


def n_params(module: nn.Module) -> int:
    """Number of parameters of a network."""
    return sum(p.numel() for p in module.parameters())


def to_input(kind: str, maps) -> torch.Tensor:
    """Network input (n, 1, ...) float32 in [-1, 1] from uint8 top views or bool voxels (numpy)."""
    import numpy as np

    a = np.asarray(maps)
    t = torch.from_numpy(np.ascontiguousarray(a))
    if kind == "2d":
        x = t.to(torch.float32).mul_(2.0 / 255.0).sub_(1.0)
    else:
        x = t.to(torch.float32).mul_(2.0).sub_(1.0)
    return x.unsqueeze(1)
