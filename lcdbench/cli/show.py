"""`lcdbench show`: figures of maps and reconstructions."""

from __future__ import annotations

import click

from ._common import dataset_option


@click.group("show")
def command() -> None:
    """Figures: sample maps (as paper Fig 1) and BiGAN reconstructions (Fig 8)."""


@command.command("maps")
@click.option("--sequence", "-s", default="00", show_default=True)
@click.option("--frames", default="0,100,200", show_default=True, help="Comma-separated frame indices.")
@click.option("--output", "-o", type=click.Path(), required=True)
@dataset_option
def maps(sequence, frames, output, dataset) -> None:
    """Top-view maps and voxel renderings side by side (as the paper's Fig. 1), at true poses."""
    from ..errors import ConfigError
    from ..maps import MapSpec
    from ..mapping.figures import draw_maps, maps_at_frames
    from ..registry import create_dataset

    try:
        idx = [int(f) for f in frames.split(",") if f.strip()]
    except ValueError:
        raise ConfigError(f"--frames must be comma-separated integers, got {frames!r}") from None
    ds = create_dataset(dataset)
    seq = ds.open(sequence)
    spec = MapSpec()
    batch = maps_at_frames(seq, idx, spec)
    sim = bool(getattr(ds, "simulated", False))  # what the dataset says, not its name
    title = f"{'SIMULATED — ' if sim else ''}local maps of {dataset} sequence {sequence}"
    draw_maps(batch, idx, spec, title, output)
    click.echo(f"wrote {output}", err=True)


@command.command("recon")
@click.option("--descriptor", "-d", default="2d", show_default=True, type=click.Choice(["2d", "mix"]),
              help="Whose 2D BiGAN: the independently trained one (2d) or the synchronous pair's (mix).")
@click.option("--output", "-o", type=click.Path(), required=True)
@click.option("--dataset", default="sim", show_default=True, help="Dataset spec ('sim' = SIMULATED).")
@click.option("--sequences", default="00,09,10", show_default=True, help="Test sequences to draw frames from.")
@click.option("--per-sequence", type=int, default=3, show_default=True, help="Frames per sequence (evenly spaced).")
@click.option("--weights", type=click.Path(dir_okay=False), default=None, help="Weights file (default: the bundled one).")
def recon(descriptor, output, dataset, sequences, per_sequence, weights) -> None:
    """Originals next to De(En(x)) (as the paper's Fig. 8), on test-sequence top views."""
    import numpy as np
    import torch

    from ..descriptors.bigan.nets import to_input
    from ..descriptors.bigan.weights import bundled_path, load_parts
    from ..frames import pose_xy_yaw
    from ..mapping import extract_maps
    from ..maps import MapSpec
    from ..registry import create_dataset

    path = weights or bundled_path(descriptor)
    nets = load_parts(path, ("encoder_2d", "decoder_2d"))
    ds = create_dataset(dataset)
    originals, labels = [], []
    for sid in [s.strip() for s in sequences.split(",") if s.strip()]:
        seq = ds.open(sid)
        maps = extract_maps(seq, {"ref": pose_xy_yaw(seq.poses)}, MapSpec(), ("top_view",))["ref"]
        n = len(maps)
        idx = np.linspace(0, n - 1, per_sequence + 2).round().astype(int)[1:-1] if n > 2 else np.arange(n)
        originals.append(maps.top_view[idx])
        labels += [f"seq {sid} frame {i}" for i in idx]
    top = np.concatenate(originals)
    with torch.inference_mode():
        rec = nets["decoder_2d"](nets["encoder_2d"](to_input("2d", top))).squeeze(1).numpy()
    rec = ((rec + 1.0) * 127.5).clip(0, 255)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = len(top)
    fig, axes = plt.subplots(2, k, figsize=(1.6 * k, 3.7), squeeze=False)
    for j in range(k):
        for row, img, what in ((0, top[j], "original"), (1, rec[j], "De(En(x))")):
            ax = axes[row][j]
            ax.imshow(img, cmap="gray", vmin=0, vmax=255)
            ax.set_xticks([])
            ax.set_yticks([])
            if j == 0:
                ax.set_ylabel(what)
        axes[0][j].set_title(labels[j], fontsize=7)
    sim = bool(getattr(ds, "simulated", False))  # what the dataset says, not its name
    fig.suptitle(f"{'SIMULATED — ' if sim else ''}{descriptor} BiGAN reconstructions of test top views "
                 f"({dataset}; weights {path.name if hasattr(path, 'name') else path})", fontsize=9)
    fig.tight_layout()
    fig.savefig(output, dpi=110)
    plt.close(fig)
    click.echo(f"wrote {output}", err=True)
