"""`lcdbench score`: features computed anywhere, scored under lcdbench's protocols and matchers.

Features are an `.npy` (n, d) (one feature a frame: references and queries alike) or an `.npz`
with arrays `ref` and `query` (n, d) each (query i: frame i seen from the protocol's perturbed
viewpoint; needed by noisy viewpoint protocols). Poses are a KITTI or TUM file with n poses,
sensor-to-world with z up (`calib` turns KITTI camera poses into LiDAR poses with `Tr`). The
distances, matching and metrics are the pipeline's (`lcdbench.pipeline`), and the result is
saved as `lcdbench run` saves it, with descriptor `external:<name>`, so `lcdbench report` takes
it beside ordinary runs.
"""

from __future__ import annotations

import logging
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from . import defaults, registry
from .descriptor import Descriptor
from .errors import ConfigError, DataError
from .frames import pose_xy_yaw
from .hashing import file_digest
from .maps import MapBatch
from .matcher import MatchGeometry
from .protocol import Protocol
from .result import Result

log = logging.getLogger(__name__)

DEFAULT_DISTANCE = defaults.SCORE_DISTANCE
#: Values of `score(streaming=...)` / `lcdbench score --streaming`.
STREAMING = ("auto", "on", "off")


class ExternalFeatures(Descriptor):
    """Features computed elsewhere: nothing to describe; the default distance (squared Euclidean)."""

    name = "external"

    def _describe(self, maps: MapBatch) -> np.ndarray:
        raise ConfigError("external features are read from a file, not described from maps")


def _check(path: Path, a: np.ndarray, what: str) -> np.ndarray:
    if a.ndim != 2 or a.shape[0] < 2 or a.shape[1] < 1:
        raise DataError(f"{path}: {what} must have shape (n, d) with n >= 2, got {a.shape}")
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise DataError(f"{path}: {what} must be numeric, got dtype {a.dtype}")
    bad = np.nonzero(~np.isfinite(a).all(axis=1))[0]
    if len(bad):
        rows = ", ".join(map(str, bad[:5])) + (", ..." if len(bad) > 5 else "")
        raise DataError(f"{path}: {what} has {len(bad)} non-finite row(s) ({rows})")
    return a.astype(np.float32, copy=False)


def load_features(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """(ref, query) features of a .npy (query None: the same as ref) or a .npz with `ref` and `query`."""
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise DataError(f"{path}: features file not found") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise DataError(f"{path}: cannot read features ({e})") from None
    if isinstance(data, np.ndarray):
        return _check(path, data, "features"), None
    with data:
        missing = [k for k in ("ref", "query") if k not in data.files]
        if missing:
            raise DataError(f"{path}: .npz needs arrays 'ref' and 'query' (has: {', '.join(data.files) or 'none'})")
        try:
            ref, query = _check(path, data["ref"], "ref"), _check(path, data["query"], "query")
        except (ValueError, OSError, zipfile.BadZipFile) as e:
            raise DataError(f"{path}: cannot read features ({e})") from None
    if ref.shape != query.shape:
        raise DataError(f"{path}: ref {ref.shape} and query {query.shape} differ in shape")
    return ref, query


def load_trajectory(path: str | Path, calib: str | Path | None = None, frame: str = "auto") -> Any:
    """The poses file as a `datasets.poses.Trajectory` (times None for KITTI files) with its
    poses turned into sensor-to-world LiDAR poses: KITTI camera poses become LiDAR poses with
    the Tr of `calib` or of a `calib.txt` beside the poses; KITTI poses that move like a
    camera's with no calibration are a DataError (`frame` "lidar" takes them as given,
    "camera" demands a calibration). TUM files are taken as given."""
    from .datasets.pose_frames import to_lidar_frame
    from .datasets.poses import read_trajectory

    traj = read_trajectory(path)
    if calib is not None and traj.format != "kitti":
        raise ConfigError(f"{path}: --calib turns KITTI camera poses into LiDAR poses; these are {traj.format} poses")
    to_lidar_frame(traj, None if calib is None else Path(calib), frame,
                   hint="pass --calib FILE (a KITTI calib.txt with Tr), put calib.txt beside the poses file, or "
                        "--pose-frame lidar if they are LiDAR poses")
    return traj


def load_poses(path: str | Path, calib: str | Path | None = None, frame: str = "auto") -> np.ndarray:
    """Sensor-to-world LiDAR poses (n, 4, 4) of a KITTI or TUM file (see load_trajectory)."""
    return load_trajectory(path, calib, frame).poses


def external_run(label: str, protocol: Protocol, poses: Path, seq_id: str, matcher: str, matcher_conf: dict[str, Any],
                 out_dir: str | Path | None, overwrite: bool) -> tuple[Any, Path]:
    """The resolved configuration of a run of results computed elsewhere (`external:<name>` on a
    poses file) and its run folder (default results/file-<poses>/external-<name>__...), checked:
    a finished run there is an error unless `overwrite`."""
    from .pipeline import check_out_dir
    from .runconfig import ResolvedRun, RunConfig

    config = RunConfig(descriptor=label, protocol=protocol, dataset=f"file:{poses}", sequences=(seq_id,),
                       matcher=matcher, matcher_conf=matcher_conf)
    resolved = ResolvedRun(config, 1, config.map_frame, (seq_id,))
    out = resolved.run_dir() if out_dir is None else Path(out_dir)
    if out_dir is None:
        out = out.with_name(out.name.replace(":", "-"))
    check_out_dir(out, overwrite)
    return resolved, out


def _distance_plugin(name: str) -> Descriptor:
    if name == DEFAULT_DISTANCE:
        return ExternalFeatures()
    return registry.create("descriptor", name)


def score(features: str | Path, poses: str | Path, protocol: Protocol, matcher: str = defaults.MATCHER,
          matcher_conf: dict[str, Any] | None = None, out_dir: str | Path | None = None,
          calib: str | Path | None = None, name: str | None = None, sequence: str | None = None,
          distance: str = DEFAULT_DISTANCE, simulated: bool = False, command: str | None = None,
          streaming: str = "auto", executor: Any = None, prefilter: int | None = None,
          band: int | None = None, frame: str = "auto", overwrite: bool = True) -> Result:
    """Score features under a protocol and matcher; save and return the Result (default folder
    `results/file-<poses>/external:<name>__...`). Every input is checked before anything is written.

    `streaming`: "on" matches blocks of query rows without the full distance matrix
    (`lcdbench.matchers.streaming`), "off" on the full matrix, "auto" streams above
    `defaults.STREAMING_FRAMES` frames; `executor` (e.g. a DaskExecutor) runs the blocks.
    `prefilter` = k: SeqSLAM searches trajectories only within `band` frames (default its ds)
    of each query's k nearest references (`lcdbench.matchers.prefilter`, approximate). `frame`:
    the poses' frame (see load_poses); with `overwrite` False a finished run in the folder is an
    error."""
    from .pipeline import (SequenceDistances, check_measurable, check_window, finish_run, match_sequence, query_arrays,
                           sequence_metrics)
    from .provenance import plugin_code

    features, poses = Path(features), Path(poses)
    ref, query = load_features(features)
    T = load_poses(poses, calib, frame)
    n = len(ref)
    if len(T) != n:
        raise DataError(f"{poses}: {len(T)} poses but {features} has {n} feature rows")
    if query is None and protocol.is_noisy:
        raise ConfigError(f"{features}: protocol {protocol.name} perturbs the query viewpoints; give an .npz with "
                          "'ref' and 'query' features (query i seen from frame i's perturbed viewpoint)")
    if streaming not in STREAMING:
        raise ConfigError(f"streaming must be one of {', '.join(STREAMING)}, got {streaming!r}")
    if executor is not None and streaming == "off":
        raise ConfigError("an executor runs blocks of the streaming path: it needs streaming on or auto")
    if prefilter is not None and (executor is not None or streaming == "off"):
        raise ConfigError("the candidate prefilter runs on this machine without the full matrix: it takes neither "
                          "an executor nor streaming off")
    descriptor = _distance_plugin(distance)
    m = registry.create("matcher", matcher, matcher_conf or {})
    stream = (streaming == "on" or (streaming == "auto" and n > defaults.STREAMING_FRAMES) or executor is not None
              or prefilter is not None)
    seq_id = sequence or poses.stem
    resolved, out = external_run(f"external:{name or features.stem}", protocol, poses, seq_id, matcher,
                                 dict(matcher_conf or {}), out_dir, overwrite)
    config = resolved.config

    xy_yaw = pose_xy_yaw(T)
    check_measurable(seq_id, n, xy_yaw, protocol)
    query_vp = protocol.query_viewpoints(xy_yaw, seq_id) if protocol.is_noisy else xy_yaw
    t0 = time.perf_counter()
    source = None
    if stream:  # distances computed block by block inside the matching
        from .matchers.streaming import FeatureRows

        source = FeatureRows(descriptor, query if query is not None else ref, ref, protocol.exclusion)
        dist, allowed = np.zeros((0, 0), np.float32), None
    else:
        dist, allowed = descriptor.distance(query if query is not None else ref, ref), protocol.candidates(n)
    distance_s = time.perf_counter() - t0
    geometry = MatchGeometry(xy_yaw[:, :2], query_vp[:, :2], protocol.d_thresh_m)
    sd = SequenceDistances(seq_id=seq_id, n_frames=n, xy_yaw=xy_yaw, query_viewpoint=query_vp, dist=dist,
                           allowed=allowed, geometry=geometry, scan_s=np.nan, sets_in_pass=0,
                           mapping_s=np.nan, describe_s=np.nan, n_described=0, distance_s=distance_s,
                           maps_from_cache=False, stream=source)
    if prefilter is not None:
        from .matchers.prefilter import prefilter_match
        from .matchers.prefilter_kernel import warm_up

        warm_up()  # numba compiles on first call: not part of the matching time
        t1 = time.perf_counter()
        matches = prefilter_match(m, descriptor, query if query is not None else ref, ref, protocol.exclusion, geometry,
                                  prefilter, band)
        arrays, matching_s = query_arrays(sd, protocol, matches), time.perf_counter() - t1
    else:
        arrays, matching_s = match_sequence(sd, protocol, m, executor)
    check_window(seq_id, n, m)
    metrics = sequence_metrics(f"sequence {seq_id}", protocol, arrays)

    from . import __version__

    external = {"features": str(features), "poses": str(poses), "calib": None if calib is None else str(calib),
                "distance": distance, "shape": list(ref.shape), "query_features": query is not None,
                "streaming": stream, "executor": getattr(executor, "name", None) if stream else None,
                "prefilter": None if prefilter is None else {"k": prefilter, "band": band}, "pose_frame": frame}
    fields = {
        "config": config.to_dict(),
        "descriptor": file_digest(features) + ":" + descriptor.param_hash(),
        "matcher": m.param_hash() + ("" if prefilter is None else f":prefilter-k{prefilter}-band{band}"),
        "descriptor_code": plugin_code(type(descriptor)),
        "matcher_code": plugin_code(type(m)),
        "sequence_identities": {seq_id: "file-" + file_digest(poses, calib)},
        "lcdbench_version": __version__,
    }
    timings = {"matching_ms_total": 1e3 * (distance_s + matching_s)}
    return finish_run(
        resolved, {seq_id: {"arrays": arrays, "metrics": metrics, "n_frames": n}}, fields, timings, out,
        simulated=simulated, command=command,
        param_hash={"descriptor": fields["descriptor"], "matcher": m.param_hash()}, descriptor_conf={},
        matcher_conf=m.conf, matcher_resolved={seq_id: m.resolved()} if m.resolved() else {}, external=external,
    )
