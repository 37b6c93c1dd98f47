"""`lcdbench score --matches`: the output of a whole loop-closure system computed elsewhere (STD,
BTC, a C++ SLAM back end), scored under lcdbench's protocols and metrics.

The file gives, per query frame, the reference the system matched and its score (higher = more
confident; `lower_is_better` for a distance). Two layouts, by frame index or by timestamp:

- CSV with a header naming the columns `query,ref,score` (frame indices, 0-based in the order
  of the poses file) or `query_time,ref_time,score` (seconds, the poses' clock); other columns
  are ignored.
- NPZ with arrays `query`, `ref`, `score` or `query_time`, `ref_time`, `score` (no pickles);
  by frame index optionally `top_refs` (rows, K): the system's ranked references per row, best
  first (column 0 = `ref`), -1 padded, for Recall@N (without it Recall@N is NaN).

A reference of -1 (or an empty field; NaN for a time) means "no match"; that is allowed only for
queries the protocol gives no candidate (the first frames of a revisit sequence). Every query
with a candidate must be listed once, matched to one of its candidates (for revisit protocols an
earlier frame outside the exclusion window): a system that finds nothing for a query should give
its best candidate with a low score (-inf is allowed), so that strict recall counts the query.
Unknown frames, duplicate queries, missing queries and references the protocol does not allow
are one-line DataErrors naming the file and the rows. Timestamps are matched to the nearest
frame time (TUM poses carry them; KITTI poses take `times`, or `times.txt` beside the poses),
within `time_tol` seconds (default a quarter of the median frame interval).

Under a noisy viewpoint protocol query i is frame i seen from the protocol's perturbed viewpoint
(`lcdbench.protocol`, seeded), so the system must have been run on those queries. Correctness,
ground truth and metrics are the pipeline's (`pipeline.query_arrays`, `pipeline.finish_run`),
and the run is saved like `lcdbench run`'s with descriptor `external:<name>` and matcher
`external`, so `lcdbench report` shows it beside ordinary runs.
"""

from __future__ import annotations

import csv
import logging
import zipfile
from pathlib import Path

import numpy as np

from .errors import ConfigError, DataError
from .protocol import Protocol
from .result import Result

log = logging.getLogger(__name__)

#: The matcher name recorded for runs scored from a system's matches.
MATCHER = "external"
#: Column / array names of the two layouts: (query, ref, score).
INDEX_KEYS = ("query", "ref", "score")
TIME_KEYS = ("query_time", "ref_time", "score")


def _rows(values: list[int] | np.ndarray, limit: int = 5) -> str:
    vals = [str(v) for v in list(values)[:limit]]
    return ", ".join(vals) + (", ..." if len(values) > limit else "")


def _number(path: Path, text: str, line: int, column: str) -> float:
    text = text.strip()
    if text == "":
        return float("nan")
    try:
        return float(text)
    except ValueError:
        raise DataError(f"{path}:{line}: column {column!r} is not a number: {text!r}") from None


def read_matches_file(path: str | Path) -> tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """(layout "index" or "time", query, ref, score, source rows, top_refs or None) of a CSV or
    NPZ matches file, as float64 arrays (NaN for an empty field); rows are the CSV's line numbers
    (NPZ: indices); top_refs (rows, K) only from an NPZ by frame index."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: matches file not found")
    if path.suffix.lower() == ".npz":
        try:
            with np.load(path, allow_pickle=False) as data:
                files = set(data.files)
                keys = INDEX_KEYS if {"query", "ref"} <= files else TIME_KEYS
                if not set(keys) <= files:
                    raise DataError(f"{path}: .npz needs arrays {', '.join(INDEX_KEYS)} or {', '.join(TIME_KEYS)} "
                                    f"(has: {', '.join(sorted(files)) or 'none'})")
                arrays = [np.asarray(data[k]) for k in keys]
                top = np.asarray(data["top_refs"]) if "top_refs" in files else None
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
            raise DataError(f"{path}: cannot read matches ({e})") from None
        for k, a in zip(keys, arrays):
            if a.ndim != 1 or not (np.issubdtype(a.dtype, np.number) or a.dtype == bool):
                raise DataError(f"{path}: array {k!r} must be a 1-d numeric array, got shape {a.shape} dtype {a.dtype}")
        if len({len(a) for a in arrays}) != 1:
            raise DataError(f"{path}: arrays {', '.join(keys)} differ in length ({', '.join(str(len(a)) for a in arrays)})")
        q, r, s = (a.astype(np.float64) for a in arrays)
        if top is not None and (keys != INDEX_KEYS or top.ndim != 2 or len(top) != len(q) or top.shape[1] < 1
                                or not np.issubdtype(top.dtype, np.integer)):
            raise DataError(f"{path}: top_refs must be an integer array (rows, K >= 1) beside query/ref/score by "
                            f"frame index, got shape {top.shape} dtype {top.dtype}")
        return ("index" if keys == INDEX_KEYS else "time"), q, r, s, np.arange(len(q)), top
    try:
        with path.open(newline="") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if header is None:
                raise DataError(f"{path}: empty matches file (a header {','.join(INDEX_KEYS)} or "
                                f"{','.join(TIME_KEYS)} and one row a query)")
            names = [h.strip() for h in header]
            keys = INDEX_KEYS if {"query", "ref"} <= set(names) else TIME_KEYS
            missing = [k for k in keys if k not in names]
            if missing:
                raise DataError(f"{path}: header needs columns {','.join(INDEX_KEYS)} or {','.join(TIME_KEYS)} "
                                f"(has: {','.join(names)})")
            cols = [names.index(k) for k in keys]
            vals: list[list[float]] = []
            lines: list[int] = []
            for row in reader:
                if not row or all(not c.strip() for c in row):
                    continue
                line = reader.line_num
                if len(row) < len(names):
                    raise DataError(f"{path}:{line}: {len(row)} fields, the header has {len(names)}")
                vals.append([_number(path, row[c], line, k) for c, k in zip(cols, keys)])
                lines.append(line)
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise DataError(f"{path}: cannot read matches ({e})") from None
    a = np.array(vals, np.float64).reshape(-1, 3)
    return ("index" if keys == INDEX_KEYS else "time"), a[:, 0], a[:, 1], a[:, 2], np.array(lines, np.int64), None


def _frames_of_times(path: Path, t: np.ndarray, times: np.ndarray, tol: float, what: str,
                     rows: np.ndarray) -> np.ndarray:
    """Frame index of the nearest frame time of each time (NaN: -1); a time farther than `tol`
    from every frame is a DataError."""
    out = np.full(len(t), -1, np.int64)
    ok = np.flatnonzero(np.isfinite(t))
    if len(ok):
        near = np.abs(t[ok, None] - times[None, :]).argmin(axis=1) if len(times) * len(ok) <= 2**22 else \
            np.array([int(np.abs(times - v).argmin()) for v in t[ok]], np.int64)
        bad = np.abs(t[ok] - times[near]) > tol
        if bad.any():
            raise DataError(f"{path}: {int(bad.sum())} {what} time(s) match no frame within {tol:g} s: row(s) "
                            f"{_rows(rows[ok][bad])}, first {t[ok][bad][0]:.6f}")
        out[ok] = near
    return out


def load_matches(path: str | Path, protocol: Protocol, n: int, times: np.ndarray | None = None,
                 time_tol: float | None = None, lower_is_better: bool = False
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Per query frame (n,) the matched reference (-1: none), the score (higher = more
    confident; -inf where no match) and the ranked references (n, K) or None of a matches file,
    checked against the protocol's candidates (module docstring)."""
    path = Path(path)
    layout, q, r, s, rows, top_in = read_matches_file(path)
    if layout == "time":
        if times is None:
            raise ConfigError(f"{path}: matches by timestamp need frame times: TUM poses, or --times FILE "
                              "(or times.txt beside KITTI poses)")
        if time_tol is None:
            gaps = np.diff(np.sort(times))
            time_tol = 0.25 * float(np.median(gaps)) if len(gaps) else 0.0
        if not np.isfinite(q).all():
            raise DataError(f"{path}: query times missing in row(s) {_rows(rows[~np.isfinite(q)])}")
        qi = _frames_of_times(path, q, times, time_tol, "query", rows)
        ri = _frames_of_times(path, r, times, time_tol, "ref", rows)
    else:
        for name, a, allow_none in (("query", q, False), ("ref", r, True)):
            fin = np.isfinite(a)
            if not allow_none and not fin.all():
                raise DataError(f"{path}: {name} missing in row(s) {_rows(rows[~fin])}")
            whole = ~fin | (a == np.round(a))
            if not whole.all():
                raise DataError(f"{path}: {name} must be frame indices (integers), row(s) {_rows(rows[~whole])}")
            none = ~fin | (a == -1) if allow_none else np.zeros(len(a), bool)
            out = ~none & ((a < 0) | (a >= n))
            if out.any():
                raise DataError(f"{path}: {int(out.sum())} unknown {name} frame(s) (the poses have frames 0..{n - 1}): "
                                f"row(s) {_rows(rows[out])}, first {int(a[out][0])}")
        qi = q.astype(np.int64)
        ri = np.where(np.isfinite(r), r, -1).astype(np.int64)
    if np.isnan(s).any():
        raise DataError(f"{path}: score missing or NaN in row(s) {_rows(rows[np.isnan(s)])}")
    uniq, first, counts = np.unique(qi, return_index=True, return_counts=True)
    if (counts > 1).any():
        dup = uniq[counts > 1]
        raise DataError(f"{path}: {len(dup)} query frame(s) listed more than once: frame(s) {_rows(dup)}")
    pred_ref = np.full(n, -1, np.int64)
    score = np.full(n, -np.inf)
    pred_ref[qi] = ri
    score[qi] = -s if lower_is_better else s
    row_of = np.full(n, -1, np.int64)
    row_of[qi] = rows
    allowed = protocol.candidates(n)
    has_candidate = np.ones(n, bool) if allowed is None else allowed.any(axis=1)
    listed = np.zeros(n, bool)
    listed[qi] = True
    missing = np.flatnonzero(has_candidate & (~listed | (pred_ref < 0)))
    if len(missing):
        raise DataError(f"{path}: {len(missing)} query frame(s) with candidates under protocol {protocol.name} have no "
                        f"match: frame(s) {_rows(missing)} (list every such query with its best candidate; a low "
                        "score, even -inf, rejects it)")
    matched = np.flatnonzero(pred_ref >= 0)
    if allowed is not None:
        bad = matched[~allowed[matched, pred_ref[matched]]]
        if len(bad):
            why = (f"an earlier frame more than {protocol.exclusion_frames} frames back" if protocol.mode == "revisit"
                   else "a reference the protocol allows")
            raise DataError(f"{path}: {len(bad)} match(es) outside the candidates of protocol {protocol.name} "
                            f"({why}): row(s) {_rows(row_of[bad])}, first query {bad[0]} -> ref {pred_ref[bad[0]]}")
    score[pred_ref < 0] = -np.inf
    top = None
    if top_in is not None:
        top = np.full((n, top_in.shape[1]), -1, np.int64)
        top[qi] = top_in
        first = np.flatnonzero(top[:, 0] != pred_ref)
        if len(first):
            raise DataError(f"{path}: top_refs[:, 0] differs from ref for query frame(s) {_rows(first)}")
        qq, kk = np.nonzero(top >= 0)
        bad = (top[qq, kk] >= n) | (top < -1).any(axis=1)[qq]
        if allowed is not None:
            bad |= ~allowed[qq, np.minimum(top[qq, kk], n - 1)]
        if bad.any() or (top < -1).any():
            at = np.unique(np.concatenate([qq[bad], np.flatnonzero((top < -1).any(axis=1))]))
            raise DataError(f"{path}: top_refs hold unknown frames or references the protocol does not allow for "
                            f"query frame(s) {_rows(at)}")
    return pred_ref, score, top


def score_matches(matches: str | Path, poses: str | Path, protocol: Protocol, out_dir: str | Path | None = None,
                  calib: str | Path | None = None, times: str | Path | None = None, time_tol: float | None = None,
                  lower_is_better: bool = False, name: str | None = None, sequence: str | None = None,
                  simulated: bool = False, command: str | None = None, frame: str = "auto",
                  overwrite: bool = True) -> Result:
    """Score a system's matches under a protocol; save and return the Result (default folder
    `results/file-<poses>/external-<name>__<protocol>__external__...`). Every input is checked
    before anything is written."""
    from . import __version__
    from .datasets.kitti import read_times
    from .frames import pose_xy_yaw
    from .hashing import file_digest
    from .matcher import Matches, MatchGeometry
    from .pipeline import SequenceDistances, check_measurable, finish_run, query_arrays, sequence_metrics
    from .score import external_run, load_trajectory

    matches, poses = Path(matches), Path(poses)
    traj = load_trajectory(poses, calib, frame)
    n = len(traj)
    frame_times = traj.times
    times_path = Path(times) if times is not None else None
    if times_path is None and frame_times is None and (poses.parent / "times.txt").is_file():
        times_path = poses.parent / "times.txt"
    if times_path is not None:
        frame_times = read_times(times_path)
        if len(frame_times) != n:
            raise DataError(f"{times_path}: {len(frame_times)} times but {poses} has {n} poses")
    if time_tol is not None and not (np.isfinite(time_tol) and time_tol >= 0):
        raise ConfigError(f"--time-tol must be a number of seconds >= 0, got {time_tol!r}")
    xy_yaw = pose_xy_yaw(traj.poses)
    seq_id = sequence or poses.stem
    check_measurable(seq_id, n, xy_yaw, protocol)
    pred_ref, score, top = load_matches(matches, protocol, n, frame_times, time_tol, lower_is_better)

    resolved, out = external_run(f"external:{name or matches.stem}", protocol, poses, seq_id, MATCHER, {}, out_dir,
                                 overwrite)
    config = resolved.config
    query_vp = protocol.query_viewpoints(xy_yaw, seq_id) if protocol.is_noisy else xy_yaw
    geometry = MatchGeometry(xy_yaw[:, :2], query_vp[:, :2], protocol.d_thresh_m)
    sd = SequenceDistances(seq_id=seq_id, n_frames=n, xy_yaw=xy_yaw, query_viewpoint=query_vp,
                           dist=np.zeros((0, 0), np.float32), allowed=None, geometry=geometry, scan_s=np.nan,
                           sets_in_pass=0, mapping_s=np.nan, describe_s=np.nan, n_described=0, distance_s=0.0,
                           maps_from_cache=False)
    found = Matches(pred_ref, score)
    if top is not None:
        found.top_refs = top
    arrays = query_arrays(sd, protocol, found)
    metrics = sequence_metrics(f"sequence {seq_id}", protocol, arrays)
    matches_hash = file_digest(matches)
    external = {"matches": str(matches), "poses": str(poses), "calib": None if calib is None else str(calib),
                "times": None if times_path is None else str(times_path), "time_tol": time_tol,
                "lower_is_better": lower_is_better, "pose_frame": frame, "n_listed": int((pred_ref >= 0).sum())}
    fields = {
        "config": config.to_dict(),
        "descriptor": "matches-" + matches_hash + (":lower" if lower_is_better else ""),
        "matcher": MATCHER,
        "sequence_identities": {seq_id: "file-" + file_digest(poses, calib, times_path)},
        "lcdbench_version": __version__,
    }
    return finish_run(
        resolved, {seq_id: {"arrays": arrays, "metrics": metrics, "n_frames": n}}, fields,
        {"matching_ms_total": None}, out, simulated=simulated, command=command,
        param_hash={"descriptor": fields["descriptor"], "matcher": MATCHER}, descriptor_conf={}, matcher_conf={},
        matcher_resolved={}, external=external,
    )
