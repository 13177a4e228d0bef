"""Decision quality, measured from the raw beams (ALGORITHM.md section 6). Pure numpy.

Every figure is accumulated batch by batch in fixed-size arrays (sums and histograms), so memory
does not grow with the log, and accumulators of several logs add up into pooled figures.

Definitions (also in docs/metrics.md):

- **clearance**: the free distance along the chosen heading inside a corridor of the robot's
  width: the nearest obstacle beam whose point lies ahead along the heading and within half
  the width of its centre line, capped at the horizon. Mean and 5th percentile over the frames
  with a heading.
- **regret**: the best such clearance over all sector centres of the frame, minus the chosen
  one (0 = the avoider took the roomiest corridor it could).
- **jitter**: ``|heading change|`` between consecutive frames that both have a heading, mean and
  95th percentile; **switch rate**: the share of those frame pairs whose sector changes.
- **spike rate** (susceptibility): a spurious max-range reading is injected into one sector per
  frame (chosen by a seeded hash of the frame number); the share of frames whose decision moves
  to it, among the frames where the injection changes that sector and it was not chosen anyway.
- **blocked rate**: the share of frames with status ``blocked``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Final

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: Clearance histograms: 1 cm bins up to this many metres (a longer clearance counts in the last).
CLEARANCE_BINS_M: Final = 0.01
CLEARANCE_MAX_M: Final = 200.0


def corridor_clearance(
    x: NDArray[np.floating],
    y: NDArray[np.floating],
    obstacle: NDArray[np.bool_],
    headings: FloatArray,
    half_width: float,
    horizon: float,
    chunk: int = 32,
) -> FloatArray:
    """Free distance along each heading in a corridor of ``2 * half_width``, per frame.

    Args:
        x, y: beam end points in the robot frame, metres, shape (F, B).
        obstacle: which beams hit something (not NaN, not "no return"), shape (F, B).
        headings: candidate headings, radians, shape (H,).
        half_width: half the robot's width, metres.
        horizon: the cap, metres (also the value when nothing is in the corridor).

    Returns:
        shape (F, H), metres (the horizon everywhere for a scan without beams).

    Works on at most ``chunk`` frames and :data:`CLEARANCE_CELLS` (frame, beam, heading) cells
    at a time, so memory stays flat for scans of any beam count.
    """
    # along = (x, y) . (cos h, sin h); lateral = (x, y) . (-sin h, cos h): two small matmuls
    to_along = np.stack([np.cos(headings), np.sin(headings)]).astype(np.float32)  # (2, H)
    to_lateral = np.stack([-np.sin(headings), np.cos(headings)]).astype(np.float32)
    frames, beams = x.shape
    hw, cap = np.float32(half_width), np.float32(horizon)
    out = np.full((frames, headings.size), cap, dtype=np.float32)
    per_frame = max(1, beams * headings.size)
    chunk = max(1, min(chunk, CLEARANCE_CELLS // per_frame))
    span = max(1, min(beams, CLEARANCE_CELLS // max(1, chunk * headings.size)))
    for lo in range(0, frames, chunk):
        for b0 in range(0, beams, span):
            cols = slice(b0, b0 + span)
            xy = np.stack([x[lo : lo + chunk, cols], y[lo : lo + chunk, cols]], axis=-1).astype(np.float32)
            along = xy @ to_along  # (f, b, H)
            lateral = np.abs(xy @ to_lateral)
            inside = (lateral <= hw) & (along >= 0) & obstacle[lo : lo + chunk, cols, None]
            nearest = np.where(inside, along, cap).min(axis=1)
            out[lo : lo + chunk] = np.minimum(out[lo : lo + chunk], nearest)
    result: FloatArray = np.minimum(out, cap).astype(np.float64)
    return result


#: Cells (frames x beams x headings) :func:`corridor_clearance` works on at once (16 MiB each).
CLEARANCE_CELLS = 1 << 22


def spike_sectors(seed: int, frames: NDArray[np.int64], n: int) -> NDArray[np.intp]:
    """A sector per frame for the spike injection: a stateless hash of (seed, frame) mod n.

    The same frame gets the same sector however the log is batched (splitmix64).
    """
    with np.errstate(over="ignore"):  # uint64 arithmetic wraps, as the hash means it to
        z = frames.astype(np.uint64) + np.uint64(seed % 2**64) * np.uint64(0x9E3779B97F4A7C15)
        z = z + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    sectors: NDArray[np.intp] = (z % np.uint64(n)).astype(np.intp)
    return sectors


def _hist_quantile(hist: NDArray[np.int64], q: float, bin_width: float) -> float:
    """The ``q`` quantile of histogrammed values, rounded down to its bin's lower edge."""
    total = int(hist.sum())
    if total == 0:
        return math.nan
    cum = np.cumsum(hist)
    i = int(np.searchsorted(cum, q * total, side="left"))
    return round(i * bin_width, 9)


@dataclass
class MetricSums:
    """Additive per-configuration accumulators (shape (C,) or (C, bins)); add two to pool them."""

    frames: NDArray[np.int64]
    blocked: NDArray[np.int64]
    with_heading: NDArray[np.int64]
    clearance_sum: FloatArray
    clearance_hist: NDArray[np.int64]
    regret_sum: FloatArray
    pairs: NDArray[np.int64]
    switches: NDArray[np.int64]
    jitter_sum: FloatArray
    jitter_hist: NDArray[np.int64]  # |delta heading| in 0.5 deg bins up to 360
    spike_eligible: NDArray[np.int64]
    spike_jumps: NDArray[np.int64]
    compute_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    compute_frames: int = 0

    @classmethod
    def zeros(cls, n_configs: int) -> MetricSums:
        def i() -> NDArray[np.int64]:
            return np.zeros(n_configs, dtype=np.int64)

        def f() -> FloatArray:
            return np.zeros(n_configs)

        return cls(
            frames=i(),
            blocked=i(),
            with_heading=i(),
            clearance_sum=f(),
            clearance_hist=np.zeros((n_configs, int(CLEARANCE_MAX_M / CLEARANCE_BINS_M) + 1), dtype=np.int64),
            regret_sum=f(),
            pairs=i(),
            switches=i(),
            jitter_sum=f(),
            jitter_hist=np.zeros((n_configs, 721), dtype=np.int64),
            spike_eligible=i(),
            spike_jumps=i(),
            compute_s=f(),
        )

    def __add__(self, other: MetricSums) -> MetricSums:
        fields = {k: getattr(self, k) + getattr(other, k) for k in self.__dataclass_fields__}
        return MetricSums(**fields)

    def values(self, i: int) -> dict[str, float]:
        """The figures of configuration ``i`` (NaN where there is nothing to measure)."""

        def ratio(a: float, b: float) -> float:
            return a / b if b else math.nan

        return {
            "frames": float(self.frames[i]),
            "clearance_mean": ratio(float(self.clearance_sum[i]), float(self.with_heading[i])),
            "clearance_p5": _hist_quantile(self.clearance_hist[i], 0.05, CLEARANCE_BINS_M),
            "regret_mean": ratio(float(self.regret_sum[i]), float(self.with_heading[i])),
            "jitter_mean_deg": ratio(float(self.jitter_sum[i]), float(self.pairs[i])),
            "jitter_p95_deg": _hist_quantile(self.jitter_hist[i], 0.95, 0.5),
            "switch_rate": ratio(float(self.switches[i]), float(self.pairs[i])),
            "spike_rate": ratio(float(self.spike_jumps[i]), float(self.spike_eligible[i])),
            "blocked_rate": ratio(float(self.blocked[i]), float(self.frames[i])),
            "compute_us": ratio(float(self.compute_s[i]) * 1e6, float(self.compute_frames)),
        }


#: Each metric and whether larger is better (for ranking).
METRICS: Final = {
    "clearance_mean": True,
    "clearance_p5": True,
    "regret_mean": False,
    "jitter_mean_deg": False,
    "jitter_p95_deg": False,
    "switch_rate": False,
    "spike_rate": False,
    "blocked_rate": False,
    "compute_us": False,
}


def histogram_add(
    hist: NDArray[np.int64], values: FloatArray, mask: NDArray[np.bool_], bin_width: float
) -> None:
    """Add ``values[c, f]`` where ``mask`` to row ``c`` of ``hist`` (bins of ``bin_width``)."""
    n_bins = hist.shape[1]
    # + 1e-9: a value that is a whole number of bins (a heading change of one sector) must not
    # fall into the bin below through float round-off
    idx = np.clip(np.floor(np.nan_to_num(values) / bin_width + 1e-9).astype(np.int64), 0, n_bins - 1)
    rows = np.broadcast_to(np.arange(hist.shape[0])[:, None], idx.shape)
    np.add.at(hist, (rows[mask], idx[mask]), 1)
