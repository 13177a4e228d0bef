"""Frames fused from several sensors: every reading a point about the robot's centre.

A :class:`FusedBatch` holds, per frame, the readings of every sensor that was fresh at the
clock's tick, each with the direction it points in and the position of its sensor in the base
frame. Cleaning (REP 117, per sensor's own limits) happens at evaluation time, as for a single
scan, so the binning policy's no-return switches apply. A reading becomes a point
``sensor + d * (cos phi, sin phi)``; sectors, R and P are then taken about the base frame's
origin. A sensor at the origin keeps its bearings and ranges as they are, so a single sensor
mounted there gives the very decisions of an unfused replay.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.records import Binned, FrameRows, Points, corridor_binned
from pcavoid.core.robot import outline_sizes
from pcavoid.core.sectors import BinningPolicy, NoReturn, Reduction, SectorGrid, Unknown
from pcavoid.errors import ConfigError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Body:
    """The robot's body about the base frame's origin, for the self-filter (``--body``): a
    ``length`` x ``width`` rectangle (x forward), or a circle of ``radius``. Readings inside it
    are the robot's own returns. (The outline the robot drives with, for collisions and the
    corridor, is :class:`pcavoid.core.robot.Footprint`.)"""

    length: float = 0.0
    width: float = 0.0
    radius: float | None = None

    @classmethod
    def parse(cls, value: object, what: str = "--body") -> Body:
        """``LENGTHxWIDTH`` or a radius, or ``{length, width}`` / ``{radius}`` (metres)."""
        return cls(**outline_sizes(value, what))

    def contains(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.bool_]:
        if self.radius is not None:
            out: NDArray[np.bool_] = np.hypot(x, y) <= self.radius
            return out
        inside: NDArray[np.bool_] = (np.abs(x) <= self.length / 2) & (np.abs(y) <= self.width / 2)
        return inside


@dataclass(frozen=True)
class FusedBatch(FrameRows):
    """Fused frames, shape (F, P) per array: ``P`` readings per frame at most (``present`` marks
    the real ones; the rest is padding).

    ``phi`` is each reading's direction in the base frame (radians), ``ox``/``oy`` its sensor's
    position (metres), ``raw`` the reading as recorded (REP 117), ``rmin``/``rmax`` its sensor's
    limits. ``sources`` names the fused sensors.
    """

    topic: str
    frame_id: str
    sources: tuple[str, ...]
    phi: NDArray[np.float64]
    ox: NDArray[np.float64]
    oy: NDArray[np.float64]
    raw: NDArray[np.float32]
    rmin: NDArray[np.float32]
    rmax: NDArray[np.float32]
    present: NDArray[np.bool_]
    time_ns: NDArray[np.int64]
    stamp_ns: NDArray[np.int64]
    frame: NDArray[np.int64]

    PER_FRAME: ClassVar[tuple[str, ...]] = (
        *("phi", "ox", "oy", "raw", "rmin", "rmax", "present"),
        *("time_ns", "stamp_ns", "frame"),
    )

    @property
    def size_label(self) -> str:
        return f"{len(self.sources)} sensors fused"

    @property
    def max_range(self) -> float:
        hi = self.rmax[self.present]
        return float(hi.max()) if hi.size else 0.0

    def _cleaned(
        self, policy: BinningPolicy, counted: NDArray[np.bool_] | None = None
    ) -> tuple[NDArray[np.float32], int, int]:
        """REP 117 per reading with its sensor's limits; NaN = dropped (or padding). A "too
        close" reading (-inf) is an echo at its sensor's ``range_min`` along its beam. The
        drops are counted over ``counted`` (default: every reading)."""
        v = np.array(self.raw, dtype=np.float32, copy=True)
        present = self.present
        counted = present if counted is None else counted & present
        nan = np.isnan(v) & counted
        bad = ~((v >= self.rmin) & (v <= self.rmax))
        posinf = np.isposinf(v)
        neginf = np.isneginf(v)
        zero = (v == 0) & (NoReturn.ZERO in policy.no_return)
        out_of_range = int(np.count_nonzero(bad & counted & ~nan & ~posinf & ~neginf & ~zero))
        every_nan = np.isnan(v)
        v[bad] = np.nan
        v[posinf | zero] = self.rmax[posinf | zero]
        v[neginf] = self.rmin[neginf]
        if NoReturn.NAN in policy.no_return:
            v[every_nan] = self.rmax[every_nan]
            dropped_nan = 0
        else:
            dropped_nan = int(np.count_nonzero(nan))
        v[~present] = np.nan
        return v, dropped_nan, out_of_range

    def _polar(self, values: NDArray[np.float32]) -> tuple[FloatArray, FloatArray]:
        """(bearing, distance) of every reading about the base frame's origin; a sensor at the
        origin keeps its direction and range exactly."""
        d = values.astype(np.float64)
        bearing = np.array(self.phi, dtype=np.float64)
        dist = d.copy()
        off = (self.ox != 0) | (self.oy != 0)
        if off.any():
            px = self.ox[off] + d[off] * np.cos(self.phi[off])
            py = self.oy[off] + d[off] * np.sin(self.phi[off])
            bearing[off] = np.arctan2(py, px)
            dist[off] = np.hypot(px, py)
        return bearing, dist

    def sector_ranges(self, grids: Sequence[SectorGrid], policy: BinningPolicy) -> Binned:
        """R per grid: the nearest point in each sector (capped at the horizon)."""
        if policy.reduction is Reduction.CORRIDOR:
            return corridor_binned(self, grids, policy)
        if policy.reduction is not Reduction.MIN:
            raise ConfigError(
                f"--reduction {policy.reduction.value} is not for fused frames (min or corridor)"
            )
        horizon = self.horizon(policy)
        # the counts are of the readings whose beams point into the field of view, as a scan's
        toward = self.present.copy()
        if grids:
            toward &= grids[0].sector_of(self.phi.ravel()).reshape(self.phi.shape) >= 0
        values, dropped_nan, out_of_range = self._cleaned(policy, toward)
        bearing, dist = self._polar(values)
        frames = len(self)
        valid = ~np.isnan(dist)
        rows = np.broadcast_to(np.arange(frames)[:, None], dist.shape)[valid]
        ranges, known = [], []
        for grid in grids:
            sec = grid.sector_of(bearing[valid])
            inside = sec >= 0
            flat = np.full(frames * grid.n, np.inf)
            np.minimum.at(flat, rows[inside] * grid.n + sec[inside], dist[valid][inside])
            r = flat.reshape(frames, grid.n)
            k = np.isfinite(r)
            np.minimum(r, horizon, out=r)
            r[~k] = horizon if policy.unknown is Unknown.FREE else 0.0
            ranges.append(r)
            known.append(k)
        return Binned(ranges, known, int(np.count_nonzero(toward)), dropped_nan, out_of_range)

    def points(self, policy: BinningPolicy, per_cone: int = 9) -> Points:
        """Every reading as a point about the base frame's origin (``per_cone`` does not apply:
        a cone is already an arc of readings)."""
        values, _, _ = self._cleaned(policy)
        bearing, dist = self._polar(values)
        obstacle = ~np.isnan(values) & (values < self.rmax)
        return Points(bearing, dist.astype(np.float32), obstacle)
