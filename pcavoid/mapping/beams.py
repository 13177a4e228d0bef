"""A batch of scans as beams: one end point per beam in the sensor frame, and whether it is a
return. :mod:`pcavoid.mapping.grid` folds them into the occupancy grid.

Readings are read as REP 117 and the rest of pcavoid read them (docs/decisions.md): a reading
in ``[range_min, range_max)`` is a return; ``+inf`` or a reading at ``range_max`` is no return,
free space up to the free range; NaN, ``-inf`` and readings below ``range_min`` say nothing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pcavoid.errors import ConfigError

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class Beams:
    """A batch of S scans of up to B beams, in each scan's sensor frame.

    ``ends`` (S, B, 2), metres: a return's point, or for a beam with no return the point at the
    free range; NaN for a beam that says nothing (an invalid reading, or padding when the scans
    have different beam counts). ``hit`` (S, B): True where ``ends`` is a return.
    """

    ends: FloatArray
    hit: BoolArray

    def __post_init__(self) -> None:
        ends = np.ascontiguousarray(self.ends, dtype=np.float64)
        hit = np.ascontiguousarray(self.hit, dtype=np.bool_)
        if ends.ndim != 3 or ends.shape[2] != 2 or hit.shape != ends.shape[:2]:
            raise ConfigError(f"beams need ends (S, B, 2) and hit (S, B); got {ends.shape} and {hit.shape}.")
        hit = hit & np.isfinite(ends).all(axis=2)
        for name, value in (("ends", ends), ("hit", hit)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    def __len__(self) -> int:
        return int(self.ends.shape[0])


def beams_from_ranges(
    ranges: ArrayLike,
    angles: ArrayLike,
    range_max: float,
    *,
    range_min: float = 0.0,
    free_range: float | None = None,
) -> Beams:
    """Beams from LaserScan readings, read as REP 117 and the rest of pcavoid read them.

    Args:
        ranges: (S, B) metres.
        angles: (B,) or (S, B) beam bearings in the sensor frame, radians.
        range_max, range_min: the sensor's limits.
        free_range: how far a beam with no return is free (default ``range_max``); a shorter one
            keeps the map from growing through windows and doors.

    A reading in ``[range_min, range_max)`` is a return; ``+inf`` or a reading at or beyond
    ``range_max`` is no return, free up to ``free_range``; NaN, ``-inf`` and readings below
    ``range_min`` say nothing and are dropped.
    """
    r = np.asarray(ranges, dtype=np.float64)
    if r.ndim != 2:
        raise ConfigError(f"ranges must be (scans, beams); got shape {r.shape}.")
    a = np.broadcast_to(np.asarray(angles, dtype=np.float64), r.shape) if r.size else np.zeros(r.shape)
    if not (math.isfinite(range_max) and range_max > 0.0 and 0.0 <= range_min <= range_max):
        raise ConfigError(f"need 0 <= range_min <= range_max, finite; got {range_min} and {range_max}.")
    reach = range_max if free_range is None else float(free_range)
    if not (math.isfinite(reach) and reach > 0.0):
        raise ConfigError(f"free_range must be a positive number of metres; got {free_range}.")
    with np.errstate(invalid="ignore"):
        hit = (r >= range_min) & (r < range_max)
        free = (r >= range_max) & ~np.isnan(r)
    length = np.where(hit, r, np.where(free, min(reach, range_max), np.nan))
    ends = np.stack([length * np.cos(a), length * np.sin(a)], axis=-1)
    return Beams(ends, np.asarray(hit, dtype=np.bool_))


def beams_from_points(points: Sequence[ArrayLike] | ArrayLike) -> Beams:
    """Beams from returns as points: a sequence of S arrays (N_i, 2), or one (S, B, 2) array,
    in the sensor frame (metres). Every finite point is a return; non-finite rows are dropped.
    Shorter scans are padded with NaN."""
    if isinstance(points, np.ndarray) and points.ndim == 3:
        ends = np.asarray(points, dtype=np.float64)
    else:
        scans = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in points]  # type: ignore[union-attr]
        width = max((len(p) for p in scans), default=0)
        ends = np.full((len(scans), width, 2), np.nan)
        for i, p in enumerate(scans):
            ends[i, : len(p)] = p
    return Beams(ends, np.asarray(np.isfinite(ends).all(axis=-1), dtype=np.bool_))
