"""From beams to sector ranges R_i (ALGORITHM.md section 1).

Everything here is numpy only and vectorised over a leading frame axis: a batch of ``F`` scans
that share one beam geometry is an array of shape ``(F, B)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum
from typing import Final, NamedTuple

import numpy as np
from numpy.typing import NDArray

from pcavoid.errors import ConfigError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
BoolArray = NDArray[np.bool_]

#: Beams whose angle lies within this many sector widths *below* a sector boundary are counted in
#: the sector above it. LaserScan angles are float32, so a scanner configured for exactly -pi/2
#: stores -1.5707964 (4e-8 rad below -pi/2); without this tolerance its first beam would fall
#: outside a 180 deg field of view.
BOUNDARY_TOLERANCE: Final = 1e-6


class Reduction(str, Enum):
    """How the valid beams of one sector become its range R_i."""

    MIN = "min"
    MEAN = "mean"
    MEDIAN = "median"


class Unknown(str, Enum):
    """What a sector that no valid reading touches becomes."""

    BLOCKED = "blocked"  # R_i = 0 (default: conservative)
    FREE = "free"  # R_i = horizon


class NoReturn(str, Enum):
    """Readings that a driver writes for "no return within range" (besides REP 117's +inf)."""

    NAN = "nan"
    ZERO = "zero"


@dataclass(frozen=True)
class SectorGrid:
    """Angular sectors over a field of view.

    Sector ``i`` covers ``[-fov/2 + i*width, -fov/2 + (i+1)*width)`` radians about the reference
    direction; its centre is ``theta_i = -fov/2 + (i + 0.5) * width``.

    Args:
        fov: field of view, radians, in ``(0, 2*pi]``.
        width: sector width, radians; must divide ``fov`` into a whole number of sectors.
        reference: reference direction in the robot frame, radians (0 = ahead, positive = left).
    """

    fov: float
    width: float
    reference: float = 0.0
    n: int = field(init=False)

    def __post_init__(self) -> None:
        if not (0 < self.fov <= 2 * math.pi + 1e-9):
            raise ConfigError(f"field of view must be in (0, 360] degrees, got {math.degrees(self.fov):g}")
        if self.width <= 0:
            raise ConfigError(f"sector width must be positive, got {math.degrees(self.width):g} degrees")
        ratio = self.fov / self.width
        n = round(ratio)
        if n < 1 or abs(ratio - n) > 1e-6:
            raise ConfigError(
                f"sector width {math.degrees(self.width):g} deg does not divide the field of view "
                f"{math.degrees(self.fov):g} deg into whole sectors"
            )
        object.__setattr__(self, "n", int(n))

    @classmethod
    def from_degrees(cls, fov_deg: float, width_deg: float, reference_deg: float = 0.0) -> SectorGrid:
        return cls(math.radians(fov_deg), math.radians(width_deg), math.radians(reference_deg))

    @property
    def is_full_circle(self) -> bool:
        return abs(self.fov - 2 * math.pi) < 1e-9

    @property
    def centers(self) -> FloatArray:
        """Sector centres ``theta_i`` relative to the reference direction, shape (n,), radians."""
        return -self.fov / 2 + (np.arange(self.n, dtype=np.float64) + 0.5) * self.width

    def sector_of(self, angles: FloatArray) -> IntArray:
        """Sector index of each angle (robot frame, radians); -1 outside the field of view."""
        rel = np.asarray(angles, dtype=np.float64) - self.reference
        rel = (rel + math.pi) % (2 * math.pi) - math.pi  # wrap to [-pi, pi)
        pos = (rel + self.fov / 2) / self.width + BOUNDARY_TOLERANCE
        if self.is_full_circle:
            pos = pos % self.n
        idx = np.floor(pos).astype(np.intp)
        idx[(idx < 0) | (idx >= self.n)] = -1
        return idx


@dataclass(frozen=True)
class BinningPolicy:
    """Shared choices for turning beams into sector ranges (ALGORITHM.md section 1).

    Args:
        horizon: look-ahead cap on R_i, metres; ``None`` means each scan's ``range_max``.
        reduction: how the valid beams of a sector combine (default: the smallest).
        unknown: what a sector without any valid beam becomes (default: blocked, R_i = 0).
        no_return: extra readings to read as "no return" (free up to ``range_max``), for drivers
            that write NaN or 0 instead of REP 117's +inf.
    """

    horizon: float | None = None
    reduction: Reduction = Reduction.MIN
    unknown: Unknown = Unknown.BLOCKED
    no_return: frozenset[NoReturn] = frozenset()

    def __post_init__(self) -> None:
        if self.horizon is not None and not (self.horizon > 0):
            raise ConfigError(f"horizon must be a positive distance in metres, got {self.horizon}")


@dataclass(frozen=True)
class BeamLayout:
    """Where the beams of one scan geometry fall, precomputed once per geometry.

    ``index`` has shape ``(n, m)``: for sector ``i`` the beam indices it holds, padded with ``B``
    (one past the last beam), which :func:`sector_ranges` points at an always-invalid column.
    """

    n_beams: int
    index: IntArray
    counts: IntArray


def beam_angles(angle_min: float, angle_increment: float, n_beams: int, yaw: float = 0.0) -> FloatArray:
    """Beam ``k`` lies at ``angle_min + k * angle_increment`` (``angle_max`` is not trusted)."""
    return yaw + float(angle_min) + np.arange(n_beams, dtype=np.float64) * float(angle_increment)


def layout_beams(angles: FloatArray, grid: SectorGrid) -> BeamLayout:
    """Group beams (angles in the robot frame, radians, shape (B,)) by sector of ``grid``."""
    n_beams = int(angles.shape[0])
    sec = grid.sector_of(angles)
    counts = np.bincount(sec[sec >= 0], minlength=grid.n).astype(np.intp)
    m = max(int(counts.max(initial=0)), 1)
    index = np.full((grid.n, m), n_beams, dtype=np.intp)
    inside = np.flatnonzero(sec >= 0)
    order = inside[np.argsort(sec[inside], kind="stable")]
    sorted_sec = sec[order]
    starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
    slot = np.arange(order.size) - starts[sorted_sec]
    index[sorted_sec, slot] = order
    return BeamLayout(n_beams=n_beams, index=index, counts=counts)


class Cleaned(NamedTuple):
    """Beams after REP 117 and the range limits, with what was dropped (counts over the batch)."""

    values: FloatArray  # shape of the input, metres; NaN = dropped
    dropped_nan: int
    dropped_out_of_range: int


def clean_ranges(
    ranges: NDArray[np.floating],
    range_min: float,
    range_max: float,
    policy: BinningPolicy,
) -> Cleaned:
    """Apply REP 117 and the range limits; shape preserved, invalid readings become NaN.

    ``+inf`` (and the readings named in ``policy.no_return``) mean free up to ``range_max``;
    ``-inf`` means an obstacle too close to measure (0); NaN and finite readings outside
    ``[range_min, range_max]`` are dropped. The result is capped at the horizon.
    """
    r = np.asarray(ranges, dtype=np.float64)
    rmin = float(range_min)
    rmax = float(range_max)
    inside = (r >= rmin) & (r <= rmax)
    out = np.where(inside, r, np.nan)
    out[r == np.inf] = rmax
    out[r == -np.inf] = 0.0
    nan = np.isnan(r)
    if NoReturn.NAN in policy.no_return:
        out[nan] = rmax
        dropped_nan = 0
    else:
        dropped_nan = int(nan.sum())
    if NoReturn.ZERO in policy.no_return:
        out[r == 0.0] = rmax
    dropped = int(np.isnan(out).sum()) - dropped_nan
    horizon = rmax if policy.horizon is None else policy.horizon
    np.minimum(out, horizon, out=out)
    return Cleaned(out, dropped_nan, dropped)


def sector_ranges(
    cleaned: FloatArray,
    layout: BeamLayout,
    policy: BinningPolicy,
    horizon: float,
) -> tuple[FloatArray, BoolArray]:
    """Reduce cleaned beams (shape (F, B), NaN = invalid) to sector ranges.

    Returns ``(R, known)``, both shape (F, n): ``R`` in metres after the unknown-sector rule,
    ``known`` True where at least one valid beam touched the sector.
    """
    if cleaned.ndim != 2 or cleaned.shape[1] != layout.n_beams:
        raise ValueError(f"expected ranges of shape (F, {layout.n_beams}), got {cleaned.shape}")
    frames = cleaned.shape[0]
    padded = np.empty((frames, layout.n_beams + 1), dtype=np.float64)
    padded[:, :-1] = cleaned
    padded[:, -1] = np.nan
    vals = padded[:, layout.index]  # (F, n, m)
    valid = ~np.isnan(vals)
    count = valid.sum(axis=2)
    known = count > 0
    if policy.reduction is Reduction.MIN:
        r = np.where(valid, vals, np.inf).min(axis=2)
    elif policy.reduction is Reduction.MEAN:
        r = np.where(valid, vals, 0.0).sum(axis=2) / np.maximum(count, 1)
    else:
        srt = np.sort(np.where(valid, vals, np.inf), axis=2)  # invalid last
        lo = np.maximum((count - 1) // 2, 0)[..., None]
        hi = np.maximum(count // 2, 0)[..., None]
        hi = np.minimum(hi, srt.shape[2] - 1)
        r = 0.5 * (np.take_along_axis(srt, lo, 2) + np.take_along_axis(srt, hi, 2))[..., 0]
    fill = horizon if policy.unknown is Unknown.FREE else 0.0
    r = np.where(known, r, fill)
    return r, known
