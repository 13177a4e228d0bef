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

:class:`MetricAccumulator` computes them for every configuration of an
:class:`~pcavoid.core.engine.Evaluator`, batch by batch; :func:`ranking` orders the
configurations by one of them.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Final

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.clearance import abs_cos
from pcavoid.core.engine import BatchResult, Evaluator, GroupWork
from pcavoid.core.records import Batch
from pcavoid.errors import ConfigError

FloatArray = NDArray[np.float64]

#: Clearance histograms: 1 cm bins up to this many metres (a longer clearance counts in the last).
CLEARANCE_BINS_M: Final = 0.01
CLEARANCE_MAX_M: Final = 200.0


#: Cells (points x headings) :class:`Corridors` works on at once (16 MiB per float32 array).
CLEARANCE_CELLS = 1 << 22
#: Slack of the search for far points (radians, and relative to the corridor's half width):
#: far more than float32 round-off of the points, bearings and headings (about 1e-7), so that
#: the search never leaves out a point that the exact test would count.
SEARCH_SLACK_RAD: Final = 1e-3
SEARCH_SLACK_REL: Final = 1e-2


class Corridors:
    """The obstacle points of a batch, ready for their corridor clearance along any headings.

    The free distance along heading ``h`` in a corridor of ``2 * half_width``, per frame: the
    nearest ``along`` of the obstacle points with ``along >= 0`` and ``|lateral| <= half_width``,
    where ``along = (x, y) . (cos h, sin h)`` and ``lateral = (x, y) . (-sin h, cos h)`` in
    float32, capped at the horizon (also the value when nothing is in the corridor).

    A point ``r`` metres out can only be in a corridor whose heading is within
    ``asin(half_width / r)`` of its bearing. With ``bearings`` (each column's direction, for
    points that lie on one ray per column: beams, the arcs of cones), the points at least
    :attr:`far_m` out are tested only against the headings near their column's bearing (a run
    of columns sorted by bearing per block of headings); the nearer points, and any point off
    its column's ray, against every heading. :attr:`far_m` is chosen per batch for the least
    work. Points that cannot come nearer than the horizon are left out. Every (point, heading)
    pair that can be inside is tested with the brute force's float32 arithmetic (2-D matrix
    products), so the result is the brute force's, bit for bit; only the work shrinks.

    Args:
        x, y: point coordinates in the robot frame, metres, shape (F, P).
        obstacle: which points are obstacles (not NaN, not "no return"), shape (F, P).
        half_width: half the robot's width, metres.
        horizon: the cap, metres.
        bearings: the direction of each column's points, radians, shape (P,) (optional).
    """

    def __init__(
        self,
        x: NDArray[np.floating],
        y: NDArray[np.floating],
        obstacle: NDArray[np.bool_],
        half_width: float,
        horizon: float,
        *,
        rays: tuple[FloatArray, NDArray[np.float32]] | None = None,
        far_m: float | None = None,
    ) -> None:
        x32, y32 = np.asarray(x, dtype=np.float32), np.asarray(y, dtype=np.float32)
        self.frames = int(x32.shape[0])
        self.hw, self.cap = np.float32(half_width), np.float32(horizon)
        self.slack_hw = float(self.hw) * (1 + SEARCH_SLACK_REL)
        reach = float(self.cap) * (1 + SEARCH_SLACK_REL) + SEARCH_SLACK_REL
        # along < horizon and |lateral| <= half_width need r < sqrt(horizon^2 + half_width^2)
        limit = np.float32(math.hypot(reach, self.slack_hw))
        obstacle = np.asarray(obstacle, dtype=bool)
        self.far_m = math.inf
        if rays is None:
            with np.errstate(over="ignore", invalid="ignore"):
                useful = obstacle & (x32 * x32 + y32 * y32 < limit * limit)
            far = np.zeros(useful.shape, dtype=bool)
        else:
            bearings, distances = rays
            useful = obstacle & (np.abs(distances) < limit)
            far = self._split(useful, distances, bearings, far_m)
        self.near_frame, cols = np.nonzero(useful & ~far)  # in frame order
        self.near_xy = np.stack([x32[self.near_frame, cols], y32[self.near_frame, cols]], axis=-1)
        if math.isfinite(self.far_m):
            # the far points by column in ring order, then by frame: (R, F, 2); NaN but for the
            # far points (NaN is never inside a corridor)
            nan = np.float32(np.nan)
            self.far_ring = np.empty((self.ring_c.size, self.frames, 2), dtype=np.float32)
            self.far_ring[..., 0] = np.where(far, x32, nan).T[self.ring_c]
            self.far_ring[..., 1] = np.where(far, y32, nan).T[self.ring_c]

    @classmethod
    def of_rays(
        cls,
        bearings: FloatArray,
        distances: NDArray[np.floating],
        obstacle: NDArray[np.bool_],
        half_width: float,
        horizon: float,
        far_m: float | None = None,
    ) -> Corridors:
        """Points ``distances[f, p]`` out along ``bearings[p]`` (beams, the arcs of cones):
        ``x = d * cos(bearing)``, ``y = d * sin(bearing)`` in float32. ``far_m`` fixes
        :attr:`far_m` (metres, > 0) instead of choosing it for the least work."""
        b = np.asarray(bearings, dtype=np.float64)
        d = np.asarray(distances, dtype=np.float32)
        x, y = d * np.cos(b).astype(np.float32), d * np.sin(b).astype(np.float32)
        return cls(x, y, obstacle, half_width, horizon, rays=(b, d), far_m=far_m)

    def _split(
        self,
        useful: NDArray[np.bool_],
        distances: NDArray[np.float32],
        bearings: FloatArray,
        far_m: float | None,
    ) -> NDArray[np.bool_]:
        """Choose :attr:`far_m`, sort the columns by bearing, and return the far points.

        A point ``d >= far_m`` out along its ray lies within float32 round-off (1e-7 rad) of
        the ray's bearing; a point at a negative distance lies behind it and stays near.
        """
        finite = np.isfinite(bearings)
        on_ray = useful & finite
        if far_m is None:
            sorted_b = np.sort(np.mod(bearings[finite], 2 * math.pi))
            far_m = self._choose_far(useful, on_ray, distances, sorted_b)
        elif not far_m > 0:
            raise ValueError(f"far_m must be a positive distance, got {far_m}")
        self.far_m = far_m
        if not math.isfinite(self.far_m):
            return np.zeros(useful.shape, dtype=bool)
        wrapped = np.mod(bearings, 2 * math.pi)
        columns = np.flatnonzero(finite)
        columns = columns[np.argsort(wrapped[columns], kind="stable")]
        b = wrapped[columns]
        # The columns by bearing in [0, 2 pi), with those within a window of 0 again on either
        # side: the window about any block of headings in [0, 2 pi) (see _far_into) is one run.
        ext = self._window(self.far_m) + SEARCH_SLACK_RAD
        head, tail = b >= 2 * math.pi - ext, b <= ext
        self.ring_b = np.concatenate([b[head] - 2 * math.pi, b, b[tail] + 2 * math.pi])
        self.ring_c = np.concatenate([columns[head], columns, columns[tail]])
        far: NDArray[np.bool_] = on_ray & (distances >= np.float32(self.far_m))
        return far

    def _choose_far(
        self,
        useful: NDArray[np.bool_],
        on_ray: NDArray[np.bool_],
        out: NDArray[np.float32],
        sorted_b: FloatArray,
    ) -> float:
        """The far distance of the least work per frame and heading (inf: no far points):
        the near points, plus the columns in a heading's window (twice: blocks widen it)."""
        if sorted_b.size == 0 or not on_ray.any():
            return math.inf
        frames = max(1, self.frames)
        candidates = self.slack_hw * 2.0 ** (np.arange(2, 19) / 2)  # 2 to 512 half widths
        sample = out[on_ray][::7]  # an estimate is enough
        below = np.cumsum(np.bincount(np.searchsorted(candidates, sample), minlength=candidates.size + 1))
        scale = np.count_nonzero(on_ray) / max(1, sample.size)
        always_near = np.count_nonzero(useful) - np.count_nonzero(on_ray)
        best, best_cost = math.inf, np.count_nonzero(useful) / frames  # every point near
        for i, far_m in enumerate(candidates):
            near = always_near + below[i] * scale
            w = self._window(float(far_m))
            in_window = float(np.mean(np.searchsorted(sorted_b, sorted_b + 2 * w) - np.arange(sorted_b.size)))
            cost = near / frames + 2 * in_window
            if cost < best_cost:
                best, best_cost = float(far_m), cost
        return best

    def _window(self, far_m: float) -> float:
        """Half-angle about a heading that holds the bearing of every far point its corridor can hold."""
        return math.asin(min(1.0, self.slack_hw / far_m)) + SEARCH_SLACK_RAD

    def clearance(self, headings: FloatArray, rows: NDArray[np.bool_] | None = None) -> FloatArray:
        """Free distance along each heading (radians, shape (H,)), per frame: shape (F, H),
        metres; with ``rows`` (F,), of those frames only (the same values)."""
        headings = np.asarray(headings, dtype=np.float64)
        to_along = np.stack([np.cos(headings), np.sin(headings)]).astype(np.float32)  # (2, H)
        to_lateral = np.stack([-np.sin(headings), np.cos(headings)]).astype(np.float32)
        frames: NDArray[np.intp] | None = None
        near_frame, near_xy = self.near_frame, self.near_xy
        if rows is not None:
            frames = np.flatnonzero(rows)
            keep = rows[near_frame]
            near_frame, near_xy = (np.cumsum(rows) - 1)[near_frame[keep]], near_xy[keep]
        shape = (self.frames if frames is None else frames.size, headings.size)
        out = np.full(shape, self.cap, dtype=np.float32)
        self._near_into(out, near_frame, near_xy, to_along, to_lateral)
        if math.isfinite(self.far_m):
            self._far_into(out, frames, headings, to_along, to_lateral)
        result: FloatArray = np.minimum(out, self.cap).astype(np.float64)
        return result

    def _nearest(
        self,
        xy: NDArray[np.float32],
        to_along: NDArray[np.float32],
        to_lateral: NDArray[np.float32],
        ahead: bool = True,
    ) -> NDArray[np.float32]:
        """``along`` of each point (..., 2) and heading (..., H) where it is inside the corridor,
        else the cap. ``ahead=False`` skips the test ``along >= 0``, for points that cannot be
        beside or behind a heading whose corridor they are in.

        A 2-D matrix product of all the points with at least two headings: BLAS (OpenBLAS's
        sgemm) computes each element the same way whatever the shape, but a product with one
        heading (a stacked one, or a matrix times a vector) takes other paths, whose float32
        results can differ by an ulp; a lone heading is computed twice.
        """
        n = to_along.shape[1]
        if n == 1:
            to_along, to_lateral = np.repeat(to_along, 2, axis=1), np.repeat(to_lateral, 2, axis=1)
        flat = xy.reshape(-1, 2)
        shape = (*xy.shape[:-1], n)
        along = (flat @ to_along)[:, :n].reshape(shape)
        lateral = flat @ to_lateral
        inside = np.abs(lateral, out=lateral)[:, :n].reshape(shape) <= self.hw
        if ahead:
            inside &= along >= 0
        return np.where(inside, along, self.cap)

    def _near_into(
        self,
        out: NDArray[np.float32],
        near_frame: NDArray[np.intp],
        near_xy: NDArray[np.float32],
        to_along: NDArray[np.float32],
        to_lateral: NDArray[np.float32],
    ) -> None:
        """The near points against every heading: row ``near_frame[i]`` of ``out`` (in order)."""
        step = max(1, CLEARANCE_CELLS // max(1, out.shape[1]))
        for lo in range(0, near_frame.size, step):
            frames = near_frame[lo : lo + step]
            values = self._nearest(near_xy[lo : lo + step], to_along, to_lateral)
            starts = np.flatnonzero(np.r_[True, frames[1:] != frames[:-1]])
            rows = frames[starts]
            out[rows] = np.minimum(out[rows], np.minimum.reduceat(values, starts, axis=0))

    def _far_into(
        self,
        out: NDArray[np.float32],
        frames: NDArray[np.intp] | None,
        headings: FloatArray,
        to_along: NDArray[np.float32],
        to_lateral: NDArray[np.float32],
    ) -> None:
        """The far points (of ``frames``, or all) against the headings near their bearing:
        headings in blocks at most one window wide (in [0, 2 pi)), each against the run of
        columns within a window of it.

        A column of the run lies within two windows of each heading of the block. A far point
        in a heading's corridor lies within a window of it, or more than pi minus a window off:
        while three windows are less than pi, a far point of the run in a corridor is ahead.
        """
        window = self._window(self.far_m)
        ahead = 3 * window >= math.pi
        h_wrapped = np.mod(headings, 2 * math.pi)
        h_order = np.argsort(h_wrapped, kind="stable")
        h_sorted = h_wrapped[h_order]
        first = 0
        while first < headings.size:
            last = max(first + 1, int(np.searchsorted(h_sorted, h_sorted[first] + window, "right")))
            block = h_order[first:last]
            lo = int(np.searchsorted(self.ring_b, h_sorted[first] - window, "left"))
            hi = int(np.searchsorted(self.ring_b, h_sorted[last - 1] + window, "right"))
            first = last
            a, lat = to_along[:, block], to_lateral[:, block]
            step = max(1, CLEARANCE_CELLS // max(1, out.shape[0] * block.size))
            for k0 in range(lo, hi, step):
                ring = self.far_ring[k0 : min(hi, k0 + step)]  # (k, F, 2)
                values = self._nearest(ring if frames is None else ring[:, frames], a, lat, ahead)
                out[:, block] = np.minimum(out[:, block], values.min(axis=0))


def _chosen_and_best(
    corridors: Corridors, headings: FloatArray, sectors: NDArray[np.intp]
) -> tuple[FloatArray, FloatArray]:
    """The clearance of each chosen sector (c, F) and the best of all sectors (F,) per frame.

    The chosen sectors' headings come first; a frame where one of them is free up to the
    horizon has its best (nothing is longer), and the other headings are measured only for the
    frames left: the very values of measuring every heading for every frame.
    """
    if sectors.size == 0:  # no frames
        return np.zeros(sectors.shape), np.zeros(sectors.shape[1])
    used, index = np.unique(sectors, return_inverse=True)
    clear = corridors.clearance(headings[used])  # (F, U)
    best = clear.max(axis=1)
    rows = best < float(corridors.cap)
    others = np.setdiff1d(np.arange(headings.size), used)
    if rows.any() and others.size:
        best[rows] = np.maximum(best[rows], corridors.clearance(headings[others], rows).max(axis=1))
    chosen: FloatArray = clear[np.arange(sectors.shape[1]), index.reshape(sectors.shape)]
    return chosen, best


def corridor_clearance(
    x: NDArray[np.floating],
    y: NDArray[np.floating],
    obstacle: NDArray[np.bool_],
    headings: FloatArray,
    half_width: float,
    horizon: float,
) -> FloatArray:
    """Free distance along each heading in a corridor of ``2 * half_width``, per frame.

    Args:
        x, y: beam end points in the robot frame, metres, shape (F, B).
        obstacle: which beams hit something (not NaN, not "no return"), shape (F, B).
        headings: candidate headings, radians, shape (H,).
        half_width: half the robot's width, metres.
        horizon: the cap, metres (also the value when nothing is in the corridor).

    Returns:
        shape (F, H), metres (the horizon everywhere for a scan without beams). Every point
        meets every heading here; :meth:`Corridors.of_rays` prepares beams once for several
        sets of headings, and does far less work.
    """
    return Corridors(x, y, obstacle, half_width, horizon).clearance(headings)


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


#: After the ranking metric, ties are broken by these, in order (each in its better direction).
TIE_BREAKS = ("spike_rate", "regret_mean", "jitter_mean_deg")


def ranking(sums: MetricSums, metric: str) -> list[int]:
    """Configuration indices, best first, by ``metric``; then by :data:`TIE_BREAKS`; NaN last."""
    if metric not in METRICS:
        raise ConfigError(f"cannot rank by {metric!r}; metrics: {', '.join(METRICS)}")
    n = sums.frames.shape[0]
    values = [sums.values(i) for i in range(n)]
    chain = [metric, *(m for m in TIE_BREAKS if m != metric)]

    def key(i: int) -> tuple[tuple[bool, float], ...]:
        parts = []
        for m in chain:
            v = values[i][m]
            parts.append((math.isnan(v), 0.0 if math.isnan(v) else (-v if METRICS[m] else v)))
        return tuple(parts)

    return sorted(range(n), key=key)


@dataclass(frozen=True)
class MetricOptions:
    """Choices of the measurement beyond the configurations and settings.

    Args:
        robot_width: corridor width for the clearance metrics, metres.
        seed: seed of the spike injection (same seed, same spikes).
        timing_frames: frames timed one at a time per configuration for ``compute_us``.
    """

    robot_width: float = 0.5
    seed: int = 0
    timing_frames: int = 4

    def __post_init__(self) -> None:
        if not (math.isfinite(self.robot_width) and self.robot_width > 0):
            raise ConfigError(f"robot_width must be a positive number of metres, got {self.robot_width}")


class MetricAccumulator:
    """Accumulates :class:`MetricSums` of every configuration of ``evaluator``, batch by batch.

    Feed it the batches of one topic in stream order (:meth:`add`): jitter pairs frames across
    batch boundaries. Figures do not depend on the batching. Also counts the readings the
    evaluation cleaned (``readings``, ``dropped_nan``, ``dropped_out_of_range``).
    """

    def __init__(self, evaluator: Evaluator, options: MetricOptions | None = None) -> None:
        self.ev = evaluator
        self.opt = options or MetricOptions()
        n = len(evaluator.configs)
        self.sums = MetricSums.zeros(n)
        self.last_heading = np.full(n, np.nan)  # degrees; NaN: the previous frame had none
        self.group_of = np.array(evaluator.group_of)
        self.timing: Batch | None = None
        self.readings = self.dropped_nan = self.dropped_out_of_range = 0

    def add(self, batch: Batch) -> None:
        """Evaluate every configuration on ``batch`` and add its frames to the figures."""
        if len(batch) == 0:
            return
        spikes = SpikeInjection(self.ev, batch, self.opt.seed)
        res = self.ev.evaluate(batch, decisions_only=True, greedy=False, observe=spikes.observe)
        self.readings += res.readings
        self.dropped_nan += res.dropped_nan
        self.dropped_out_of_range += res.dropped_out_of_range
        if self.timing is None:
            self.timing = batch.take(slice(0, self.opt.timing_frames))
        s = self.sums
        ok = ~res.blocked
        s.frames += len(batch)
        s.blocked += res.blocked.sum(axis=1)
        s.with_heading += ok.sum(axis=1)
        self._add_clearance(res, ok)
        self._add_jitter(res, ok)
        eligible, jumps = spikes.per_config()
        s.spike_eligible += eligible.sum(axis=1)
        s.spike_jumps += (eligible & jumps).sum(axis=1)

    def _add_clearance(self, res: BatchResult, ok: NDArray[np.bool_]) -> None:
        """Corridor clearance along each chosen heading, and its regret, from the raw readings."""
        batch, s = res.batch, self.sums
        horizon = batch.horizon(self.ev.settings.binning)
        # every reading as a point (a cone: an arc across it), the field of view or not
        angles, ranges, obstacle = batch.points(self.ev.settings.binning)
        v = np.where(obstacle, ranges, 0.0).astype(np.float32)
        corridors = Corridors.of_rays(angles, v, obstacle, self.opt.robot_width / 2, horizon)
        chosen = np.zeros(res.sector.shape)
        regret = np.zeros(res.sector.shape)
        for gi, grid in enumerate(self.ev.grids()):
            configs = np.flatnonzero(self.group_of == gi)
            sectors = np.maximum(res.sector[configs], 0)  # (c, F); no heading: sector 0, not counted
            clear, best = _chosen_and_best(corridors, grid.centers + grid.reference, sectors)
            chosen[configs] = clear
            regret[configs] = best - clear
        s.clearance_sum += np.where(ok, chosen, 0.0).sum(axis=1)
        s.regret_sum += np.where(ok, regret, 0.0).sum(axis=1)
        histogram_add(s.clearance_hist, chosen, ok, CLEARANCE_BINS_M)

    def _add_jitter(self, res: BatchResult, ok: NDArray[np.bool_]) -> None:
        """Heading changes between consecutive frames that both have a heading (across batches)."""
        s = self.sums
        heading = np.where(ok, np.degrees(res.heading), np.nan)
        seq = np.concatenate([self.last_heading[:, None], heading], axis=1)
        delta = np.abs(np.diff(seq, axis=1))
        if self.ev.settings.fov_deg >= 360:
            delta = np.minimum(delta, 360 - delta)
        pair = ~np.isnan(delta)
        s.pairs += pair.sum(axis=1)
        s.switches += (pair & (delta > 1e-9)).sum(axis=1)
        s.jitter_sum += np.where(pair, delta, 0.0).sum(axis=1)
        histogram_add(s.jitter_hist, delta, pair, 0.5)
        self.last_heading = heading[:, -1].copy()

    def time_configs(self) -> None:
        """Time each configuration alone on a few frames: what one frame costs it here."""
        if self.timing is None or len(self.timing) == 0:
            return
        frames = [self.timing.take([i]) for i in range(len(self.timing))]
        for c, cfg in enumerate(self.ev.configs):
            one = Evaluator([cfg], self.ev.settings)
            one.evaluate(frames[0])  # warm the layout cache
            t = time.perf_counter()
            for f in frames:
                one.evaluate(f)
            self.sums.compute_s[c] = time.perf_counter() - t
        self.sums.compute_frames = len(frames)


#: A spiked decision is taken as certain when the spiked sector's Q wins, or loses, by more than
#: this share of the largest Q: a thousand times what round-off can make (about 2e-12 at 3,600
#: sectors, the tie tolerance included). A closer call is computed in full.
SPIKE_BAND: Final = 1e-9


class SpikeInjection:
    """The spike injection of one batch (ALGORITHM.md section 6), width group by width group as
    :meth:`Evaluator.evaluate` goes (pass :meth:`observe` as its ``observe``).

    Frame ``f`` of width group ``g`` gets ``R[at] = min(range_max, horizon)`` in the sector
    ``at`` hashed from ``(seed + 7919 g, frame)`` (:func:`spike_sectors`); it is *eligible* for
    a configuration when that raises ``R[at]``, the frame has a heading and ``at`` was not
    chosen anyway; it *jumps* when the decision on the spiked R is ``at``.

    Raising one ``R[at]`` raises P in that sector alone, up to a positive factor (the
    normalisation), so the spiked Q of each configuration is its evaluated Q plus a multiple of
    row ``at`` of the kernel matrix, up to that factor, which no argmax sees. Where that sum
    says by more than :data:`SPIKE_BAND` whether ``at`` wins, it is the answer that evaluating
    the spiked R in full gives (every term is positive, so round-off is relative); where it does
    not, or a kernel has negative weights, the configurations of those kernels and (alpha, beta)
    pairs are evaluated in full on the spiked R (all frames: the same arithmetic as before).
    """

    def __init__(self, evaluator: Evaluator, batch: Batch, seed: int) -> None:
        self.ev = evaluator
        self.value = min(batch.max_range, batch.horizon(evaluator.settings.binning))
        grids = evaluator.grids()
        self.at = [spike_sectors(seed + 7919 * gi, batch.frame, g.n) for gi, g in enumerate(grids)]
        self.eligible: dict[int, NDArray[np.bool_]] = {}  # (K, A, F) per width group
        self.jumps: dict[int, NDArray[np.bool_]] = {}
        self.full_groups = 0  # groups evaluated in full on the spiked R (for tests)

    def observe(self, work: GroupWork) -> None:
        """Eligibility and jumps of one width group's configurations (K, A, F)."""
        at = self.at[work.index]
        rows = np.arange(at.size)
        dec = work.decisions
        eligible = (work.ranges[rows, at] < self.value) & ~dec.blocked & (dec.sector != at)
        jumps, unsure = self._by_one_row(work, at)
        unsure &= eligible
        if unsure.any():  # the kernels and (alpha, beta) pairs of the close calls, in full
            kernels = np.flatnonzero(unsure.any(axis=(1, 2)))
            pairs = np.flatnonzero(unsure.any(axis=(0, 2)))
            spiked = work.ranges.copy()
            spiked[rows, at] = self.value
            full = self.ev.group_sectors(work.index, spiked, kernels.tolist(), pairs.tolist()) == at
            jumps[np.ix_(kernels, pairs)] = full
            self.full_groups += 1
        self.eligible[work.index] = eligible
        self.jumps[work.index] = jumps

    def per_config(self) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """Eligible and jumped, shape (C, F), for the configurations of the evaluator."""
        slots = self.ev.slots
        eligible = np.stack([self.eligible[g][k, a] for g, a, k in slots])
        jumps = np.stack([self.jumps[g][k, a] for g, a, k in slots])
        return eligible, jumps

    def _by_one_row(
        self, work: GroupWork, at: NDArray[np.intp]
    ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """(jumps, unsure), (K, A, F), from the evaluated Q plus the spike's row of the kernels."""
        q = work.q
        if work.normalized or work.kernels.half.min() < 0:  # (not P @ M; negative terms)
            unsure: NDArray[np.bool_] = np.ones(q.shape[:-1], dtype=bool)
            return ~unsure, unsure
        rows = np.arange(at.size)
        p, r = work.p, work.ranges
        align = np.power(abs_cos(work.grid.centers), work.betas[:, None])  # (A, n): |cos|^beta
        ref = p.argmax(axis=-1)  # (A, F): a sector with P > 0 relates P to the weights of eq. 1
        p_ref = np.take_along_axis(p, ref[..., None], axis=-1)[..., 0]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            # P_at after the spike, in the evaluated P's units: W'_at / W_ref * P_ref
            raised = (self.value / r[rows, ref]) ** work.alphas[:, None] * align[:, at]
            raised = raised / np.take_along_axis(align, ref, axis=1) * p_ref
            rise = raised - p[:, rows, at]  # (A, F)
            sectors, inverse = np.unique(at, return_inverse=True)
            kernel_rows = work.kernels.smooth(np.eye(p.shape[-1])[sectors], normalize=False)  # (K, U, n)
            spiked = rise[None, :, :, None] * kernel_rows[:, None, inverse, :]
            spiked += q  # (the sum of q + rise * row, in place)
            at_q = spiked[:, :, rows, at]
            spiked[:, :, rows, at] = -np.inf
            others = spiked.max(axis=-1)
            top = np.maximum(at_q, others)  # the max with at_q: max is exact, and NaN stays NaN
            lead = at_q - others
        band = SPIKE_BAND * top
        jumps: NDArray[np.bool_] = lead > band
        unsure = ~(jumps | (lead < -band))
        return jumps, unsure
