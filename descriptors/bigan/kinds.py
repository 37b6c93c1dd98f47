"""The trainable BiGAN descriptors and the BiGANs each one trains (torch-free, so that the
command line can offer them without importing torch)."""

from __future__ import annotations

#: Which BiGANs each trainable descriptor trains, in update order (3D before 2D, Algorithm 1).
KINDS: dict[str, tuple[str, ...]] = {"2d": ("2d",), "3d": ("3d",), "mix": ("3d", "2d")}
#: The descriptors `lcdbench train` can train.
TRAINABLE: tuple[str, ...] = tuple(KINDS)
