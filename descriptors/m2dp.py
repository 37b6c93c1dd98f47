"""M2DP (He, Wang and Zhang, IROS 2016): multiview 2D projection signature of a point cloud.

Follows the authors' MATLAB code (M2DP.m and CountVote2D.c):

1. centre the cloud on its mean and rotate it onto its principal axes (x = 1st PC, y = 2nd);
2. for p x q planes (azimuths linspace(-pi/2, pi/2, p), elevations linspace(0, pi/2, q)) with
   normal n, project onto px = e_x - (e_x . n) n and py = n x px (not normalised, as in the
   original) and count the points in t x l polar bins: t angle bins over [-pi, pi], l radial
   bins with edges linspace(0, sqrt(maxRho), l + 1) ** 2, maxRho the largest distance of a point
   to the centroid; counts are divided by the number of points;
3. the signature matrix A (p*q, t*l), rows ordered azimuth-major, columns radius-major
   (r * t + angle), is reduced to its first left and right singular vectors [u1; v1].

Two sign choices the original leaves to MATLAB (and which decide whether the descriptor is
really rotation invariant) are made explicit here:

- principal axes (`sign_rule`):
  - `skew` (default): the 1st and 2nd axes point so that the third moment (skew) of the points
    along them is >= 0, and the 3rd axis is their cross product (a proper rotation). Invariant
    to any rotation of the cloud, but the skew of a real scan is a small difference of large
    sums, so two scans of one place seen from opposite directions can get opposite signs.
  - `pca`: the original's, MATLAB's `pca` convention: each axis' largest coefficient (in
    absolute value) is positive; the 3rd axis too (the frame may be a reflection). The signs
    then depend on the cloud's orientation in the sensor frame (not rotation invariant: a
    heading change of about 90 degrees or more can flip an axis).
  On the real KITTI 00 scans (tests/test_m2dp.py::test_sign_rules_on_real_scans_turned_about_z):
  scan 94 against scan 95 (0.5 m on) turned by 180 degrees, i.e. the place seen in the reverse
  direction, is at distance 0.002 under `skew` (as unturned) and 0.186 under `pca`, beyond the
  other place, scan 198 (0.043). Over 24 headings (15 degree steps) of 95, 198 and 199, `skew`
  keeps 95 the nearest at all 24, `pca` at 12. On SIMULATED sequence 10 (simulator sim-10, 500
  frames, revisits in the opposite direction; `lcdbench run --descriptor m2dp --protocol revisit
  --sequence 10 --matcher nearest --set sign_rule=RULE`, raw scans): `skew` AP 0.794, ROC AUC
  0.906, 103 of the 124 revisiting frames matched correctly; `pca` AP 0.024, AUC 0.456, 10 of
  124. No real reverse-direction revisit is among the real scans at hand, so the claim that
  `skew` fails on one was not reproduced here; `skew` stays the default.
- singular vectors: [u1; v1] and [-u1; -v1] are equally valid; A >= 0, so the sign with
  sum(u1) + sum(v1) >= 0 is taken (the all-non-negative Perron vector for a connected A).

Frames with fewer than 3 finite points get the zero vector (distance 2 to any real signature,
whose halves are unit vectors). The distance is the default squared Euclidean.

Input (`input`): `scan` (default), the frame's own raw scan (every return) in the viewpoint
frame, as the original is fed; or `points`, the occupied 0.5 m cells of the local map.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from lcdbench.threads import one_blas_thread
from lcdbench.descriptor import Descriptor
from lcdbench.errors import ConfigError
from lcdbench.maps import CLOUD_INPUTS, MapBatch

#: Points projected at once (bounds the (chunk, planes) temporaries).
_POINT_CHUNK = 2048


class M2DP(Descriptor):
    """M2DP global descriptor: (p*q + t*l)-d, 192 with the paper's 4 x 16 planes and 16 x 8 bins."""

    name: ClassVar[str] = "m2dp"
    inputs: ClassVar[tuple[str, ...]] = ("scan",)
    rotation_invariant: ClassVar[bool] = True
    default_conf: ClassVar[dict[str, Any]] = {
        "input": "scan",  # or "points" (local-map cells)
        "sign_rule": "skew",  # principal-axis signs: "skew" or "pca" (the original's; module doc)
        "num_azimuths": 4,  # p
        "num_elevations": 16,  # q
        "num_angle_bins": 16,  # t
        "num_radius_bins": 8,  # l
    }
    param_docs: ClassVar[dict[str, str]] = {
        "input": "point cloud read: 'scan' (the frame's raw scan) or 'points' (the local map's occupied cells)",
        "sign_rule": "principal-axis signs: 'skew' (rotation invariant) or 'pca' (the original's MATLAB convention)",
        "num_azimuths": "p: projection-plane azimuths over [-pi/2, pi/2]",
        "num_elevations": "q: projection-plane elevations over [0, pi/2]",
        "num_angle_bins": "t: polar angle bins over [-pi, pi] in each plane",
        "num_radius_bins": "l: polar radius bins in each plane, squared-spaced edges up to the farthest point",
    }

    def _init(self, conf: dict[str, Any]) -> None:
        if conf["input"] not in CLOUD_INPUTS:
            raise ConfigError(f"descriptor {self.name!r}: input must be one of {list(CLOUD_INPUTS)}, got {conf['input']!r}")
        if conf["sign_rule"] not in SIGN_RULES:
            raise ConfigError(f"descriptor {self.name!r}: sign_rule must be one of {list(SIGN_RULES)}, got {conf['sign_rule']!r}")
        for key, v in conf.items():
            if key in ("input", "sign_rule"):
                continue
            self._int_param(key)
        azimuths = np.linspace(-np.pi / 2, np.pi / 2, int(conf["num_azimuths"]))
        elevations = np.linspace(0.0, np.pi / 2, int(conf["num_elevations"]))
        az, el = np.meshgrid(azimuths, elevations, indexing="ij")  # azimuth-major rows
        normal = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(-1, 3)
        px = np.array([1.0, 0.0, 0.0]) - normal[:, :1] * normal
        py = np.cross(normal, px)
        #: (3, 2 * planes): columns [px of every plane, py of every plane]
        self._axes = np.concatenate([px, py]).T.copy()
        self.dim = len(normal) + int(conf["num_angle_bins"]) * int(conf["num_radius_bins"])

    def signature_matrix(self, points: np.ndarray) -> np.ndarray:
        """The signature matrix A (planes, t*l) float64 of one cloud (m, >=3); zeros if m < 3."""
        t, l = int(self.conf["num_angle_bins"]), int(self.conf["num_radius_bins"])
        planes = self._axes.shape[1] // 2
        p = np.asarray(points, np.float64)[:, :3]
        p = p[np.isfinite(p).all(1)]
        m = len(p)
        if m < 3:
            return np.zeros((planes, t * l))
        data = _principal_frame(p, self.conf["sign_rule"])
        max_rho = float(np.sqrt((data * data).sum(1).max()))
        data = data.astype(np.float32)
        axes = self._axes.astype(np.float32)
        counts = np.zeros(planes * t * l, np.int64)
        plane_base = (np.arange(planes, dtype=np.int32) * (t * l))[None, :]
        to_angle = np.float32(t / (2 * np.pi))
        # radial edges (i / l * sqrt(maxRho)) ** 2, so bin = floor(l * sqrt(rho / maxRho))
        to_radius = np.float32(l / np.sqrt(max_rho)) if max_rho > 0 else np.float32(0)
        # float32 and small chunks (cache-sized temporaries): ~10x faster than float64; binning
        # differs from double precision only for points within rounding of a bin edge
        for a in range(0, m, _POINT_CHUNK):
            xy = data[a : a + _POINT_CHUNK] @ axes
            x, y = xy[:, :planes], xy[:, planes:]
            theta = np.arctan2(y, x)
            theta += np.float32(np.pi)
            theta *= to_angle
            index = theta.astype(np.int32)  # theta + pi >= 0: truncation is floor
            np.clip(index, 0, t - 1, out=index)
            rho = x * x
            rho += y * y
            np.sqrt(rho, out=rho)
            np.sqrt(rho, out=rho)
            rho *= to_radius
            radius = rho.astype(np.int32)
            np.minimum(radius, l - 1, out=radius)
            radius *= t
            index += radius
            index += plane_base
            counts += np.bincount(index.ravel(), minlength=counts.size)
        return (counts / m).reshape(planes, t * l)

    def signature(self, points: np.ndarray) -> np.ndarray:
        """M2DP descriptor (dim,) float32 of one cloud (m, >=3): [u1; v1] of its signature matrix."""
        a = self.signature_matrix(points)
        if not a.any():
            return np.zeros(self.dim, np.float32)
        # leading singular pair from the small Gram matrix A A^T: a full SVD with u and v costs
        # 10-20x more here and the other singular vectors are not used
        _, vec = np.linalg.eigh(a @ a.T)
        u1 = vec[:, -1]
        v1 = a.T @ u1
        d = np.concatenate([u1, v1 / np.linalg.norm(v1)])
        if d.sum() < 0:
            d = -d
        return d.astype(np.float32)

    def _describe(self, maps: MapBatch) -> np.ndarray:
        out = np.zeros((len(maps), self.dim), np.float32)
        with one_blas_thread():
            for k in range(len(maps)):
                out[k] = self.signature(maps.frame_cloud(k, self.inputs[0]))
        return out

    @classmethod
    def inputs_for(cls, conf: dict[str, Any]) -> tuple[str, ...]:
        """The one input named by `input`: the raw `scan` or the map's `points`."""
        return (str(conf.get("input", cls.default_conf["input"])),)


#: The principal-axis sign rules (module doc).
SIGN_RULES = ("skew", "pca")


def _principal_frame(p: np.ndarray, sign_rule: str = "skew") -> np.ndarray:
    """The cloud centred on its mean, in its principal axes with signs by `sign_rule` (module doc)."""
    c = p - p.mean(0)
    _, vec = np.linalg.eigh(c.T @ c)
    axes = vec[:, ::-1].copy()  # descending variance
    if sign_rule == "pca":
        big = np.abs(axes).argmax(axis=0)
        axes *= np.where(axes[big, np.arange(3)] < 0, -1.0, 1.0)
        return c @ axes
    for i in range(2):
        if ((c @ axes[:, i]) ** 3).sum() < 0:
            axes[:, i] = -axes[:, i]
    axes[:, 2] = np.cross(axes[:, 0], axes[:, 1])
    return c @ axes
