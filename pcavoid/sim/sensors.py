"""Simulated range sensors and their errors, seeded per run (ALGORITHM.md section 7).

Noise is drawn from a counter-based hash of (seed, world, step, reading, stream), not from a
random generator's sequence, so a run's readings do not depend on which other runs it is
stepped with, or on how many: a run is the same alone, in a batch or on another worker.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Final

import numpy as np
from numpy.typing import NDArray

from pcavoid.errors import ConfigError
from pcavoid.sim.geometry import FloatArray, cast_rays, cone_readings
from pcavoid.sim.obstacles import Obstacles

_GOLDEN: Final = np.uint64(0x9E3779B97F4A7C15)
#: Hash streams: one per kind of error, so that changing one rate leaves the others' draws alone.
STREAM_GAUSS_1, STREAM_GAUSS_2, STREAM_DROPOUT, STREAM_SPECULAR, STREAM_CROSSTALK = range(5)


def uniform(keys: NDArray[np.uint64], stream: int) -> FloatArray:
    """Uniform numbers in (0, 1) from 64-bit keys (splitmix64 of ``key + stream``)."""
    with np.errstate(over="ignore"):
        z = keys + np.uint64(stream + 1) * _GOLDEN
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    out: FloatArray = ((z >> np.uint64(11)).astype(np.float64) + 0.5) / float(2**53)
    return out


def reading_keys(run_keys: NDArray[np.uint64], step: int, n_readings: int) -> NDArray[np.uint64]:
    """A key per (run, reading) at ``step``: shape (R, n_readings)."""
    with np.errstate(over="ignore"):
        base = run_keys * _GOLDEN + np.uint64(step) * np.uint64(0xD1B54A32D192ED03)
        keys: NDArray[np.uint64] = (
            base[:, None] * np.uint64(0xA24BAED4963EE407) + np.arange(n_readings, dtype=np.uint64)[None, :]
        )
    return keys


def run_key(seed: int, world: int) -> int:
    """The 64-bit key of one run's noise: its seed and its world's index."""
    z = np.array([(seed * 1_000_003 + world) % 2**64], dtype=np.uint64)
    return int(uniform(z, 99)[0] * 2**62)


class Dropout(str, Enum):
    """What a dropped reading reads: NaN (invalid), or max range ("no return")."""

    NAN = "nan"
    NO_RETURN = "no-return"


@dataclass(frozen=True)
class Noise:
    """Sensor errors, each a rate (ALGORITHM.md section 7).

    Args:
        sigma: standard deviation of Gaussian range noise, metres (0: none).
        dropout: share of readings lost; they read ``dropout_as``.
        specular: share of sonar readings lost to specular reflection when the surface is seen
            at an incidence above ``specular_deg``: they read max range (the paper's "sudden
            increase in clearance").
        crosstalk: share of readings replaced by a spurious max-range reading.
    """

    sigma: float = 0.0
    dropout: float = 0.0
    dropout_as: Dropout = Dropout.NAN
    specular: float = 0.0
    specular_deg: float = 55.0
    crosstalk: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.sigma) and self.sigma >= 0):
            raise ConfigError(f"range noise must be a distance >= 0 in metres, got {self.sigma}")
        for name in ("dropout", "specular", "crosstalk"):
            rate = getattr(self, name)
            if not (0.0 <= rate <= 1.0):
                raise ConfigError(f"--{name} is a rate between 0 and 1, got {rate}")
        if not (0.0 <= self.specular_deg <= 90.0):
            raise ConfigError(f"the specular incidence must be 0-90 deg, got {self.specular_deg}")
        object.__setattr__(self, "dropout_as", Dropout(self.dropout_as))

    def apply(
        self,
        true: FloatArray,
        cos_incidence: FloatArray | None,
        keys: NDArray[np.uint64],
        range_min: float,
        range_max: float,
        *,
        specular: bool,
    ) -> NDArray[np.float32]:
        """Readings as a driver writes them (REP 117) from true ranges (R, N), ``inf`` = none.

        A true range beyond ``range_max`` reads ``+inf``; below ``range_min``, ``-inf``.
        """
        v = np.array(true, dtype=np.float64)
        if self.sigma > 0:
            u1, u2 = uniform(keys, STREAM_GAUSS_1), uniform(keys, STREAM_GAUSS_2)
            gauss = np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * math.pi * u2)
            finite = np.isfinite(v)
            v[finite] = np.maximum(v[finite] + self.sigma * gauss[finite], 0.0)
        if specular and self.specular > 0 and cos_incidence is not None:
            grazing = cos_incidence < math.cos(math.radians(self.specular_deg))
            lost = grazing & (uniform(keys, STREAM_SPECULAR) < self.specular) & np.isfinite(v)
            v[lost] = range_max
        if self.crosstalk > 0:
            v[uniform(keys, STREAM_CROSSTALK) < self.crosstalk] = range_max
        out = np.where(v > range_max, np.inf, v)
        out = np.where(out < range_min, -np.inf, out)
        if self.dropout > 0:
            lost = uniform(keys, STREAM_DROPOUT) < self.dropout
            out[lost] = np.nan if self.dropout_as is Dropout.NAN else np.inf
        return out.astype(np.float32)


def _check_limits(what: str, range_min: float, range_max: float) -> None:
    """:class:`ConfigError` unless ``0 <= range_min < range_max`` (finite), for a sensor's limits."""
    if not (0 <= range_min < range_max < math.inf):
        raise ConfigError(f"{what} range limits must satisfy 0 <= min < max, got {range_min}, {range_max}")


@dataclass(frozen=True)
class Laser:
    """A planar laser at the robot's centre: BARN's Hokuyo UST-10 by default (720 beams over
    270 deg, 0.1-30 m); beam ``k`` at ``angle_min + k * increment``."""

    beams: int = 720
    fov_deg: float = 270.0
    range_min: float = 0.1
    range_max: float = 30.0

    def __post_init__(self) -> None:
        if self.beams < 1 or not (0 < self.fov_deg <= 360):
            raise ConfigError(
                f"a laser needs beams >= 1 and a fov in (0, 360] deg, got {self.beams}, {self.fov_deg}"
            )
        _check_limits("laser", self.range_min, self.range_max)

    @property
    def increment(self) -> float:
        fov = math.radians(self.fov_deg)
        return fov / self.beams if self.fov_deg >= 360 else fov / max(self.beams - 1, 1)

    @property
    def angle_min(self) -> float:
        return -math.radians(self.fov_deg) / 2

    @property
    def readings(self) -> int:
        return self.beams

    def sense(
        self, obstacles: Obstacles, poses: FloatArray, noise: Noise, keys: NDArray[np.uint64]
    ) -> NDArray[np.float32]:
        """The scan (R, beams) from each pose, as a driver writes it."""
        true, _ = cast_rays(obstacles, poses, self.angle_min, self.increment, self.beams, self.range_max)
        return noise.apply(true, None, keys, self.range_min, self.range_max, specular=False)


@dataclass(frozen=True)
class SonarRing:
    """A ring of ``count`` sonars at the robot's centre, evenly spaced from straight ahead,
    each a cone of ``cone_deg`` reading the nearest return in it (0.2-5 m by default)."""

    count: int = 16
    cone_deg: float = 30.0
    range_min: float = 0.2
    range_max: float = 5.0

    def __post_init__(self) -> None:
        if self.count < 1 or not (0 < self.cone_deg < 180):
            raise ConfigError(
                "a sonar ring needs sensors >= 1 and a cone in (0, 180) deg,"
                f" got {self.count}, {self.cone_deg}"
            )
        _check_limits("sonar", self.range_min, self.range_max)

    @property
    def axes(self) -> FloatArray:
        """Each sensor's axis in the robot frame, radians in [-pi, pi)."""
        a = np.arange(self.count) * (2 * math.pi / self.count)
        out: FloatArray = np.mod(a + math.pi, 2 * math.pi) - math.pi
        return out

    @property
    def half_width(self) -> float:
        return math.radians(self.cone_deg) / 2

    @property
    def readings(self) -> int:
        return self.count

    def sense(
        self, obstacles: Obstacles, poses: FloatArray, noise: Noise, keys: NDArray[np.uint64]
    ) -> NDArray[np.float32]:
        """The readings (R, count) from each pose, ``inf`` = no echo within range."""
        true, cos = cone_readings(obstacles, poses, self.axes, self.half_width, self.range_max)
        return noise.apply(true, cos, keys, self.range_min, self.range_max, specular=True)


Sensor = Laser | SonarRing
