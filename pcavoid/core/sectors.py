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

#: Beams whose angle lies within this many radians *below* a sector boundary are counted in the
#: sector above it. LaserScan angles are float32: a scanner configured for exactly -pi/2 stores
#: -1.5707964 (4e-8 rad below), and ``angle_min + k * angle_increment`` drifts by up to about
#: ``k * 6e-8 * |angle_increment|`` more, so a beam meant to sit on a boundary can land a little
#: below it. 1e-5 rad (0.0006 deg) covers several thousand beams and is far below any range
#: sensor's angular accuracy.
BOUNDARY_TOLERANCE: Final = 1e-5


#: More sectors than this is a typo, not a configuration (the kernel matrix is n x n).
MAX_SECTORS: Final = 3600

#: The farthest horizon (metres): beyond the reach of any range sensor (the longest-range lidars
#: reach 2 km), and small enough that every range, clearance and metric stays finite in float32
#: and in the metrics' histograms (``--horizon 1e300`` overflowed them: an infinite clearance and a
#: 5th percentile of 0).
MAX_HORIZON_M: Final = 10_000.0

#: Narrower sectors than this (degrees; 1.7e-4 rad, 17 times :data:`BOUNDARY_TOLERANCE`) are
#: refused: beams within the tolerance of a boundary would fill a good part of each sector.
#: A field of view holds at least one sector, so it is at least this wide too.
MIN_SECTOR_WIDTH_DEG: Final = 0.01


class Reduction(str, Enum):
    """How the valid beams of one sector become its range R_i."""

    MIN = "min"
    MEAN = "mean"
    MEDIAN = "median"
    CORRIDOR = "corridor"
    """The free length of a corridor ``BinningPolicy.corridor_width`` wide along the sector's
    centre, from every valid reading as a point (not only the sector's own beams): computed by
    the batches (:meth:`pcavoid.core.records.ScanBatch.sector_ranges`), not by :func:`sector_ranges`."""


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
        if not self.width >= math.radians(MIN_SECTOR_WIDTH_DEG):  # NaN too
            raise ConfigError(
                f"sector width must be at least {MIN_SECTOR_WIDTH_DEG:g} degrees, "
                f"got {math.degrees(self.width):g} degrees"
            )
        ratio = self.fov / self.width
        n = round(ratio)
        if n > MAX_SECTORS:
            raise ConfigError(
                f"sector width {math.degrees(self.width):g} deg gives {n} sectors; "
                f"at most {MAX_SECTORS} are allowed"
            )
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
        """Sector centres ``theta_i`` relative to the reference direction, shape (n,), radians.

        Computed as ``(i + 0.5 - n/2) * width`` so that mirrored sectors have exactly opposite
        centres (``theta_{n-1-i} == -theta_i``), hence exactly equal ``|cos theta|`` in eq. 1.
        """
        return (np.arange(self.n, dtype=np.float64) + (0.5 - self.n / 2)) * self.width

    def sector_of(self, angles: FloatArray) -> IntArray:
        """Sector index of each angle (robot frame, radians); -1 outside the field of view."""
        rel = np.asarray(angles, dtype=np.float64) - self.reference
        rel = (rel + math.pi) % (2 * math.pi) - math.pi  # wrap to [-pi, pi)
        pos = (rel + self.fov / 2 + BOUNDARY_TOLERANCE) / self.width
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
        corridor_width: the width of the robot's corridor for ``Reduction.CORRIDOR``, metres
            (default 0.33, BARN's Jackal).
    """

    horizon: float | None = None
    reduction: Reduction = Reduction.MIN
    unknown: Unknown = Unknown.BLOCKED
    no_return: frozenset[NoReturn] = frozenset()
    corridor_width: float = 0.33

    def __post_init__(self) -> None:
        if self.horizon is not None and not (0 < self.horizon <= MAX_HORIZON_M):
            raise ConfigError(
                f"horizon must be a finite positive distance of at most {MAX_HORIZON_M:g} metres, "
                f"got {self.horizon:g}"
            )
        if not (0 < self.corridor_width < math.inf):  # NaN too
            raise ConfigError(
                f"the corridor width (the robot's width) must be a finite positive number of metres, "
                f"got {self.corridor_width}"
            )


@dataclass(frozen=True)
class BeamLayout:
    """Where the beams of one scan geometry fall in one grid, precomputed once per geometry.

    ``order`` lists the beams inside the field of view grouped by sector (ascending); the
    beams of sector ``present[j]`` are ``order[starts[j]:starts[j + 1]]``. Gathering a scan by
    ``order`` makes every sector a contiguous run, so one ``reduceat`` reduces all of them.
    """

    n_beams: int
    n_sectors: int
    order: IntArray  # (M,) beam indices
    starts: IntArray  # (K,) offsets into order of the K sectors that hold beams
    present: IntArray  # (K,) their sector indices
    counts: IntArray  # (n,) beams per sector

    @property
    def regular(self) -> int:
        """Beams per sector when every sector holds the same number (> 0), else 0."""
        c = self.counts
        return int(c[0]) if c.size and c[0] > 0 and bool((c == c[0]).all()) else 0

    def gather(self, ranges: NDArray[np.floating]) -> NDArray[np.floating]:
        """``ranges[:, order]``, as a slice (no copy) when the beams are one contiguous run."""
        o = self.order
        if o.size > 1 and o[1] - o[0] in (1, -1) and bool((np.diff(o) == o[1] - o[0]).all()):
            step = int(o[1] - o[0])
            stop = int(o[-1]) + step
            return ranges[:, int(o[0]) : (stop if stop >= 0 else None) : step]
        return ranges[:, o]


def beam_angles(angle_min: float, angle_increment: float, n_beams: int, yaw: float = 0.0) -> FloatArray:
    """Beam ``k`` lies at ``angle_min + k * angle_increment`` (``angle_max`` is not trusted)."""
    return yaw + float(angle_min) + np.arange(n_beams, dtype=np.float64) * float(angle_increment)


def layout_beams(angles: FloatArray, grid: SectorGrid) -> BeamLayout:
    """Group beams (angles in the robot frame, radians, shape (B,)) by sector of ``grid``."""
    n_beams = int(angles.shape[0])
    sec = grid.sector_of(angles)
    inside = np.flatnonzero(sec >= 0)
    order = inside[np.argsort(sec[inside], kind="stable")].astype(np.intp)
    counts = np.bincount(sec[inside], minlength=grid.n).astype(np.intp)
    present = np.flatnonzero(counts).astype(np.intp)
    starts = (np.cumsum(counts) - counts)[present].astype(np.intp)
    return BeamLayout(n_beams, grid.n, order, starts, present, counts)


class Cleaned(NamedTuple):
    """Beams after REP 117 and the range limits, with what was dropped (counts over the batch)."""

    values: NDArray[np.float32]  # shape of the input, metres; NaN = dropped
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
    ``[range_min, range_max]`` are dropped. Values are float32 (the precision of LaserScan) and
    not yet capped at the horizon (:func:`sector_ranges` does that).
    """
    v = np.array(ranges, dtype=np.float32, copy=True)
    rmin, rmax = np.float32(range_min), np.float32(range_max)
    nan = np.isnan(v)
    n_nan = int(np.count_nonzero(nan))
    bad = ~((v >= rmin) & (v <= rmax))  # NaN, +-inf and out of range
    n_bad = int(np.count_nonzero(bad))
    zero = v == 0 if NoReturn.ZERO in policy.no_return else None
    if n_bad == 0 and (zero is None or not zero.any()):
        return Cleaned(v, 0, 0)
    isinf = np.isinf(v)
    n_inf = int(np.count_nonzero(isinf))
    n_zero_free = int(np.count_nonzero(zero & bad)) if zero is not None else 0
    if n_inf:
        posinf = isinf & (v > 0)
        neginf = isinf & (v < 0)
    v[bad] = np.nan
    if n_inf:
        v[posinf] = rmax
        v[neginf] = 0.0
    if NoReturn.NAN in policy.no_return and n_nan:
        v[nan] = rmax
        dropped_nan = 0
    else:
        dropped_nan = n_nan
    if zero is not None:
        v[zero] = rmax
    return Cleaned(v, dropped_nan, n_bad - n_nan - n_inf - n_zero_free)


def sector_ranges(
    cleaned: NDArray[np.floating],
    layout: BeamLayout,
    policy: BinningPolicy,
    horizon: float,
) -> tuple[FloatArray, BoolArray]:
    """Reduce beams to sector ranges.

    Args:
        cleaned: beams already gathered by ``layout.order`` and cleaned, shape (F, M), NaN = invalid.
        layout: the beam layout of the scans' geometry in the grid.
        policy: the reduction and the unknown-sector rule.
        horizon: cap on every sector range, metres.

    Returns ``(R, known)``, both shape (F, n): ``R`` in metres after the unknown-sector rule,
    ``known`` True where at least one valid beam touched the sector.
    """
    if cleaned.ndim != 2 or cleaned.shape[1] != layout.order.size:
        raise ValueError(f"expected beams of shape (F, {layout.order.size}), got {cleaned.shape}")
    if policy.reduction is Reduction.CORRIDOR:
        raise ValueError("the corridor reduction needs every beam as a point: use Batch.sector_ranges")
    frames = cleaned.shape[0]
    r = np.full((frames, layout.n_sectors), np.nan)
    if layout.present.size:
        m = layout.regular
        if policy.reduction is Reduction.MIN and m:
            # every sector holds m beams: fold the m columns of each sector (much faster than
            # reduceat's many short reductions); fmin ignores NaN unless all are NaN
            blocks = cleaned.reshape(frames, layout.n_sectors, m)
            low = blocks[:, :, 0].astype(np.float64)
            for j in range(1, m):
                np.fmin(low, blocks[:, :, j], out=low)
            r[:] = low
        elif policy.reduction is Reduction.MIN:
            r[:, layout.present] = np.fmin.reduceat(cleaned, layout.starts, axis=1)
        elif policy.reduction is Reduction.MEAN:
            capped = np.minimum(cleaned, np.float32(horizon))
            valid = ~np.isnan(capped)
            total = np.add.reduceat(np.where(valid, capped, 0.0), layout.starts, axis=1, dtype=np.float64)
            count = np.add.reduceat(valid, layout.starts, axis=1, dtype=np.int64)
            with np.errstate(invalid="ignore", divide="ignore"):
                r[:, layout.present] = total / count
        else:
            capped = np.minimum(cleaned, np.float32(horizon)).astype(np.float64)
            ends = np.append(layout.starts[1:], cleaned.shape[1])
            for sector, lo, hi in zip(layout.present, layout.starts, ends, strict=True):
                block = capped[:, lo:hi]
                ok = ~np.isnan(block).all(axis=1)
                if ok.any():
                    r[ok, sector] = np.nanmedian(block[ok], axis=1)
    known = ~np.isnan(r)
    np.minimum(r, horizon, out=r)
    fill = horizon if policy.unknown is Unknown.FREE else 0.0
    r[~known] = fill
    return r, known
