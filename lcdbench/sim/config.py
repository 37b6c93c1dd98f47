"""The simulator's constants: sequence table, sensor model and world parameters (one place each)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

#: Bumped whenever a change alters simulated scans or poses (part of every sim identity() and
#: scan-cache key).
#: sim-11 (issue 19): revisits as varied as KITTI's (lane offsets, swerves, corner radii,
#: 3-12.5 m/s), a world that changes between visits (parked cars, bins and bicycles come and go,
#: traffic, pedestrians), porous foliage and fences that rays pass through, more shrubs and yard
#: clutter, ground relief. Maps cached for sim-9 (and for sim-10, an intermediate state of the same
#: change that no report used) do not apply.
SIM_VERSION = "sim-11"

#: The digest of the code that determines scans and poses (lcdbench.simcheck.sources: every .py
#: of lcdbench/sim and lcdbench/datasets/sim.py, comments and docstrings left out) as of
#: SIM_VERSION. Module constants are in no cache key, so tests/test_sim_sources.py fails when the
#: code changes until SIM_VERSION is bumped (or the scans and poses are shown unchanged) and this
#: is set to the digest it reports.
SIM_SOURCE_DIGEST = "56cca047169373ba"

#: Root of every random stream of the simulator (world, route, speed, per-frame noise).
SEED_ROOT = 20180611

#: Frame rate of the simulated sensor (Hz).
RATE_HZ = 10.0


@dataclass(frozen=True)
class SeqSpec:
    """One simulated sequence: its length in frames and how its route revisits places."""

    frames: int
    revisit: str  # "same" (KITTI 00-like), "opposite" (KITTI 08-like) or "none"


#: The sequences "00".."10" (01-08 training, 00, 09, 10 testing, as in the paper). The test
#: lengths (2000 frames in all) keep the default `lcdbench run` within 3 minutes (docs/design.md);
#: 08 is longer than the other training sequences so that its opposite-direction revisit fits.
SEQUENCES: dict[str, SeqSpec] = {
    "00": SeqSpec(1000, "same"),
    "01": SeqSpec(400, "none"),
    "02": SeqSpec(400, "same"),
    "03": SeqSpec(400, "none"),
    "04": SeqSpec(400, "none"),
    "05": SeqSpec(400, "same"),
    "06": SeqSpec(400, "same"),
    "07": SeqSpec(400, "none"),
    "08": SeqSpec(600, "opposite"),
    "09": SeqSpec(500, "same"),
    "10": SeqSpec(500, "opposite"),
}

REVISIT_STYLES = ("same", "opposite", "none")


@dataclass(frozen=True)
class SensorConfig:
    """Velodyne HDL-64E-like sensor: beam pattern, range, noise, dropout and intensity model."""

    n_azimuth: int = 2000
    # Upper block: 32 beams from +2.0 to -8.33 deg; lower block: 32 beams from -8.83 to -24.8 deg.
    upper_deg: tuple[float, float] = (2.0, -8.33)
    lower_deg: tuple[float, float] = (-8.83, -24.8)
    beams_per_block: int = 32
    max_range_m: float = 120.0
    min_range_m: float = 2.0
    mount_height_m: float = 1.73
    range_noise_m: float = 0.02  # standard deviation (triangular distribution)
    dropout: float = 0.01  # probability that any return is lost
    snr_gain: float = 15.0  # return probability = 1 - exp(-gain * refl * cos(inc) * (50 m / r)^2)
    soft_range_m: float = 80.0  # and times 1 / (1 + (r / soft_range_m)^8): KITTI has ~nothing past 80 m
    intensity_noise: float = 0.08  # multiplicative, standard deviation
    intensity_offset: float = 0.02  # subtracted before clipping: dark, far targets read 0
    vegetation_stop: float = 0.5  # crowns and hedges are porous: a ray stops at a surface this often ...
    vegetation_depth_m: float = 0.4  # ... scattered this deep into the foliage, else goes on through
    fence_stop: float = 0.3  # fences (railings, mesh): most rays pass
    porous_passes: int = 2  # at most this many porous surfaces passed per ray (a crown: in and out)
    glass_keep: float = 0.2  # facade windows (bands per floor and bay) return rarely
    floor_m: float = 3.0
    bay_m: float = 2.6

    beam_jitter_deg: float = 0.06  # fixed per-beam calibration error (KITTI's rings are uneven)

    def elevations_deg(self) -> np.ndarray:
        """The 64 beam elevations, top to bottom (degrees), with a fixed per-beam jitter."""
        up = np.linspace(*self.upper_deg, self.beams_per_block)
        lo = np.linspace(*self.lower_deg, self.beams_per_block)
        jitter = np.random.default_rng([SEED_ROOT, 64]).uniform(-1, 1, 2 * self.beams_per_block)
        return np.concatenate([up, lo]) + self.beam_jitter_deg * jitter

    def as_dict(self) -> dict:
        """Parameters as a JSON-able dict (for identity hashes)."""
        return asdict(self)


@dataclass(frozen=True)
class CityConfig:
    """Procedural city: road grid, street furniture and ground."""

    n_nodes: int = 8  # grid of n x n intersections
    block_m: tuple[float, float] = (40.0, 95.0)  # spacing between parallel streets
    node_jitter_m: float = 5.0
    road_half_width_m: float = 5.5
    sidewalk_m: float = 2.0
    lane_offset_m: float = 0.45  # the ego car drives this far right of the centre line on average ...
    lane_wander_m: float = 0.25  # ... wandering this much (slowly, differently on every pass) ...
    swerve_per_km: float = 4.0  # ... and swerving (overtaking, lane changes) this often ...
    swerve_m: tuple[float, float] = (0.5, 1.4)  # ... this far to either side
    turn_radius_m: tuple[float, float] = (6.0, 14.0)  # every pass takes every corner its own way
    max_slope: float = 0.015  # ground gradient
    body_tilt_rad: float = 0.005  # amplitude of the car's slow roll and pitch
    speed_mps: tuple[float, float] = (3.0, 12.5)  # KITTI 00: 5th-95th percentile 3.8-12.5 m/s
    raster_m: float = 0.5

    def as_dict(self) -> dict:
        """Parameters as a JSON-able dict (for identity hashes)."""
        return asdict(self)


SENSOR = SensorConfig()
CITY = CityConfig()


def seq_number(seq: str) -> int:
    """The integer of a sequence id ("07" -> 7); ids that are not integers hash to one."""
    try:
        return int(seq)
    except ValueError:
        return int.from_bytes(seq.encode()[:6].ljust(6, b"\0"), "little") + 1000


def rng(*stream: int) -> np.random.Generator:
    """A generator for one named random stream (all derived from SEED_ROOT)."""
    return np.random.default_rng([SEED_ROOT, *[int(s) for s in stream]])


#: Stream ids (second key of rng()).
STREAM_CITY, STREAM_ROUTE, STREAM_SPEED, STREAM_NOISE, STREAM_WORLD, STREAM_DYNAMIC = 1, 2, 3, 4, 5, 6
