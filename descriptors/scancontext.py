"""Scan Context (Kim and Kim, IROS 2018): a ring x sector grid of maximum heights around the sensor.

Features are the flattened (num_rings, num_sectors) matrix, row-major (ring-major). The distance
is the original's: one minus the mean cosine similarity of corresponding columns (sectors),
counting only columns non-empty in both, minimised over all circular column shifts, so a
rotation of the cloud about z does not change it. All pairs: every shift at once from the
columns' spectra (descriptors/shift_correlation.py, numba); `align` (distance and best shift):
for blocks of pairs as one matrix product of the queries' unit columns against every circularly
shifted reference.

Choices where the original leaves room:

- heights: the original adds the LiDAR mounting height (2.0 m in its code) to z so that ground
  returns are about >= 0, and an empty bin is 0. Here too (`lidar_height`, default 2.0), and
  bins are clipped at 0, so a bin whose highest point is below -lidar_height equals an empty one.
- points beyond `max_range` (horizontal distance) are dropped, as in the original C++ code.
- pairs with no column non-empty in both get distance 1.0 (zero similarity; the original
  divides by zero there).
- `ring_key_candidates` = k > 0: the ring key (mean height of each ring, rotation invariant) picks
  the k nearest references of each query (Euclidean); only they get the full distance, the others
  get MAX_DISTANCE (2.0, above any real distance, which lies in [0, 1] for heights >= 0).
  The original's further alignment by sector key, which restricts the shift search, is not done:
  every shift is searched.
- input (`input`): `scan` (default), the frame's own raw scan (every return) in the viewpoint
  frame, as the original is fed; or `points`, the occupied 0.5 m cells of the local map.
- range: `max_range: auto` follows the input: the original's 80 m on scans, the mapper's radius
  (30 m) on map cells, which hold nothing farther (with 80 m only the inner 8 of 20 rings
  would be filled). A number sets it outright.
- rotation invariant by construction (`rotation_invariant`), so a rotation search skips it.
"""

from __future__ import annotations

import logging
from typing import Any, ClassVar

import numpy as np

from lcdbench.descriptor import Descriptor
from lcdbench.errors import ConfigError, LcdError
from lcdbench.maps import CLOUD_INPUTS, MapBatch

logger = logging.getLogger(__name__)

#: The original's range on raw scans, metres.
SCAN_RANGE_M = 80.0


def auto_range(which: str) -> float:
    """`max_range: auto`: 80 m on raw scans, the mapper's radius on local-map cells."""
    from lcdbench.mapping import MAPPER_DEFAULTS

    return SCAN_RANGE_M if which == "scan" else float(MAPPER_DEFAULTS["radius_m"])


#: Distance given to references that ring-key pre-selection leaves out.
MAX_DISTANCE = 2.0
#: Size of each block's float32 arrays in the all-pairs distance, in bytes.
_CHUNK_BYTES = 16 * 2**20


class ScanContext(Descriptor):
    """Scan Context descriptor with its own shift-minimised column-cosine distance."""

    name: ClassVar[str] = "scancontext"
    inputs: ClassVar[tuple[str, ...]] = ("scan",)
    rotation_invariant: ClassVar[bool] = True
    default_conf: ClassVar[dict[str, Any]] = {
        "input": "scan",  # or "points" (local-map cells)
        "num_rings": 20,
        "num_sectors": 60,
        "max_range": "auto",  # metres, horizontal; auto: 80 on scans, the mapper radius on map cells
        "lidar_height": 2.0,  # metres added to z (the original's LIDAR_HEIGHT)
        "ring_key_candidates": 0,  # 0 = off; k > 0: full distance only for the k ring-key nearest
    }
    param_docs: ClassVar[dict[str, str]] = {
        "input": "point cloud read: 'scan' (the frame's raw scan) or 'points' (the local map's occupied cells)",
        "num_rings": "radial bins, equal widths from 0 to max_range",
        "num_sectors": "azimuth bins over the full 360 degrees (the shift search steps by one)",
        "max_range": "horizontal range kept (metres); 'auto': 80 on scans, the mapper's radius on map cells",
        "lidar_height": "added to z before taking bin maxima, bins clipped at 0 (metres)",
        "ring_key_candidates": "0 = off; k > 0: only the k ring-key nearest references get the full distance",
    }

    def _init(self, conf: dict[str, Any]) -> None:
        for key in ("num_rings", "num_sectors"):
            self._int_param(key)
        self._int_param("ring_key_candidates", 0)
        if conf["input"] not in CLOUD_INPUTS:
            raise ConfigError(f"descriptor {self.name!r}: input must be one of {list(CLOUD_INPUTS)}, got {conf['input']!r}")
        self.max_range = auto_range(conf["input"]) if conf["max_range"] == "auto" else conf["max_range"]
        for key in ("max_range", "lidar_height"):
            try:
                v = float(conf[key] if key != "max_range" else self.max_range)
            except (TypeError, ValueError):
                raise ConfigError(f"descriptor {self.name!r}: {key} must be a number, got {conf[key]!r}") from None
            if not np.isfinite(v) or (key == "max_range" and v <= 0):
                raise ConfigError(f"descriptor {self.name!r}: bad {key} {conf[key]!r}")
        self.max_range = float(self.max_range)
        self.shape = (int(conf["num_rings"]), int(conf["num_sectors"]))

    @classmethod
    def inputs_for(cls, conf: dict[str, Any]) -> tuple[str, ...]:
        """The one input named by `input`: the raw `scan` or the map's `points`."""
        return (str(conf.get("input", cls.default_conf["input"])),)

    # ---- features -------------------------------------------------------------------------

    def context(self, points: np.ndarray) -> np.ndarray:
        """Scan Context (num_rings, num_sectors) float32 of one cloud (m, >=3), sensor frame."""
        offsets = np.array([0, len(points)], np.int64)
        return self._contexts(np.asarray(points)[:, :3], offsets)[0]

    def _contexts(self, points: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        nr, ns = self.shape
        n = len(offsets) - 1
        out = np.zeros(n * nr * ns, np.float32)
        if len(points) == 0:
            return out.reshape(n, nr, ns)
        frame = np.repeat(np.arange(n), np.diff(offsets))
        p = points.astype(np.float64, copy=False)
        keep = np.isfinite(p).all(1)
        if not keep.all():
            logger.debug("scancontext: %d non-finite points dropped", int((~keep).sum()))
        x, y, z = p[keep, 0], p[keep, 1], p[keep, 2]
        frame = frame[keep]
        r = np.hypot(x, y)
        keep = r <= self.max_range
        x, y, z, r, frame = x[keep], y[keep], z[keep], r[keep], frame[keep]
        theta = np.mod(np.arctan2(y, x), 2 * np.pi)  # [0, 2 pi), counter-clockwise from x
        ring = np.minimum((r * (nr / self.max_range)).astype(np.int64), nr - 1)
        sector = np.minimum((theta * (ns / (2 * np.pi))).astype(np.int64), ns - 1)
        height = np.maximum(z + float(self.conf["lidar_height"]), 0.0).astype(np.float32)
        np.maximum.at(out, (frame * nr + ring) * ns + sector, height)
        return out.reshape(n, nr, ns)

    def _describe(self, maps: MapBatch) -> np.ndarray:
        which = self.inputs[0]
        cloud, offsets = (maps.points, maps.points_offsets) if which == "points" else (maps.scan, maps.scan_offsets)
        sc = self._contexts(np.asarray(cloud)[:, :3], np.asarray(offsets, np.int64))
        return sc.reshape(len(sc), -1)

    # ---- distance -------------------------------------------------------------------------

    def _unpack(self, feats: np.ndarray) -> np.ndarray:
        nr, ns = self.shape
        if feats.shape[1] != nr * ns:
            raise LcdError(
                f"descriptor {self.name!r}: features have {feats.shape[1]} values, expected {nr}x{ns}={nr * ns}"
            )
        return feats.reshape(len(feats), nr, ns).astype(np.float64)

    def _columns(self, feats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unit-norm columns (n, rings, sectors) float32 (empty columns stay 0) and the
        non-empty-column mask (n, sectors) float32."""
        sc = self._unpack(feats)
        norm = np.linalg.norm(sc, axis=1, keepdims=True)
        unit = np.divide(sc, norm, out=np.zeros_like(sc), where=norm > 0)
        return unit.astype(np.float32), (norm[:, 0, :] > 0).astype(np.float32)

    def _blocks(self, nq: int, nr: int) -> tuple[int, int]:
        """Query and reference block sizes that keep each block's arrays near _CHUNK_BYTES."""
        nr_, ns = self.shape
        rb = max(1, min(nr, _CHUNK_BYTES // (ns * nr_ * ns * 4)))
        qb = max(1, min(nq, _CHUNK_BYTES // (ns * rb * 4)))
        return qb, rb

    def _rolled(self, r: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray | None]:
        """Every circular shift of the references: columns (shifts * nr, rings * sectors) and,
        unless all columns are non-empty, masks (shifts * nr, sectors)."""
        nr_, ns = self.shape
        ru, rm = r
        roll = (np.arange(ns)[None, :] - np.arange(ns)[:, None]) % ns  # [shift, column] -> ref column
        cols = ru[:, :, roll].transpose(2, 0, 1, 3).reshape(ns * len(ru), nr_ * ns)
        masks = None if rm.all() else rm[:, roll].transpose(1, 0, 2).reshape(ns * len(ru), ns)
        return cols, masks

    def _shift_similarity(self, q: tuple[np.ndarray, np.ndarray], rolled: tuple[np.ndarray, np.ndarray | None]) -> np.ndarray:
        """Mean column cosine (nq, shifts, nr) of each query vs np.roll(ref, shift, axis=sectors).

        One matrix product against every rolled reference (large inner dimension, so BLAS runs
        near peak), and, where some column is empty, one for the counts of common columns.
        """
        ns = self.shape[1]
        (qu, qm), (cols, masks) = q, rolled
        nq, nr = len(qu), len(cols) // ns
        if masks is None and qm.all():
            return ((qu.reshape(nq, -1) * np.float32(1.0 / ns)) @ cols.T).reshape(nq, ns, nr)
        sim = (qu.reshape(nq, -1) @ cols.T).reshape(nq, ns, nr)
        count = (qm @ (masks if masks is not None else np.ones_like(cols[:, :ns])).T).reshape(nq, ns, nr)
        sim /= np.maximum(count, 1.0)  # no common column: the sum is 0 too, similarity 0
        return sim

    def _blockwise(self, query: np.ndarray, ref: np.ndarray, want_shift: bool) -> tuple[np.ndarray, np.ndarray]:
        """Distance (nq, nr) and, if asked, best shift (nq, nr) (else an empty array)."""
        nq, nr = len(query), len(ref)
        dist = np.empty((nq, nr), np.float64)
        shift = np.empty((nq, nr) if want_shift else (0, 0), np.int64)
        if nq == 0 or nr == 0:
            return dist, shift
        qc, rc = self._columns(query), self._columns(ref)
        qb, rb = self._blocks(nq, nr)
        for b0 in range(0, nr, rb):
            b1 = min(nr, b0 + rb)
            rolled = self._rolled((rc[0][b0:b1], rc[1][b0:b1]))
            for a0 in range(0, nq, qb):
                a1 = min(nq, a0 + qb)
                sim = self._shift_similarity((qc[0][a0:a1], qc[1][a0:a1]), rolled)
                if not want_shift:
                    best = sim.max(axis=1)
                else:
                    s = sim.argmax(axis=1)
                    shift[a0:a1, b0:b1] = s
                    best = np.take_along_axis(sim, s[:, None, :], axis=1)[:, 0, :]
                dist[a0:a1, b0:b1] = 1.0 - best
        np.clip(dist, 0.0, None, out=dist)
        return dist, shift

    def align(self, query: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance (nq, nr) and best column shift (nq, nr) int of every pair of features.

        Shift s means query column c matches reference column (c - s) mod num_sectors, i.e.
        query ~ np.roll(ref, s, axis=1) as (rings, sectors) matrices: the query cloud is the
        reference cloud turned by about s * 360 / num_sectors degrees counter-clockwise about z.
        """
        return self._blockwise(np.asarray(query), np.asarray(ref), want_shift=True)

    def ring_keys(self, feats: np.ndarray) -> np.ndarray:
        """Ring key (n, num_rings): mean height of each ring, invariant to rotation about z."""
        return self._unpack(feats).mean(axis=2)

    def _all_pairs(self, query: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """Distance (nq, nr) of every pair over every shift: the best correlation of all pairs
        from their spectra (shift_correlation.py), divided by the common columns. Where one side
        has no empty column the count of common columns is the other side's count at every
        shift; only pairs where both have empty columns need the count per shift, and take the
        direct product (_blockwise)."""
        from .shift_correlation import max_correlation

        nq, nr = len(query), len(ref)
        if nq == 0 or nr == 0:
            return np.empty((nq, nr), np.float64)
        (qu, qm), (ru, rm) = self._columns(query), self._columns(ref)
        q_full, r_full = qm.all(axis=1), rm.all(axis=1)
        common = np.where(q_full[:, None], rm.sum(axis=1)[None, :], qm.sum(axis=1)[:, None])
        dist = 1.0 - max_correlation(qu, ru).astype(np.float64) / np.maximum(common, 1.0)
        np.clip(dist, 0.0, None, out=dist)
        iq, ir = np.flatnonzero(~q_full), np.flatnonzero(~r_full)
        if len(iq) and len(ir):
            dist[np.ix_(iq, ir)] = self._blockwise(query[iq], ref[ir], want_shift=False)[0]
        return dist

    def _distance(self, query: np.ndarray, ref: np.ndarray) -> np.ndarray:
        k = int(self.conf["ring_key_candidates"])
        nq, nr = len(query), len(ref)
        if k == 0 or k >= nr or nq == 0:
            return self._all_pairs(query, ref)
        qk, rk = self.ring_keys(query), self.ring_keys(ref)
        dk = (qk * qk).sum(1)[:, None] + (rk * rk).sum(1)[None, :] - 2.0 * qk @ rk.T
        cand = np.argpartition(dk, k - 1, axis=1)[:, :k]  # (nq, k)
        ns = self.shape[1]
        (qu, qm), (ru, rm) = self._columns(query), self._columns(ref)
        qf, rf = np.fft.rfft(qu, axis=2), np.fft.rfft(ru, axis=2)  # (n, rings, F)
        qmf, rmf = np.fft.rfft(qm, axis=1), np.fft.rfft(rm, axis=1)
        dist = np.full((nq, nr), MAX_DISTANCE)
        rows = max(1, _CHUNK_BYTES // (k * qf[0].nbytes))
        for a0 in range(0, nq, rows):
            a1 = min(nq, a0 + rows)
            qi = np.repeat(np.arange(a0, a1), k)
            rj = cand[a0:a1].ravel()
            # circular cross-correlation over sectors: [s] = sum_c q[c] r[c - s]
            total = np.fft.irfft(np.einsum("prf,prf->pf", qf[qi], rf[rj].conj()), n=ns, axis=1)
            count = np.rint(np.fft.irfft(qmf[qi] * rmf[rj].conj(), n=ns, axis=1))
            sim = total / np.maximum(count, 1.0)
            dist[qi, rj] = np.clip(1.0 - sim.max(axis=1), 0.0, None)
        return dist
