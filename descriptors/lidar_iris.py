"""LiDAR-Iris (Wang et al., IROS 2020): a binary signature of the scan's bird's-eye "iris" image
by log-Gabor filtering, compared by a shift-aligned Hamming distance.

Written from the paper and the authors' C++ code (BigMoWangying/LiDAR-Iris, `LidarIris.cpp`):

- iris image (80 x 360, 8 bits a cell): a point at horizontal range d, azimuth a (degrees, from
  -180) and height z sets bit min(max(ceil(z + 5), 0), 7) of cell (min(floor(d), 79),
  min(max(floor(a + 180 + 0.5), 0), 359)); points beyond 80 m land in the last ring, as there.
- signature: each image row (float) filtered along the azimuth by `nscale` one-sided log-Gabor
  filters (minimum wavelength 18 columns, each next one `mult` 1.6 times longer, sigma/f0 0.75;
  OpenCV's unscaled inverse DFT); the bits are the signs of the real and imaginary parts, the
  mask the responses of magnitude below 1e-4 (640 x 360 of each at the defaults).
- distance: the fraction of unmasked bits that differ between the query's signature turned by s
  columns and the reference's, the least over s in s0 - 2 .. s0 + 2, where s0 is the column
  shift that aligns the two iris images by phase correlation. The authors' code estimates the
  image translation with a log-polar FFT template match (rotation and scale of the image first,
  then a phase correlation, of which it keeps the column shift); here s0 is the peak of the
  phase-correlation surface along zero row shift (a turn of the sensor moves the image along
  its columns only), a departure stated here. No frame pair without common unmasked bits has a
  distance there (NaN); here it is 1.0. The code's `matchNum` options for reverse loops (also
  trying the signature turned by 180 degrees) are not needed: s0 is searched over all 360
  columns, so any turn is found.

Features: the iris image, two cells a float32 (values < 65536, exact). Invariant to turns about
z by construction (`rotation_invariant`). The Hamming search is a numba kernel
(`iris_hamming.py`), imported lazily.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from lcdbench.descriptor import Descriptor
from lcdbench.errors import LcdError
from lcdbench.maps import MapBatch

ROWS, COLS = 80, 360
#: Magnitude below which a filter response is masked (the authors' 0.0001).
MASK_EPS = 1e-4
#: Bytes of one block of the shift estimate's (181, queries, references) complex64 array.
_BLOCK_BYTES = 64 * 2**20
#: Signature sets kept by a LidarIris between distance calls (references and one query set).
_CACHED_SETS = 2


def iris_image(points: np.ndarray) -> np.ndarray:
    """The (80, 360) uint8 iris image of one scan (sensor frame)."""
    p = np.asarray(points, np.float64)[:, :3]
    p = p[np.isfinite(p).all(1)]
    dis = np.hypot(p[:, 0], p[:, 1])
    yaw = np.degrees(np.arctan2(p[:, 1], p[:, 0])) + 180.0
    q_dis = np.clip(np.floor(dis), 0, ROWS - 1).astype(np.int64)
    q_arc = np.clip(np.ceil(p[:, 2] + 5.0), 0, 7).astype(np.int64)
    q_yaw = np.clip(np.floor(yaw + 0.5), 0, COLS - 1).astype(np.int64)
    img = np.zeros(ROWS * COLS, np.uint8)
    np.bitwise_or.at(img, q_dis * COLS + q_yaw, (1 << q_arc).astype(np.uint8))
    return img.reshape(ROWS, COLS)


class LidarIris(Descriptor):
    """LiDAR-Iris: log-Gabor binary signature, shift-aligned Hamming distance."""

    name: ClassVar[str] = "lidar-iris"
    inputs: ClassVar[tuple[str, ...]] = ("scan",)
    rotation_invariant: ClassVar[bool] = True
    default_conf: ClassVar[dict[str, Any]] = {
        "nscale": 4,
        "min_wavelength": 18,
        "mult": 1.6,
        "sigma_onf": 0.75,
        "shift_window": 2,
    }
    param_docs: ClassVar[dict[str, str]] = {
        "nscale": "log-Gabor scales (each gives real and imaginary bit planes)",
        "min_wavelength": "wavelength of the first scale (columns, 1 degree each)",
        "mult": "ratio of each scale's wavelength to the previous one",
        "sigma_onf": "bandwidth: sigma of the log-Gabor over its centre frequency",
        "shift_window": "Hamming distances searched within this many columns of the phase-correlation shift",
    }

    def _init(self, conf: dict[str, Any]) -> None:
        for key in ("nscale", "min_wavelength"):
            self._int_param(key)
        self._int_param("shift_window", 0)
        self._number_param("mult", lambda v: v > 0)
        self._number_param("sigma_onf", lambda v: v > 0 and v != 1.0)
        self.filters = self._filters()

    def _filters(self) -> np.ndarray:
        """The (nscale, 360) one-sided log-Gabor filters of the authors' LogGaborFilter."""
        radius = np.arange(COLS // 2 + 1) / COLS
        radius[0] = 1.0
        out = np.zeros((int(self.conf["nscale"]), COLS))
        wavelength = float(self.conf["min_wavelength"])
        sig = np.log(float(self.conf["sigma_onf"]))
        for s in range(len(out)):
            fo = 1.0 / wavelength
            out[s, : COLS // 2 + 1] = np.exp(-(np.log(radius / fo) ** 2) / (2 * sig * sig))
            out[s, 0] = 0.0
            wavelength *= float(self.conf["mult"])
        return out

    # ---- features -------------------------------------------------------------------------

    def _describe(self, maps: MapBatch) -> np.ndarray:
        off = np.asarray(maps.scan_offsets, np.int64)
        scan = np.asarray(maps.scan)
        imgs = np.stack([iris_image(scan[off[i]:off[i + 1]]) for i in range(len(off) - 1)]) if len(off) > 1 else \
            np.zeros((0, ROWS, COLS), np.uint8)
        flat = imgs.reshape(len(imgs), -1).astype(np.float32)
        return flat[:, 0::2] + 256.0 * flat[:, 1::2]

    def images(self, feats: np.ndarray) -> np.ndarray:
        """The (n, 80, 360) uint8 iris images of features."""
        feats = np.asarray(feats)
        if feats.ndim != 2 or feats.shape[1] != ROWS * COLS // 2:
            raise LcdError(f"descriptor {self.name!r}: features have {feats.shape[1:]} values, expected {ROWS * COLS // 2}")
        v = feats.astype(np.int64)
        out = np.empty((len(v), ROWS * COLS), np.uint8)
        out[:, 0::2], out[:, 1::2] = v % 256, v // 256
        return out.reshape(len(v), ROWS, COLS)

    def signature(self, img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bits T and mask M (2 * nscale * 80, 360) bool of iris images (n, 80, 360) ->
        (n, 2 * nscale * 80, 360): real parts of every scale, then imaginary parts."""
        img = np.asarray(img, np.float64)
        spec = np.fft.fft(img, axis=2)
        eo = np.fft.ifft(spec[:, None] * self.filters[None, :, None, :], axis=3) * COLS  # (n, scale, 80, 360)
        n = len(img)
        t = np.concatenate([eo.real > 0, eo.imag > 0], axis=1).reshape(n, -1, COLS)
        small = np.abs(eo) < MASK_EPS
        m = np.concatenate([small, small], axis=1).reshape(n, -1, COLS)
        return t, m

    # ---- distance -------------------------------------------------------------------------

    def initial_shifts(self, q_img: np.ndarray, r_img: np.ndarray) -> np.ndarray:
        """Per pair (nq, nr) the column shift s0 (0..359) with np.roll(query image, s0, axis=1)
        best aligned to the reference image: the peak of their phase correlation at row shift 0
        (first peak on ties). The normalised cross-power spectrum of a pair is the product of
        the two unit spectra F / |F|, so its sum over row frequencies is, per column frequency,
        one matrix product of all queries' unit spectra with all references'."""
        def unit(img: np.ndarray) -> np.ndarray:  # (n, 80, 181) -> (181, n, 80) complex64
            f = np.fft.fft(np.fft.rfft(np.asarray(img, np.float64), axis=2), axis=1)
            mag = np.abs(f)
            u = np.divide(f, mag, out=np.zeros_like(f), where=mag > 0)
            return np.ascontiguousarray(u.transpose(2, 0, 1)).astype(np.complex64)

        uq, ur = unit(q_img), unit(r_img)
        nf, nq, nr = uq.shape[0], uq.shape[1], ur.shape[1]
        out = np.zeros((nq, nr), np.int64)
        if nq == 0 or nr == 0:
            return out
        urt = np.ascontiguousarray(ur.transpose(0, 2, 1))  # (181, 80, nr)
        qb = max(1, min(nq, _BLOCK_BYTES // (nf * nr * 8)))
        for a in range(0, nq, qb):
            g = np.matmul(np.conj(uq[:, a:a + qb]), urt)  # (181, qb, nr): sum over row frequencies
            surface = np.fft.irfft(g.transpose(1, 2, 0), n=COLS, axis=2)
            out[a:a + qb] = surface.argmax(axis=2)
        return out

    def align(self, query: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance (nq, nr) and the column shift s of the query's signature that gives it."""
        from .iris_hamming import hamming_search

        qi, ri = self.images(query), self.images(ref)
        nq, nr = len(qi), len(ri)
        if nq == 0 or nr == 0:
            return np.zeros((nq, nr)), np.zeros((nq, nr), np.int64)
        s0 = self.initial_shifts(qi, ri)
        tq, mq, nbits = self._packed(qi)
        tr, mr, _ = self._packed(ri)
        return hamming_search(tq, mq, tr, mr, s0, int(self.conf["shift_window"]), nbits)

    def _packed(self, img: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """Packed bits and mask of the signatures of `img`, and the real bits a column; the
        last few sets are kept (the streaming path asks for the same references block after
        block), keyed by a digest of the images."""
        from lcdbench.hashing import bytes_digest

        from .iris_hamming import pack_columns

        key = bytes_digest(np.ascontiguousarray(img).tobytes(), str(img.shape).encode())
        cache = self.__dict__.setdefault("_signatures", {})
        if key not in cache:
            t, m = self.signature(img)
            if len(cache) >= _CACHED_SETS:
                cache.pop(next(iter(cache)))
            cache[key] = (pack_columns(t), pack_columns(m), t.shape[1])
        return cache[key]

    def _distance(self, query: np.ndarray, ref: np.ndarray) -> np.ndarray:
        return self.align(query, ref)[0]

    def row_distances(self, ref: np.ndarray):  # noqa: ANN201 - Descriptor.row_distances' type
        """For the streaming matcher: the references' images and signatures made once, each
        block of query rows compared with the first n of them (entry for entry `distance`)."""
        from .iris_hamming import hamming_search

        ri = self.images(ref)
        tr, mr, nbits = self._packed(ri)

        def rows(query: np.ndarray, n: int) -> np.ndarray:
            qi = self.images(query)
            if len(qi) == 0 or n == 0:
                return np.zeros((len(qi), n), np.float32)
            tq, mq, _ = self._packed(qi)
            s0 = self.initial_shifts(qi, ri[:n])
            d = hamming_search(tq, mq, tr[:n], mr[:n], s0, int(self.conf["shift_window"]), nbits)[0]
            return d.astype(np.float32)

        return rows
