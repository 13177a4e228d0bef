"""Running per-configuration summaries of a replay, updated batch by batch (memory is flat)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.decision import NO_SECTOR
from pcavoid.core.engine import BatchResult


@dataclass(frozen=True)
class ConfigSummary:
    """What one configuration did over one topic of a log.

    ``switches`` counts consecutive frame pairs, both with a sector, whose sector differs;
    ``agreement`` is the share of frames whose sector equals greedy's at the same alpha, beta and
    width (frames where both find no sector agree).
    """

    topic: str
    frames: int
    blocked: int
    mean_abs_heading_deg: float
    switches: int
    agreement: float


class SummaryAccumulator:
    """Accumulates :class:`ConfigSummary` figures for C configurations of one topic."""

    def __init__(self, topic: str, n_configs: int) -> None:
        self.topic = topic
        self.frames = 0
        self.blocked = np.zeros(n_configs, dtype=np.int64)
        self.abs_heading_sum = np.zeros(n_configs)
        self.heading_count = np.zeros(n_configs, dtype=np.int64)
        self.switches = np.zeros(n_configs, dtype=np.int64)
        self.agree = np.zeros(n_configs, dtype=np.int64)
        self._last: NDArray[np.intp] = np.full(n_configs, NO_SECTOR, dtype=np.intp)

    def update(self, result: BatchResult) -> None:
        frames = result.sector.shape[1]
        if frames == 0:
            return
        self.frames += frames
        self.blocked += result.blocked.sum(axis=1)
        ok = ~result.blocked
        self.abs_heading_sum += np.where(ok, np.abs(result.heading), 0.0).sum(axis=1)
        self.heading_count += ok.sum(axis=1)
        seq = np.concatenate([self._last[:, None], result.sector], axis=1)
        both = (seq[:, 1:] != NO_SECTOR) & (seq[:, :-1] != NO_SECTOR)
        self.switches += (both & (seq[:, 1:] != seq[:, :-1])).sum(axis=1)
        self.agree += (result.sector == result.greedy_sector).sum(axis=1)
        self._last = result.sector[:, -1].copy()

    def summaries(self) -> list[ConfigSummary]:
        out = []
        for i in range(self.blocked.shape[0]):
            count = int(self.heading_count[i])
            out.append(
                ConfigSummary(
                    topic=self.topic,
                    frames=self.frames,
                    blocked=int(self.blocked[i]),
                    mean_abs_heading_deg=float(np.degrees(self.abs_heading_sum[i] / count))
                    if count
                    else float("nan"),
                    switches=int(self.switches[i]),
                    agreement=float(self.agree[i] / self.frames) if self.frames else float("nan"),
                )
            )
        return out
