"""Sonar (and infrared) readings: each covers a cone, and sets R_i for every sector it overlaps.

ALGORITHM.md section 1: a sensor_msgs/Range reading covers its whole ``field_of_view`` about
the sensor's axis and sets ``R_i = min(R_i, range)`` for every sector the cone overlaps.
Numpy only, vectorised over frames (F) and sensors (S).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.sectors import BinningPolicy, NoReturn, SectorGrid, Unknown

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Overlaps of a cone with a sector smaller than this (radians) are round-off, not overlaps.
EDGE_TOLERANCE = 1e-6


def clean_readings(
    values: FloatArray,
    range_min: FloatArray,
    range_max: FloatArray,
    policy: BinningPolicy,
    reported: BoolArray | None = None,
) -> tuple[FloatArray, int, int]:
    """REP 117 for Range readings, shape (F, S); ``reported`` False where a sensor did not report
    (its value is NaN then too; a reported NaN is an invalid reading, or no return with
    ``NoReturn.NAN``).

    A reading equal to ``max_range`` (no echo, as sonar drivers write it) or ``+inf`` is free
    space at ``max_range``; ``-inf`` is an obstacle at the sensor; other readings outside
    ``[min_range, max_range]`` are dropped. Returns (values, dropped NaN, dropped out of range),
    counting only readings that were reported.
    """
    v = np.array(values, dtype=np.float64, copy=True)
    seen = np.ones(v.shape, dtype=bool) if reported is None else np.asarray(reported, dtype=bool)
    lo = np.broadcast_to(range_min, v.shape)
    hi = np.broadcast_to(range_max, v.shape)
    nan = np.isnan(v) & seen
    bad = ~((v >= lo) & (v <= hi))
    v[bad] = np.nan
    free = (values == np.inf) | ((NoReturn.ZERO in policy.no_return) & (values == 0))
    if NoReturn.NAN in policy.no_return:
        free |= nan
    v[free] = hi[free]
    v[values == -np.inf] = 0.0
    dropped_nan = 0 if NoReturn.NAN in policy.no_return else int(np.count_nonzero(nan))
    out_of_range = int(np.count_nonzero(bad & seen & ~nan & ~np.isinf(values) & ~free))
    return v, dropped_nan, out_of_range


def cone_sector_ranges(
    center: FloatArray,
    half_width: FloatArray,
    values: FloatArray,
    grid: SectorGrid,
    policy: BinningPolicy,
    horizon: float,
) -> tuple[FloatArray, BoolArray]:
    """Sector ranges from cones.

    Args:
        center: each sensor's axis in the robot frame, radians, shape (S,).
        half_width: half of each sensor's field of view, radians, shape (S,).
        values: cleaned readings, metres, shape (F, S); NaN = no valid reading.
        grid: the sectors; policy: the unknown-sector rule; horizon: the cap, metres.

    Returns ``(R, known)``, shape (F, n): a sector is known when a valid cone overlaps it.
    A cone that reaches into a sector by less than :data:`EDGE_TOLERANCE` does not overlap it:
    an edge on a sector boundary (a 30 deg cone every 22.5 deg on 5 deg sectors) must not
    depend on the last bits of the mount's yaw (a TF quaternion) or of the float32 field of view.
    """
    rel = grid.centers[None, :] + grid.reference - np.asarray(center, dtype=np.float64)[:, None]  # (S, n)
    rel = (rel + math.pi) % (2 * math.pi) - math.pi
    reach = np.asarray(half_width, dtype=np.float64)[:, None] + grid.width / 2 - EDGE_TOLERANCE
    overlap = np.abs(rel) < reach  # (S, n)
    vals = np.where(np.isnan(values), np.inf, values)  # (F, S)
    per = np.where(overlap[None, :, :], vals[:, :, None], np.inf)  # (F, S, n)
    r = per.min(axis=1)
    known = np.isfinite(r)
    r = np.minimum(r, horizon)
    r[~known] = horizon if policy.unknown is Unknown.FREE else 0.0
    return r, known
