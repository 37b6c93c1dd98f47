"""One training run of OverlapTransformer, end to end: training range images (made and frozen,
or read from a frozen snapshot), training with resume, held-out quality, provenance metadata and
the export of the weights. `lcdbench train --descriptor overlaptransformer` calls `run_training`."""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

#: The untrained control's held-out figures, kept in the training folder.
UNTRAINED_JSON = "heldout_untrained.json"
#: The objective, in the exported metadata.
OBJECTIVE_NOTE = ("lazy triplet loss (hardest positive, hinge summed over the negatives, margin 0.5), "
                  "positives within 5 m, negatives beyond 25 m or in another sequence")


def run_training(
    dataset: str,
    sequences: str,
    out_dir: str | Path,
    *,
    seed: int,
    config: dict[str, Any] | None = None,
    device: str = "auto",
    max_samples: int | None = None,
    heldout_sequence: str = "",
    threads: int = 1,
    data_file: str | Path | None = None,
    export_dir: str | Path | None = None,
    command: str = "",
    say: Callable[[str], None] = log.info,
) -> list[Path]:
    """Train OverlapTransformer and export it; returns the weights files written.

    `config`: TrainConfig fields beyond seed (absent = the authors' settings; `arch` a dict of
    nets.Arch fields). Rerunning with the same `out_dir` resumes from its checkpoint. The
    training range images are frozen into out_dir/train_data.npz unless they come from
    `data_file`. The weights and a metadata JSON (provenance, held-out quality on
    `heldout_sequence` unless '') go to out_dir/export and `export_dir`.
    """
    import time

    import torch

    from lcdbench.training import parse_sequences

    from . import data as ot_data
    from .heldout import heldout_quality
    from .range_image import Projection
    from .training import CURVES_CSV, CURVES_PNG, Trainer, TrainConfig
    from .weights import NAME, export_weights

    if threads:
        torch.set_num_threads(threads)
    t_start = time.perf_counter()
    from dataclasses import fields

    from lcdbench.errors import ConfigError

    unknown = sorted(set(config or {}) - {f.name for f in fields(TrainConfig)})
    if unknown:
        raise ConfigError(f"{NAME} training: unknown settings {unknown}; known: {sorted(f.name for f in fields(TrainConfig))}")
    cfg = TrainConfig(**{**(config or {}), "seed": seed})
    arch = cfg.network_arch
    proj = Projection(rows=arch.rows, cols=arch.cols)
    out_dir = Path(out_dir)
    if data_file:
        data = ot_data.load_training_snapshot(data_file)
        dataset, seqs = data.info.get("dataset", dataset), list(data.info.get("sequences", []))
    else:
        seqs = parse_sequences(sequences)
        data = ot_data.load_training_set(dataset, seqs, seed=seed, max_samples=max_samples, proj=proj)
        ot_data.save_training_set(data, out_dir / "train_data.npz")
    t_data = time.perf_counter() - t_start
    say(f"training data: {len(data)} range images from {dataset} {','.join(seqs)} (hash {data.data_hash}), {t_data:.0f} s")
    # without held-out rows on the curve the held-out set is needed only after training
    heldout = held_out(dataset, heldout_sequence, proj, out_dir) if heldout_sequence and cfg.heldout_every else None
    trainer = Trainer(cfg, data, out_dir, device=device, heldout=heldout)
    if trainer.resumed_from is not None:
        say(f"resuming from {out_dir / 'checkpoint.pt'} at epoch {trainer.resumed_from}")
    trainer.fit()
    trainer.write_curves()
    meta = provenance(trainer, data, dataset, command, t_data)
    if heldout_sequence:
        heldout = heldout or held_out(dataset, heldout_sequence, proj, out_dir)
        control = untrained_control(cfg, heldout, out_dir, str(trainer.device))
        meta["heldout"] = heldout_quality(trainer.net, heldout, str(trainer.device))
        meta["heldout_untrained"] = control
        for label, q in (("trained", meta["heldout"]), ("untrained control", control)):
            say(f"held-out quality on {heldout_sequence}, {label}: {summary(q)}")
    written = []
    for target in [out_dir / "export"] + ([Path(export_dir)] if export_dir else []):
        pt, js = export_weights(trainer.net, proj, target, meta)
        if target != out_dir:
            for curves in (CURVES_CSV, CURVES_PNG):
                (target / f"{NAME}_{curves}").write_bytes((out_dir / curves).read_bytes())
        say(f"wrote {pt} ({pt.stat().st_size / 1e6:.2f} MB) and {js}")
        written.append(pt)
    return written


def summary(quality: dict[str, Any]) -> str:
    """One line of a heldout_quality result's Recall@1 figures."""
    parts = [f"T1_R0.1 Recall@1 {quality['recall_at_1']:.3f} (positives above negatives {quality['pos_above_neg']:.3f})"]
    parts += [f"{k} Recall@1 {v['recall_at_1']:.3f}" for k, v in quality.items() if isinstance(v, dict) and "recall_at_1" in v]
    return ", ".join(parts)


def held_out(dataset: str, sequence: str, proj: Any, out_dir: Path) -> Any:
    """data.load_heldout_set's set, frozen into out_dir on first use (a resumed or exported run,
    or a helper process computing the untrained control beside the training, reuses it)."""
    from lcdbench.hashing import digest

    from . import data as ot_data

    key = digest({"dataset": dataset, "sequence": sequence, "projection": proj.as_dict(),
                  "protocols": [ot_data.HELDOUT_PROTOCOL, *ot_data.HARD_PROTOCOLS]})
    path = out_dir / f"heldout_{sequence}.npz"
    held = ot_data.load_heldout_snapshot(path, key)
    if held is None:
        held = ot_data.load_heldout_set(dataset, sequence, proj)
        ot_data.save_heldout_set(held, path, key)
    return held


def untrained_control(cfg: Any, heldout: Any, out_dir: Path, device: str) -> dict[str, Any]:
    """Held-out figures of the network at the run's seeded initialisation (the plugin's
    `weights=untrained` at the run's sizes), computed once and kept in out_dir for a resume."""
    import json

    from lcdbench.hashing import digest
    from lcdbench.storage import atomic_write_json

    from .heldout import heldout_quality
    from .nets import build_network

    key = digest({"seed": cfg.seed, "arch": cfg.arch, "heldout": heldout.info})
    path = out_dir / UNTRAINED_JSON
    if path.exists():
        kept = json.loads(path.read_text())
        if kept.get("key") == key:
            return kept["heldout"]
    q = {**heldout_quality(build_network(cfg.network_arch, cfg.seed).to(device), heldout, device),
         "weights": "untrained", "untrained_seed": cfg.seed}
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, {"key": key, "heldout": q})
    return q


def provenance(trainer: Any, data: Any, dataset: str, command: str, t_data: float) -> dict[str, Any]:
    """The metadata of a finished run: what was trained on what, how long, with which versions."""
    from lcdbench.training import run_provenance

    from .nets import AUTHORS_UNUSED_PARAMS, Arch, build_network, n_params

    authors = n_params(build_network(Arch(), 0))
    return {
        "descriptor": "overlaptransformer",
        **run_provenance(trainer, data, dataset, command, t_data),
        "objective": OBJECTIVE_NOTE,
        "parameters": {"network": n_params(trainer.net), "authors_used": authors,
                       "authors_module_total": authors + AUTHORS_UNUSED_PARAMS},
        "training_queries": int(len(trainer.queries)),
        "final": trainer.history[-1] if trainer.history else {},
    }
