"""lcdbench: a benchmark harness for LiDAR loop-closure detection.

The core (this package) imports neither torch nor open3d at import time; the modules that need
them import them inside their functions. Where things are, in the order a run uses them:

runconfig.py      what a user asked for (RunConfig), resolved once; run folder names, fingerprints
pipeline.py       the engine: dataset -> local maps -> features -> distances -> matches -> metrics
dataset.py        the dataset contract (Sequence, Dataset, RecordingDataset, RecordingSequence)
descriptor.py     the descriptor contract; matcher.py the matcher contract (streaming capability)
maps.py           what a descriptor sees (MapSpec, MapBatch); frames.py sequence wrappers, poses
protocol.py       protocols (viewpoint noise, revisit ground truth) and their families
metrics.py        R@100P, max F1, AP, EP (paper and strict), Recall@N, ROC AUC from per-query arrays
result.py         the run envelope (result.json, arrays.npz); provenance.py code digests
feature_cache.py  the feature cache; storage.py atomic writes and the cache root; hashing.py digests
bench.py          the resumable grid; executors.py, executors_dask.py, locks.py where cells run
score.py          features computed elsewhere, scored by the same engine; study.py matcher studies
score_matches.py  a whole system's matches computed elsewhere (score --matches), same protocols and metrics
tables.py         the tables `run` prints; reporting/ the report (pages, figures, notes, compact runs)
paper_reference.py the paper's own numbers (for comparison only); progress.py progress bars
training.py       what learned plugins' training shares: device, checkpoints, curves, provenance
registry.py       plugins by entry point; errors.py the one exception root; defaults.py, threads.py
datasets/         sim, kitti, folder, rosbag readers, pose files and frames, the scan cache
                  the field's datasets (mulran, nclt, kitti360, kitti_raw, boreas, newer_college,
                  helipr) on kiss-icp's readers (kissicp)
mapping/          the local mapper, map cutting and the map cache
matchers/         seqslam, nearest, oracle; streaming and prefiltered matching
sim/              the embedded LiDAR simulator (imports nothing else of lcdbench)
simcheck/         the simulator against real KITTI (statistics, source digest, fingerprints)
truth/            loop ground truth: distance and overlap rules, per-sequence counts, pairs CSV
cli/              the `lcdbench` commands (click), heavy imports inside each command
"""

__version__ = "0.1.0"


def _plugins_beside_a_source_tree() -> None:
    """A source checkout imported in place of a non-editable install (`python -m pytest` from
    the repository root puts the checkout first on sys.path): the built-in plugin folders
    `descriptors/` and `protocols/` sit beside this package instead of inside it, so let the
    package find its subpackages there too. No-op for installed and editable copies."""
    import importlib.util
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    if not ((root / "pyproject.toml").is_file() and (root / "descriptors" / "__init__.py").is_file()):
        return
    if importlib.util.find_spec(f"{__name__}.descriptors") is None:
        __path__.append(str(root))  # type: ignore[name-defined]


_plugins_beside_a_source_tree()
