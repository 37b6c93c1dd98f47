"""Training data for the BiGANs: maps of the training sequences, at true and perturbed viewpoints.

For every training sequence the maps are cut at the true viewpoints and, as augmentation, at
AUG_COPIES perturbed copies of each viewpoint (dx, dy ~ U(-10, 10) m, dheading ~ U(-1.5, 1.5) rad, drawn
with a training-only seed), so the encoders also see the viewpoint changes that the test
protocols apply. The test sequences (00, 09, 10) are refused: they are never used in training.
Both inputs (top view and voxels) are always extracted, so 2d, 3d and mix train on the very same
samples and share one map cache and one data hash.

The map cache keys on the simulator's version, not on its code: maps cached by one commit are
served to a later one with the same SIM_VERSION even when the simulator's output changed in
between. That is how the bundled weights' maps (BUNDLED_TRAINING_DATA) came from code older
than the commit that trained them. And the simulator scales its ground relief by a float32
std(), whose summation order differs between numpy 2.2.6 and 2.4.6: the scans move in their last bits and a few maps
in 10 000 change. So every training set records the code that makes it (`code`: simulator
version and source digest, MAPS_VERSION, lcdbench's code digest and commit), which sequences'
maps were read from the map cache (`maps_from_cache`) and numpy's float32 summation order
(`numpy`).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from lcdbench.errors import ConfigError, DataError
from lcdbench.frames import HeadSequence, hash_arrays, pose_xy_yaw
from lcdbench.maps import MapSpec

from .training import TrainingSet

log = logging.getLogger(__name__)

#: Augmentation: amplitude of the viewpoint noise (the largest of the paper's settings).
AUG_TRANSLATION_M = 10.0
AUG_HEADING_RAD = 1.5
#: Perturbed copies of every training viewpoint.
AUG_COPIES = 2
#: Offset of the augmentation noise seed from the training seed (distinct from protocol seeds).
AUG_SEED_OFFSET = 7919
TEST_SEQUENCES = ("00", "09", "10")

#: The training set of every bundled BiGAN (2d, 3d, mix, training seed 0): its hash, the call
#: that made it, and what that call gives elsewhere (`regenerated`: code, numpy -> hash). Their
#: maps came from a map cache written by sim-11 code older than the training commit bb78446
#: (the map cache keys on SIM_VERSION, not on the code); no commit tried so far remakes them.
#: Today's code gives another hash under numpy 2.4.6 than under 2.2.6 (numpy_sums).
BUNDLED_TRAINING_DATA = {
    "hash": "e3df68aeb8ae905a",
    "call": "load_training_set('sim', parse_sequences('01-08'), seed=0)",
    "regenerated": {
        "today, numpy 2.4.6": "efd9592905d16e47",
        "today, numpy 2.2.6": "7553d62be06d17de",
        "bd0928c, numpy 2.4.6": "2fb183b18a55e4df",
        "bd0928c, numpy 2.2.6": "97e6483e1b34871d",
        "7c692ba, numpy 2.4.6": "f73404bb31ea2e84",
        "b1a724d, numpy 2.4.6": "2fb183b18a55e4df",
        "b1a724d, numpy 2.2.6": "97e6483e1b34871d",
    },
}


def code_provenance() -> dict[str, str | int | None]:
    """What code makes a training set's maps: simulator version and source digest, the map
    cache's MAPS_VERSION, lcdbench's code digest and git commit."""
    from lcdbench.mapping.cache import MAPS_VERSION
    from lcdbench.provenance import provenance
    from lcdbench.sim.config import SIM_SOURCE_DIGEST, SIM_VERSION

    return {"sim_version": SIM_VERSION, "sim_source_digest": SIM_SOURCE_DIGEST, "maps_version": MAPS_VERSION,
            **provenance()}


def numpy_sums() -> dict[str, str]:
    """numpy's version and a digest of float32 sums and standard deviations of fixed data, which
    changes with numpy's float32 reduction order (what the simulator's relief depends on)."""
    from lcdbench.hashing import bytes_digest

    x = np.random.default_rng(20261219).standard_normal(1_000_003).astype(np.float32)
    probe = np.array([x.sum(), x[:-3].reshape(1000, 1000).sum(axis=1).sum(), x.std(), x[: 1 << 16].std()],
                     np.float32)
    return {"version": np.__version__, "float32_sums": bytes_digest(probe.tobytes())}


def augmented_viewpoints(xy_yaw: np.ndarray, sequence: str, seed: int, copy: int = 0) -> np.ndarray:
    """Perturbed copy number `copy` of the true viewpoints (training-only seed)."""
    from lcdbench.protocol import Protocol

    p = Protocol(
        name="train-augmentation",
        translation_m=AUG_TRANSLATION_M,
        heading_rad=AUG_HEADING_RAD,
        seed=int(seed) + AUG_SEED_OFFSET + 1000 * int(copy),
    )
    return p.query_viewpoints(xy_yaw, sequence)


def load_training_set(
    dataset_spec: str,
    sequences: list[str],
    seed: int = 0,
    augment: bool = True,
    max_samples: int | None = None,
    spec: MapSpec | None = None,
    frames: int | None = None,
) -> TrainingSet:
    """Maps of the training sequences (true + perturbed viewpoints), subsampled to max_samples;
    `frames`: only the first frames of every sequence (a slice of the full set: the same maps)."""
    from lcdbench.mapping import extract_maps
    from lcdbench.registry import create_dataset

    bad = sorted(set(sequences) & set(TEST_SEQUENCES))
    if bad:
        raise ConfigError(f"sequences {bad} are test sequences and are never used for training")
    if frames is not None and (isinstance(frames, bool) or not isinstance(frames, int) or frames < 1):
        raise ConfigError(f"frames must be an integer >= 1, got {frames!r}")
    spec = spec or MapSpec()
    ds = create_dataset(dataset_spec)
    tops, voxs, counts, idents, cached = [], [], {}, {}, []
    for sid in sequences:
        seq = ds.open(sid)
        if frames is not None:
            seq = HeadSequence(seq, frames)
        true = pose_xy_yaw(seq.poses)
        vps = {"true": true}
        if augment:
            for c in range(AUG_COPIES):
                vps[f"augmented{c}"] = augmented_viewpoints(true, sid, seed, c)
        maps = extract_maps(seq, vps, spec, ("top_view", "voxels"), cache=True)
        for key in vps:
            tops.append(maps[key].top_view)
            voxs.append(maps[key].voxels)
        if any(maps[key].extra.get("from_cache") for key in vps):
            cached.append(sid)
        counts[sid] = int(true.shape[0])
        idents[sid] = seq.identity()
        log.info("training maps of %s: %d viewpoints x %d", sid, true.shape[0], len(vps))
    top = np.concatenate(tops)
    vox = np.concatenate(voxs)
    total = len(top)
    if max_samples is not None and 0 < max_samples < total:
        keep = np.sort(np.random.default_rng([int(seed), 104729]).choice(total, max_samples, replace=False))
        top, vox = top[keep], vox[keep]
    top = np.ascontiguousarray(top, dtype=np.uint8)
    vox = np.ascontiguousarray(vox, dtype=bool)
    info = {
        "dataset": ds.spec(),
        "sequences": list(sequences),
        "frames_per_sequence": counts,
        "sequence_identities": idents,
        "augmentation": (
            {"copies": AUG_COPIES, "translation_m": AUG_TRANSLATION_M, "heading_rad": AUG_HEADING_RAD,
             "noise": "uniform",
             "seeds": [int(seed) + AUG_SEED_OFFSET + 1000 * c for c in range(AUG_COPIES)]} if augment else None
        ),
        "samples_available": int(total),
        "samples": int(len(top)),
        "max_samples": max_samples,
        "map_spec": spec.to_dict(),
        "code": code_provenance(),
        "maps_from_cache": cached,
        "numpy": numpy_sums(),
    }
    if frames is not None:
        info["first_frames"] = frames
    return TrainingSet(top_view=top, voxels=vox, data_hash=hash_arrays(top, vox), info=info)


def load_heldout_set(dataset_spec: str, sequence: str, spec: MapSpec | None = None) -> TrainingSet:
    """Maps of one test sequence at its true viewpoints, in frame order, for held-out quality
    figures only (never trained on)."""
    from lcdbench.mapping import extract_maps
    from lcdbench.registry import create_dataset

    spec = spec or MapSpec()
    ds = create_dataset(dataset_spec)
    seq = ds.open(sequence)
    maps = extract_maps(seq, {"true": pose_xy_yaw(seq.poses)}, spec, ("top_view", "voxels"), cache=True)["true"]
    top = np.ascontiguousarray(maps.top_view, dtype=np.uint8)
    vox = np.ascontiguousarray(maps.voxels, dtype=bool)
    info = {"dataset": ds.spec(), "sequence": sequence, "identity": seq.identity(), "viewpoints": "true poses"}
    return TrainingSet(top_view=top, voxels=vox, data_hash=hash_arrays(top, vox), info=info)


def save_training_set(data: TrainingSet, path: str | Path) -> Path:
    """Freeze a training set into one .npz (voxels bit-packed, info as JSON text), atomically.

    Training all models from one snapshot guarantees that 2d, 3d and mix see the very same maps
    even when the simulator or the mapper change between the runs.
    """
    from lcdbench.storage import atomic_savez

    if data.top_view is None or data.voxels is None:
        raise ConfigError("a training-set snapshot needs both top views and voxels")
    path = Path(path)
    atomic_savez(
        path,
        top_view=data.top_view,
        voxels_packed=np.packbits(data.voxels.reshape(len(data), -1), axis=1),
        voxel_shape=np.asarray(data.voxels.shape[1:], np.int64),
        data_hash=np.asarray(data.data_hash),
        info_json=np.asarray(json.dumps(data.info, default=str)),
    )
    return path


def load_training_snapshot(path: str | Path) -> TrainingSet:
    """A training set frozen by save_training_set; DataError naming the file when it is bad."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            top = z["top_view"]
            shape = tuple(int(s) for s in z["voxel_shape"])
            vox = np.unpackbits(z["voxels_packed"], axis=1, count=int(np.prod(shape))).astype(bool)
            vox = vox.reshape(len(top), *shape)
            want = str(z["data_hash"])
            info = json.loads(str(z["info_json"]))
    except FileNotFoundError:
        raise DataError(f"{path}: training-set snapshot missing") from None
    except (OSError, KeyError, ValueError) as e:
        raise DataError(f"{path}: not a readable training-set snapshot ({e})") from e
    got = hash_arrays(top, vox)
    if got != want:
        raise DataError(f"{path}: training-set snapshot is corrupt (hash {got}, recorded {want})")
    info = {**info, "snapshot": path.name}
    return TrainingSet(top_view=top, voxels=vox, data_hash=got, info=info)
