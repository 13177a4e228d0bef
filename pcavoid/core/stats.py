"""What a scan topic holds: counts, rate, geometry and special values (for ``pcavoid info``)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pcavoid.core.records import Scan


@dataclass
class ScanStats:
    """Accumulates figures over the scans of one topic; :meth:`add` one scan at a time."""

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
    frame_ids: set[str] | None = None

    def add(self, scan: Scan) -> None:
        n = int(scan.ranges.shape[0])
        self.messages += 1
        t = scan.time_ns
        self.first_ns = t if self.first_ns is None else min(self.first_ns, t)
        self.last_ns = t if self.last_ns is None else max(self.last_ns, t)
        self.beams_min = n if self.beams_min is None else min(self.beams_min, n)
        self.beams_max = n if self.beams_max is None else max(self.beams_max, n)
        if n:
            end = scan.angle_min + (n - 1) * scan.angle_increment
            self.angle_lo = min(self.angle_lo, scan.angle_min, end)
            self.angle_hi = max(self.angle_hi, scan.angle_min, end)
        self.range_min = min(self.range_min, scan.range_min)
        self.range_max = max(self.range_max, scan.range_max)
        r = np.asarray(scan.ranges)
        self.readings += n
        finite = np.isfinite(r)
        self.nan += int(np.isnan(r).sum())
        self.pos_inf += int((r == np.inf).sum())
        self.neg_inf += int((r == -np.inf).sum())
        self.zero += int((r == 0).sum())
        self.out_of_range += int((finite & ((r < scan.range_min) | (r > scan.range_max))).sum())
        if self.frame_ids is None:
            self.frame_ids = set()
        if len(self.frame_ids) < 16:
            self.frame_ids.add(scan.frame_id)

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
