"""The bench grid: descriptors x protocols x noise seeds, each cell a run folder.

Two phases: first every map set the grid needs is computed into the cache, one pass per
sequence for all viewpoint sets at once; then the cells (features, matching, metrics) run. A cell
is finished when its result.json exists, loads, and records the fingerprint this cell wants now
(runconfig.fingerprint_fields: config, weights hashes, plugin code, sequence identities,
version). A cell whose stored fingerprint differs is *stale* (other frames, retrained weights, an
edited plugin, another simulator version, ...): it is rerun into a folder of its own, `<folder>__fp<first 8 digits of the
fingerprint>`, so the old result is kept (with `replace_stale`, in place instead), and the
bench says which cells were stale and why. Failed cells are listed with their reasons in
`bench_failures.json` in the results folder.
result.json is written atomically and last, so a killed bench resumes with exactly the
unfinished cells.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import defaults, registry
from .errors import ConfigError, DataError, LcdError
from .executors import Executor
from .locks import claim
from .maps import MAP_INPUTS, MapSpec
from .runconfig import (RunConfig, default_run_dir, effective_rotations, fingerprint, fingerprint_diff,
                        fingerprint_fields, parse_frames, run_name)
from .pipeline import open_sequence, run, run_label
from .protocol import Protocol
from .result import Result
from .threads import one_blas_thread

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Cell:
    """One run of the grid: a descriptor under one protocol (with its noise seed)."""

    descriptor: str
    protocol: Protocol
    dataset: str
    matcher: str
    out_dir: str
    sequences: tuple[str, ...] = ()
    frames: int | str | None = None
    command: str | None = None
    descriptor_conf: tuple[tuple[str, Any], ...] = ()
    matcher_conf: tuple[tuple[str, Any], ...] = ()
    rotations: int = defaults.ROTATIONS
    mapper_conf: tuple[tuple[str, Any], ...] = ()

    @property
    def label(self) -> str:
        """Short name for progress and errors."""
        name = run_name(self.descriptor, self.protocol, self.matcher, self.rotations,
                        dict(self.mapper_conf).get("frame", defaults.MAP_FRAME))
        return name + (f" [{Path(self.out_dir).name.rsplit('__', 1)[-1]}]" if self.descriptor_conf or self.matcher_conf else "")

    def config(self) -> RunConfig:
        """The run configuration of this cell."""
        return RunConfig(descriptor=self.descriptor, protocol=self.protocol, dataset=self.dataset,
                         sequences=self.sequences, matcher=self.matcher, frames=self.frames,
                         descriptor_conf=dict(self.descriptor_conf), matcher_conf=dict(self.matcher_conf),
                         rotations=self.rotations, mapper_conf=dict(self.mapper_conf))


@dataclass(frozen=True)
class MapTask:
    """One pass over one sequence that caches every viewpoint set the grid needs from it."""

    dataset: str
    sequence: str
    frames: int | str | None
    spec: MapSpec
    protocols: tuple[Protocol, ...]
    mapper_conf: tuple[tuple[str, Any], ...] = ()
    #: per protocol (by position): the rotation counts K > 1 its cells search
    rotations: tuple[tuple[int, ...], ...] = ()

    @property
    def label(self) -> str:
        """Short name for progress and errors."""
        return f"maps {self.sequence}"


@dataclass
class BenchOutcome:
    """What a bench did: cells skipped as finished, run, and failed (label -> error)."""

    finished_before: list[str] = field(default_factory=list)
    ran: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    stale: dict[str, str] = field(default_factory=dict)
    #: label -> the run folder that holds (or should hold) the cell's current result
    folders: dict[str, str] = field(default_factory=dict)
    ran_folders: list[str] = field(default_factory=list)


def expand_descriptors(spec: str) -> list[str]:
    """`all` or a comma-separated list into descriptor names (validated against the registry)."""
    known = registry.names("descriptor")
    if spec == "all":
        return known
    names = [s.strip() for s in spec.split(",") if s.strip()]
    for n in names:
        registry.load("descriptor", n)
    if not names:
        raise ConfigError("no descriptors given")
    return names


def grid(
    descriptors: list[str], protocols: list[Protocol], seeds: int, out: str | Path,
    dataset: str = defaults.DATASET, matcher: str | list[str] = defaults.MATCHER,
    sequences: tuple[str, ...] = (), frames: int | str | None = None, command: str | None = None,
    descriptor_conf: dict[str, Any] | None = None, matcher_conf: dict[str, Any] | None = None,
    rotations: int | list[int] = defaults.ROTATIONS, map_frames: str | list[str] = defaults.MAP_FRAME,
) -> list[Cell]:
    """Every cell of the grid (descriptor x protocol x seed x matcher x rotation count x map
    frame) with its run folder under `out/<dataset>/`, named as `lcdbench run` names it.
    Protocols without noise (nothing for a seed to change) get one seed; a descriptor that is its
    own matcher (MapClosures) gets one cell, under the first matcher; a rotation-invariant
    descriptor searches no rotations, so its cells for every K are the K = 1 cell (listed once)."""
    ks = [rotations] if isinstance(rotations, int) else list(rotations)
    frames_of_map = [map_frames] if isinstance(map_frames, str) else list(map_frames)
    if seeds < 1:
        raise ConfigError(f"--seeds must be >= 1, got {seeds}")
    frames = parse_frames(frames)
    matchers = [matcher] if isinstance(matcher, str) else list(matcher)
    dconf = tuple(sorted((descriptor_conf or {}).items()))
    mconf = tuple(sorted((matcher_conf or {}).items()))
    cells = []
    for p in protocols:
        for k in range(seeds if p.is_noisy else 1):
            pk = p.with_seed(p.seed + k)
            for m in matchers:
                for d in descriptors:
                    if m != matchers[0] and getattr(registry.load("descriptor", d), "own_matcher", False):
                        continue  # its own matcher: the same numbers under every matcher, one cell
                    for fr in frames_of_map:
                        pconf = () if fr == defaults.MAP_FRAME else (("frame", fr),)
                        for k in dict.fromkeys(effective_rotations(d, k) for k in ks):
                            c = Cell(d, pk, dataset, m, "", sequences, frames, command, dconf, mconf, k, pconf)
                            folder = default_run_dir(c.config(), out)
                            cells.append(Cell(d, pk, dataset, m, str(folder), sequences, frames, command, dconf,
                                              mconf, k, pconf))
    return cells


def wanted_fingerprint(cell: Cell) -> tuple[str, dict[str, Any]]:
    """The fingerprint (and its fields) a finished run of this cell must record."""
    fields = fingerprint_fields(cell.config())
    return fingerprint(fields), fields


def staleness(cell: Cell) -> str | None:
    """None when the cell's folder holds a complete result with the wanted fingerprint; else
    why not ('missing', or which fingerprint fields differ)."""
    try:
        got = Result.load(cell.out_dir, arrays=False)
    except DataError:
        return "missing"
    if not (Path(cell.out_dir) / "arrays.npz").exists():
        return "missing"
    from .result import SCHEMA_VERSION

    if got.info.get("schema_version") != SCHEMA_VERSION:  # older results lack metrics added since
        return f"stale: schema_version {got.info.get('schema_version')} (now {SCHEMA_VERSION}: metrics added since)"
    want, fields = wanted_fingerprint(cell)
    if got.info.get("fingerprint") == want:
        return None
    diff = fingerprint_diff(got.info.get("fingerprint_fields") or {}, fields) if got.info.get("fingerprint_fields") else []
    return "stale: " + (", ".join(diff) if diff else "no fingerprint recorded")


def is_finished(cell: Cell) -> bool:
    """Whether the cell's run folder holds a complete, current result (see staleness)."""
    return staleness(cell) is None


def map_tasks(cells: list[Cell]) -> list[MapTask]:
    """The map passes the unfinished cells need: one per (map spec, sequence)."""
    by_key: dict[tuple, dict[str, tuple[Protocol, set[int]]]] = {}
    for c in cells:
        cls = registry.load("descriptor", c.descriptor)
        if not set(cls.inputs_for(dict(c.descriptor_conf))) & set(MAP_INPUTS):
            continue  # reads raw scans only: no local map
        spec = cls.map_spec
        seqs = c.config().resolved_sequences()
        for s in seqs:
            entry = by_key.setdefault((c.dataset, s, c.frames, spec, c.mapper_conf), {})
            _, ks = entry.setdefault(f"{c.protocol.name}@{c.protocol.seed}", (c.protocol, set()))
            if c.rotations > 1:
                ks.add(c.rotations)
    return [MapTask(d, s, f, spec, tuple(p for p, _ in ps.values()), mconf, tuple(tuple(sorted(k)) for _, k in ps.values()))
            for (d, s, f, spec, mconf), ps in by_key.items()]


def run_map_task(task: MapTask) -> str:
    """Compute and cache every viewpoint set of one sequence in one pass."""
    from .frames import pose_xy_yaw
    from .mapping.build import extract_view_maps
    seq = open_sequence(registry.create_dataset(task.dataset), task.sequence, task.frames)
    xy_yaw = pose_xy_yaw(seq.poses)
    viewpoints = {"ref": xy_yaw}
    rotations: dict[str, set[int]] = {}
    for j, p in enumerate(task.protocols):
        name = f"{p.name}@{p.seed}" if p.is_noisy else "ref"
        if p.is_noisy:
            viewpoints[name] = p.query_viewpoints(xy_yaw, seq.id)
        if j < len(task.rotations) and task.rotations[j]:
            rotations.setdefault(name, set()).update(task.rotations[j])
    with one_blas_thread():
        extract_view_maps(seq, viewpoints, task.spec, MAP_INPUTS, dict(task.mapper_conf) or None,
                          rotations={k: sorted(v) for k, v in rotations.items()} or None)
    return task.label


def run_cell(cell: Cell) -> str:
    """Run one cell unless it is already finished; a claim on its folder (shared by every
    worker that sees the folder) makes racing workers compute it once."""
    if is_finished(cell):
        return cell.out_dir
    with claim(cell.out_dir, lambda: is_finished(cell)) as mine:
        if not mine:
            log.info("cell %s was finished by another worker", cell.label)
            return cell.out_dir
        with run_label(cell.label):
            run(cell.config(), cell.out_dir, command=cell.command)
    return cell.out_dir


def own_folder(cell: Cell) -> Cell:
    """The cell redirected to the folder of its current fingerprint (for stale cells)."""
    import dataclasses

    want, _ = wanted_fingerprint(cell)
    return dataclasses.replace(cell, out_dir=f"{cell.out_dir}__fp{want[:8]}")


def run_grid(cells: list[Cell], executor: Executor, precompute_maps: bool = True,
             replace_stale: bool = False) -> BenchOutcome:
    """Run every unfinished cell on `executor`, with one progress bar over the grid; stale
    cells go to their own folder unless `replace_stale` (module docstring)."""
    from tqdm.auto import tqdm

    from .progress import enabled

    outcome = BenchOutcome()
    todo = []
    for c in cells:
        why = staleness(c)
        if why not in (None, "missing") and not replace_stale:
            c2 = own_folder(c)
            why2 = staleness(c2)
            outcome.folders[c.label] = c2.out_dir
            if why2 is None:
                outcome.finished_before.append(c2.label)
                continue
            outcome.stale[c.label] = f"{why} (kept; rerun into {Path(c2.out_dir).name})"
            log.warning("cell %s is %s: rerunning it into %s", c.label, why, c2.out_dir)
            todo.append(c2)
            continue
        outcome.folders[c.label] = c.out_dir
        if why is None:
            outcome.finished_before.append(c.label)
        else:
            todo.append(c)
            if why != "missing":
                outcome.stale[c.label] = f"{why} (replaced)"
                log.warning("cell %s is %s: rerunning it in place", c.label, why)
    if outcome.finished_before:
        log.info("%d of %d cells already finished", len(outcome.finished_before), len(cells))
    tasks: list[Any] = map_tasks(todo) if (precompute_maps and todo) else []
    bar = tqdm(total=len(tasks) + len(todo), initial=0, desc=f"bench ({len(outcome.finished_before)} done before)",
               unit="task", disable=not enabled(), dynamic_ncols=True)
    try:
        for task, res in executor.run(run_map_task, tasks):
            bar.update(1)
            if isinstance(res, BaseException):
                # Cells recompute missing maps themselves; a failed pass is logged, not fatal.
                log.warning("%s failed: %s", task.label, _one_line(res))
        for cell, res in executor.run(run_cell, todo):
            bar.update(1)
            if isinstance(res, BaseException):
                outcome.failed[cell.label] = _one_line(res)
                log.error("cell %s failed: %s", cell.label, _one_line(res))
            else:
                outcome.ran.append(cell.label)
                outcome.ran_folders.append(cell.out_dir)
    finally:
        bar.close()
    if outcome.failed and cells:
        _write_failures(cells, outcome)
    return outcome


def summary_rows(cells: list[Cell], outcome: BenchOutcome) -> list[list[Any]]:
    """One row per cell: label, status (before / now / failed), AP, strict R@100P, max F1
    (pooled over the cell's sequences) and the run folder."""
    import math

    from .metrics import metric_value

    rows = []
    ran = set(outcome.ran_folders)
    for c in cells:
        folder = outcome.folders.get(c.label, c.out_dir)
        status = "failed" if c.label in outcome.failed else "now" if folder in ran else "before"
        ap = strict = f1 = math.nan
        if status != "failed":
            try:
                m = Result.load(folder, arrays=False).metrics
                ap, f1 = metric_value(m, "average_precision"), metric_value(m, "max_f1")
                strict = (m.get("recall_at_100p") or {}).get("strict")
            except DataError:
                status = "missing"
        rows.append([c.label, status, ap, strict, f1, folder])
    return rows


def _write_failures(cells: list[Cell], outcome: BenchOutcome) -> None:
    from datetime import datetime, timezone

    from .storage import atomic_write_json

    root = Path(cells[0].out_dir).parent.parent
    atomic_write_json(root / "bench_failures.json", {
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "failed": [{"cell": label, "error": why} for label, why in outcome.failed.items()],
    })


def _one_line(e: BaseException) -> str:
    msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    return msg if isinstance(e, LcdError) else f"{type(e).__name__}: {msg}"
