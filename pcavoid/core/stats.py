"""What a scan topic holds: counts, rate, geometry and special values (for ``pcavoid info``)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pcavoid.core.records import ScanBatch


@dataclass
class ScanStats:
    """Accumulates figures over the scans of one topic, batch by batch (memory stays flat)."""

    topic: str
    messages: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    beams_min: int | None = None
    beams_max: int | None = None
    angle_lo: float = math.inf
    angle_hi: float = -math.inf
    range_min: float = math.inf
    range_max: float = -math.inf
    readings: int = 0
    nan: int = 0
    pos_inf: int = 0
    neg_inf: int = 0
    zero: int = 0
    out_of_range: int = 0
    frame_ids: set[str] = field(default_factory=set)

    def add(self, batch: ScanBatch) -> None:
        """Count the scans of one batch (one topic, one geometry)."""
        frames, n = batch.ranges.shape
        if frames == 0:
            return
        self.messages += frames
        lo, hi = int(batch.time_ns.min()), int(batch.time_ns.max())
        self.first_ns = lo if self.first_ns is None else min(self.first_ns, lo)
        self.last_ns = hi if self.last_ns is None else max(self.last_ns, hi)
        self.beams_min = n if self.beams_min is None else min(self.beams_min, n)
        self.beams_max = n if self.beams_max is None else max(self.beams_max, n)
        if n:
            end = batch.angle_min + (n - 1) * batch.angle_increment
            self.angle_lo = min(self.angle_lo, batch.angle_min, end)
            self.angle_hi = max(self.angle_hi, batch.angle_min, end)
        self.range_min = min(self.range_min, batch.range_min)
        self.range_max = max(self.range_max, batch.range_max)
        r = np.asarray(batch.ranges)
        self.readings += r.size
        finite = np.isfinite(r)
        self.nan += int(np.count_nonzero(np.isnan(r)))
        self.pos_inf += int(np.count_nonzero(r == np.inf))
        self.neg_inf += int(np.count_nonzero(r == -np.inf))
        self.zero += int(np.count_nonzero(r == 0))
        rmin, rmax = np.float32(batch.range_min), np.float32(batch.range_max)
        self.out_of_range += int(np.count_nonzero(finite & ((r < rmin) | (r > rmax))))
        if len(self.frame_ids) < 16:
            self.frame_ids.add(batch.frame_id)

    @property
    def rate_hz(self) -> float:
        if (
            self.messages < 2
            or self.first_ns is None
            or self.last_ns is None
            or self.last_ns == self.first_ns
        ):
            return math.nan
        return (self.messages - 1) / ((self.last_ns - self.first_ns) * 1e-9)

    def share(self, count: int) -> float:
        return count / self.readings if self.readings else math.nan
