"""Descriptor plugins `2d`, `3d`, `mix`, `mix-async`: BiGAN encoder latent codes as features.

- `2d`: En2D(top view), 512 float32, weights `weights/2d.pt` (2D BiGAN trained alone).
- `3d`: En3D(voxels), 512 float32, weights `weights/3d.pt` (3D BiGAN trained alone).
- `mix`: [En2D(top view), En3D(voxels)], 1024 float32 (4 KB per frame), weights `weights/mix.pt`
  (the pair trained synchronously, Algorithm 1).
- `mix-async`: the same concatenation of the separately trained `2d` and `3d` encoders (no
  training of its own), the ablation that shows what synchronisation changes.

`--set weights=untrained` (any of the four) is the control every learned row is read against:
the same encoders at the seeded random initialisation a training run starts from
(`untrained_seed`, default 0; built by nets.build_models exactly as `lcdbench train` builds them
with its default objective), no file read.

Distance: squared Euclidean (the base class). Weights load lazily on first use with
torch.load(weights_only=True), are checked against the networks (WeightsError naming the file
otherwise), and their file hashes are the descriptor's identity, so caches and results key on them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from lcdbench.descriptor import Descriptor
from lcdbench.errors import ConfigError
from lcdbench.maps import MapBatch

from .weights import bundled_path, file_hash

#: Map input of each encoder kind.
_INPUT = {"2d": "top_view", "3d": "voxels"}
#: The value of `weights` that selects the untrained control.
UNTRAINED = "untrained"


class _BiGANDescriptor(Descriptor):
    """Shared machinery: per encoder kind, a conf key naming the weights file and a default file."""

    #: kind -> (conf key of the weights path, bundled model name); order = feature order.
    sources: ClassVar[dict[str, tuple[str, str]]] = {}
    #: kind -> the BiGANs the training run of that encoder builds, in order (for the control).
    trained_with: ClassVar[dict[str, tuple[str, ...]]] = {"2d": ("2d",), "3d": ("3d",)}
    default_conf: ClassVar[dict[str, Any]] = {
        "weights": None, "untrained_seed": 0, "batch_size": 256, "threads": 0, "device": "cpu",
    }
    param_docs: ClassVar[dict[str, str]] = {
        "weights": "weights file (.pt) to load; null = the bundled file; 'untrained' = the seeded random-init control",
        "untrained_seed": "seed of the networks' initialisation under weights=untrained",
        "batch_size": "maps encoded per forward pass (memory only, same features)",
        "threads": "torch CPU threads while describing (0 = torch's default)",
        "device": "torch device the encoders run on ('cpu', 'cuda')",
    }

    def _init(self, conf: dict[str, Any]) -> None:
        self._encoders: dict[str, Any] | None = None
        keys = {key for key, _ in self.sources.values()}
        if conf.get("weights") not in (None, UNTRAINED) and "weights" not in keys:
            raise ConfigError(
                f"descriptor {self.name!r}: weights may only be {UNTRAINED!r} here; name files with {sorted(keys)}"
            )

    @property
    def untrained(self) -> bool:
        """True for the untrained control (`weights=untrained`)."""
        return self.conf.get("weights") == UNTRAINED

    def weight_paths(self) -> dict[str, Path]:
        """Weights file of each encoder kind (conf override, else the bundled file)."""
        return {
            kind: Path(self.conf[key]) if self.conf.get(key) else bundled_path(default)
            for kind, (key, default) in self.sources.items()
        }

    def identity(self) -> str:
        """Hashes of the weights files (the features change whenever they do)."""
        if self.untrained:
            from .training import TrainConfig

            return f"untrained:seed{int(self.conf['untrained_seed'])}:objective-{TrainConfig.objective}"
        return ",".join(f"{k}:{file_hash(p)}" for k, p in self.weight_paths().items())

    def _untrained_encoders(self) -> dict[str, Any]:
        from .nets import build_models
        from .training import TrainConfig

        seed = int(self.conf["untrained_seed"])
        marginals = TrainConfig.objective == "ali"
        encs = {}
        for kind in self.sources:
            enc = build_models(self.trained_with[kind], seed, marginals=marginals)[kind].encoder
            encs[kind] = enc.eval().to(self.conf["device"])
        return encs

    def encoders(self) -> dict[str, Any]:
        """The encoders (eval mode), loaded and checked on first use."""
        if self._encoders is None and self.untrained:
            self._encoders = self._untrained_encoders()
        if self._encoders is None:
            from .weights import load_parts

            device = self.conf["device"]
            encs = {}
            for kind, path in self.weight_paths().items():
                encs[kind] = load_parts(path, (f"encoder_{kind}",))[f"encoder_{kind}"].to(device)
            self._encoders = encs
        return self._encoders

    def _describe(self, maps: MapBatch) -> np.ndarray:
        import torch

        from .nets import to_input

        if self.conf["threads"]:
            torch.set_num_threads(int(self.conf["threads"]))
        encs = self.encoders()
        n, bs = len(maps), max(1, int(self.conf["batch_size"]))
        parts = []
        with torch.inference_mode():
            for kind, enc in encs.items():
                arr = getattr(maps, _INPUT[kind])
                out = np.empty((n, enc.fc.out_features), np.float32)
                for s in range(0, n, bs):
                    x = to_input(kind, arr[s : s + bs]).to(self.conf["device"])
                    out[s : s + bs] = enc(x).float().cpu().numpy()
                parts.append(out)
        return np.concatenate(parts, axis=1) if len(parts) > 1 else parts[0]


class BiGAN2D(_BiGANDescriptor):
    """2D BiGAN encoder on 64 x 64 top views, 512-d features (trained alone)."""

    name = "2d"
    inputs = ("top_view",)
    sources = {"2d": ("weights", "2d")}


class BiGAN3D(_BiGANDescriptor):
    """3D BiGAN encoder on 32 x 32 x 16 voxel maps, 512-d features (trained alone)."""

    name = "3d"
    inputs = ("voxels",)
    sources = {"3d": ("weights", "3d")}


class Mix(_BiGANDescriptor):
    """Mix feature of the synchronously trained pair (Algorithm 1): 2D then 3D code, 1024-d."""

    name = "mix"
    inputs = ("top_view", "voxels")
    sources = {"2d": ("weights", "mix"), "3d": ("weights", "mix")}
    trained_with = {"2d": ("3d", "2d"), "3d": ("3d", "2d")}


class MixAsync(_BiGANDescriptor):
    """Ablation: concatenation of the separately trained `2d` and `3d` encoders, 1024-d."""

    name = "mix-async"
    inputs = ("top_view", "voxels")
    default_conf = {
        "weights": None, "weights_2d": None, "weights_3d": None, "untrained_seed": 0,
        "batch_size": 256, "threads": 0, "device": "cpu",
    }
    param_docs = {
        **_BiGANDescriptor.param_docs,
        "weights": "only 'untrained' (the seeded random-init control of both encoders); files: weights_2d, weights_3d",
        "weights_2d": "weights file (.pt) of the 2D encoder; null = the bundled 2d.pt",
        "weights_3d": "weights file (.pt) of the 3D encoder; null = the bundled 3d.pt",
    }
    sources = {"2d": ("weights_2d", "2d"), "3d": ("weights_3d", "3d")}
