"""What a report keeps while a log streams by: bounded, whatever the log's length (numpy only).

- :class:`Timeline` keeps the chosen heading of every configuration in at most ``cap`` time
  bins; when full, neighbouring bins merge (a bin shows its first frame's heading, and is
  blocked when any of its frames was), so a day-long log costs what a minute-long one does.
- :class:`FramePicker` keeps the few frames worth a closer look: where the configurations
  disagree most, where P has its most isolated peak, and any the user asked for.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.engine import BatchResult
from pcavoid.core.records import Batch


class Timeline:
    """Headings (degrees) and blocked flags of C configurations over time, decimated in bins."""

    def __init__(self, n_configs: int, cap: int = 2000) -> None:
        self.cap = cap
        self.stride = 1
        self.time_ns = np.zeros(0, dtype=np.int64)
        self.bin = np.zeros(0, dtype=np.int64)
        self.heading = np.zeros((n_configs, 0))
        self.blocked = np.zeros((n_configs, 0), dtype=bool)

    def add(self, result: BatchResult) -> None:
        b = result.batch
        if len(b) == 0:
            return
        bins = b.frame // self.stride
        starts = np.flatnonzero(np.r_[True, bins[1:] != bins[:-1]])
        heading = np.degrees(result.heading[:, starts])
        blocked = np.logical_or.reduceat(result.blocked, starts, axis=1)
        new_bins = bins[starts]
        times = b.time_ns[starts]
        if self.bin.size and new_bins[0] == self.bin[-1]:  # the batch continues the last bin
            self.blocked[:, -1] |= blocked[:, 0]
            heading, blocked, new_bins, times = heading[:, 1:], blocked[:, 1:], new_bins[1:], times[1:]
        self.time_ns = np.concatenate([self.time_ns, times])
        self.bin = np.concatenate([self.bin, new_bins])
        self.heading = np.concatenate([self.heading, heading], axis=1)
        self.blocked = np.concatenate([self.blocked, blocked], axis=1)
        while self.bin.size > self.cap:
            self._halve()

    def _halve(self) -> None:
        self.stride *= 2
        bins = self.bin // 2
        starts = np.flatnonzero(np.r_[True, bins[1:] != bins[:-1]])
        self.blocked = np.logical_or.reduceat(self.blocked, starts, axis=1)
        self.heading = self.heading[:, starts]
        self.time_ns = self.time_ns[starts]
        self.bin = bins[starts]


@dataclass
class Pick:
    """One frame kept for a closer look, with why."""

    reason: str
    score: float
    batch: Batch  # one frame, arrays copied

    @property
    def frame(self) -> int:
        return int(self.batch.frame[0])

    @property
    def time_ns(self) -> int:
        return int(self.batch.time_ns[0])


def disagreement(result: BatchResult) -> NDArray[np.float64]:
    """Per frame: distinct sectors chosen across configurations, plus heading spread / 1000."""
    sector = result.sector
    srt = np.sort(sector, axis=0)
    distinct = 1 + (np.diff(srt, axis=0) != 0).sum(axis=0)
    h = result.heading
    ok = ~np.isnan(h)
    hi = np.where(ok, h, -np.inf).max(axis=0)
    lo = np.where(ok, h, np.inf).min(axis=0)
    spread = np.where(ok.any(axis=0), hi - lo, 0.0)
    out: NDArray[np.float64] = distinct + np.degrees(spread) / 1000.0
    return out


@dataclass
class FramePicker:
    """Keeps the most disagreeing frame, the most isolated peak, and requested frames or times."""

    frames: tuple[int, ...] = ()
    times: tuple[int, ...] = ()
    picks: dict[str, Pick] = field(default_factory=dict)

    def add(self, result: BatchResult) -> None:
        b = result.batch
        if len(b) == 0:
            return
        if result.sector.shape[0] > 1:
            score = disagreement(result)
            self._best("configurations disagree most", score, b)
        self._best("most isolated peak in P", result.isolation[0], b)
        for f in self.frames:
            hit = np.flatnonzero(b.frame == f)
            if hit.size:
                self.picks[f"frame {f} (asked for)"] = Pick(
                    f"frame {f}, asked for", 0.0, b.take([int(hit[0])])
                )
        for t in self.times:
            row = int(np.argmin(np.abs(b.time_ns - t)))
            dist = float(abs(int(b.time_ns[row]) - t))
            key = f"time {t}"
            old = self.picks.get(key)
            if old is None or dist < old.score:
                self.picks[key] = Pick(f"closest frame to time {t} ns, asked for", dist, b.take([row]))

    def missing_frames(self) -> list[int]:
        """The frames asked for (``frames``) that the log did not have."""
        return [f for f in self.frames if f"frame {f} (asked for)" not in self.picks]

    def _best(self, reason: str, score: NDArray[np.float64], b: Batch) -> None:
        row = int(np.argmax(score))
        value = float(score[row])
        old = self.picks.get(reason)
        if old is None or value > old.score:
            self.picks[reason] = Pick(reason, value, b.take([row]))

    def selected(self) -> list[Pick]:
        """The picks in a stable order, one per frame (a frame picked for two reasons shows once)."""
        seen: dict[int, Pick] = {}
        asked = [p for k, p in self.picks.items() if k.startswith(("frame ", "time "))]
        auto = [p for k, p in self.picks.items() if not k.startswith(("frame ", "time "))]
        for pick in asked + auto:
            if pick.frame in seen:
                seen[pick.frame].reason += f"; {pick.reason}"
            else:
                seen[pick.frame] = Pick(pick.reason, pick.score, pick.batch)
        return sorted(seen.values(), key=lambda p: p.frame)
