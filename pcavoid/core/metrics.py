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

from pcavoid.core.corridors import Corridors, chosen_and_best
from pcavoid.core.engine import BatchResult, Evaluator
from pcavoid.core.records import Batch, Points
from pcavoid.core.robot import Controller, Robot
from pcavoid.core.rollout import TTC_MAX_S, commands, inside_footprint, rollout
from pcavoid.core.spikes import SpikeInjection
from pcavoid.errors import ConfigError

FloatArray = NDArray[np.float64]

#: Clearance histograms: 1 cm bins up to this many metres (a longer clearance counts in the last).
CLEARANCE_BINS_M: Final = 0.01
CLEARANCE_MAX_M: Final = 200.0
#: Time-to-contact histograms: 10 ms bins up to the rollout's cap.
TTC_BIN_S: Final = 0.01
TTC_BINS: Final = round(TTC_MAX_S / TTC_BIN_S) + 1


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
    rollout_contacts: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    full_contacts: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    ttc_sum: FloatArray = field(default_factory=lambda: np.zeros(0))
    ttc_hist: NDArray[np.int64] = field(default_factory=lambda: np.zeros((0, TTC_BINS), dtype=np.int64))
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
            rollout_contacts=i(),
            full_contacts=i(),
            ttc_sum=f(),
            ttc_hist=np.zeros((n_configs, TTC_BINS), dtype=np.int64),
            compute_s=f(),
        )

    def __add__(self, other: MetricSums) -> MetricSums:
        fields = {k: getattr(self, k) + getattr(other, k) for k in self.__dataclass_fields__}
        return MetricSums(**fields)

    def __getstate__(self) -> dict[str, object]:
        """Pickled with its histograms as their nonzero bins when most bins are empty (a log's
        clearance histogram has 20,001 bins per configuration, a few hundred of them filled): a
        log's partial crosses a process pool or a Dask cluster at about a fortieth of its size.
        Unpickled to the same arrays. (``--resume``'s store holds no pickles: it keeps results
        in the data-only format of :mod:`pcavoid.runs.codec`.)"""
        state = dict(self.__dict__)
        for name in _SPARSE_FIELDS:
            hist = state[name]
            at = np.flatnonzero(hist)
            if 2 * at.size < hist.size:
                state[name] = (hist.shape, at, hist.reshape(-1)[at])
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        for name in _SPARSE_FIELDS:
            packed = state[name]
            if isinstance(packed, tuple):
                shape, at, counts = packed
                hist = np.zeros(shape, dtype=np.int64)
                hist.reshape(-1)[at] = counts
                state[name] = hist
        self.__dict__.update(state)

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
            "contact_rate": ratio(float(self.rollout_contacts[i]), float(self.frames[i])),
            "path_contact_rate": ratio(float(self.full_contacts[i]), float(self.frames[i])),
            "ttc_mean_s": ratio(float(self.ttc_sum[i]), float(self.frames[i])),
            "ttc_p5_s": _hist_quantile(self.ttc_hist[i], 0.05, TTC_BIN_S),
            "compute_us": ratio(float(self.compute_s[i]) * 1e6, float(self.compute_frames)),
        }


#: The histograms of :class:`MetricSums`, pickled sparse.
_SPARSE_FIELDS: Final = ("clearance_hist", "jitter_hist", "ttc_hist")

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
    "contact_rate": False,
    "path_contact_rate": False,
    "ttc_mean_s": True,
    "ttc_p5_s": True,
    "compute_us": False,
}

#: How far ranking by each metric has been validated against closed-loop success (``pcavoid
#: simulate``): metric name -> one plain sentence, HTML-safe, shown on the sweep's page beside
#: the ranking (escaped all the same). A metric without an entry is "not validated against the
#: closed loop".
RANK_VALIDATION: Final[dict[str, str]] = {
    "path_contact_rate": (
        "Validated against pcavoid's closed loop (bench/bench_agreement.py, docs/metrics.md): on the 125 "
        "held-out BARN worlds (odd positions of the 250 shipped; the even half chose this ranking), with "
        "BARN's Jackal (0.42 m x 0.33 m, 2 m/s, pi rad/s), BARN's laser (720 beams over 270 deg, 0.01 m "
        "noise, 1 % dropouts), a 180 deg view and 32 configurations spanning kernels, alpha, beta and "
        "sector width, the Spearman correlation of this ranking with closed-loop success was +0.91 "
        "[+0.82, +0.93] on greedy's run logs, +0.89 [+0.83, +0.95] on gaussian's, +0.94 [+0.87, +0.96] on "
        "triangular's and +0.92 [+0.85, +0.95] on their mixture (bootstrap 95 % intervals over worlds; "
        "two independent oracles agree to +0.998), and its first configuration was the loop's best each "
        "time. Other robots, sensors and worlds are not validated."
    ),
}
#: The same, in a few words for the terminal's ranking table.
RANK_VALIDATION_BRIEF: Final[dict[str, str]] = {
    "path_contact_rate": (
        "validated on held-out BARN worlds with the Jackal and a laser: Spearman +0.89 to +0.94 with "
        "closed-loop success (docs/metrics.md); not validated elsewhere"
    ),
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
        robot: the robot's outline and limits (BARN's Jackal by default), for the rollout
            metrics (:mod:`pcavoid.core.rollout`) and the corridor width.
        controller: the section-7 controller the rollout drives with.
        robot_width: corridor width for the clearance metrics, metres (default: the outline's
            width, ``2 * robot.footprint.half_width``).
        seed: seed of the spike injection (same seed, same spikes).
        timing_frames: frames timed one at a time per configuration for ``compute_us``.
    """

    robot: Robot = field(default_factory=Robot)
    controller: Controller = field(default_factory=Controller)
    robot_width: float | None = None
    seed: int = 0
    timing_frames: int = 4

    def __post_init__(self) -> None:
        if self.robot_width is not None and not (math.isfinite(self.robot_width) and self.robot_width > 0):
            raise ConfigError(f"robot_width must be a positive number of metres, got {self.robot_width}")

    @property
    def corridor_width(self) -> float:
        """The clearance metrics' corridor: ``robot_width``, else as wide as the outline."""
        if self.robot_width is not None:
            return self.robot_width
        return 2 * self.robot.footprint.half_width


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
        self.inside_frames = 0  # frames with an echo inside the footprint: every rollout starts in contact

    def add(self, batch: Batch, goal: FloatArray | None = None) -> None:
        """Evaluate every configuration on ``batch`` and add its frames to the figures; with the
        ``goal``'s bearings (F,), decided about the goal as the closed loop decides."""
        if len(batch) == 0:
            return
        spikes = SpikeInjection(self.ev, batch, self.opt.seed, goal)
        res = self.ev.evaluate(batch, decisions_only=True, greedy=False, observe=spikes.observe, goal=goal)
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
        points = batch.points(self.ev.settings.binning)
        self._add_clearance(res, ok, points)
        self._add_rollout(res, points)
        self._add_jitter(res, ok)
        eligible, jumps = spikes.per_config()
        s.spike_eligible += eligible.sum(axis=1)
        s.spike_jumps += (eligible & jumps).sum(axis=1)

    def _add_clearance(self, res: BatchResult, ok: NDArray[np.bool_], points: Points) -> None:
        """Corridor clearance along each chosen heading, and its regret, from the raw readings."""
        batch, s = res.batch, self.sums
        horizon = batch.horizon(self.ev.settings.binning)
        # every reading as a point (a cone: an arc across it), the field of view or not
        angles, ranges, obstacle = points
        v = np.where(obstacle, ranges, 0.0).astype(np.float32)
        corridors = Corridors.of_rays(angles, v, obstacle, self.opt.corridor_width / 2, horizon)
        chosen = np.zeros(res.sector.shape)
        regret = np.zeros(res.sector.shape)
        for gi, grid in enumerate(self.ev.grids()):
            configs = np.flatnonzero(self.group_of == gi)
            sectors = np.maximum(res.sector[configs], 0)  # (c, F); no heading: sector 0, not counted
            clear, best = chosen_and_best(corridors, grid.centers + grid.reference, sectors)
            chosen[configs] = clear
            regret[configs] = best - clear
        s.clearance_sum += np.where(ok, chosen, 0.0).sum(axis=1)
        s.regret_sum += np.where(ok, regret, 0.0).sum(axis=1)
        histogram_add(s.clearance_hist, chosen, ok, CLEARANCE_BINS_M)

    def _add_rollout(self, res: BatchResult, points: Points) -> None:
        """The section-7 rollout of every decision in its frozen frame (:mod:`pcavoid.core.rollout`)."""
        s, opt = self.sums, self.opt
        left = np.zeros(res.sector.shape, dtype=bool)
        for gi, grid in enumerate(self.ev.grids()):
            centers = grid.centers + grid.reference
            r = res.ranges[gi]
            side = r[:, centers > 0].sum(axis=1) >= r[:, centers < 0].sum(axis=1)  # (F,)
            left[self.group_of == gi] = side
        v, w = commands(res.heading, res.r_chosen, res.blocked, left, opt.robot, opt.controller)
        angles, ranges, obstacle = points
        dist = np.where(obstacle, ranges, 0.0).astype(np.float64)
        x, y = dist * np.cos(angles), dist * np.sin(angles)
        done = rollout(x, y, obstacle, v, w, opt.robot, opt.controller)
        self.inside_frames += int((inside_footprint(x, y, opt.robot.footprint) & obstacle).any(axis=1).sum())
        s.rollout_contacts += done.contact.sum(axis=1)
        s.full_contacts += done.contact_full.sum(axis=1)
        s.ttc_sum += done.ttc.sum(axis=1)
        histogram_add(s.ttc_hist, done.ttc, np.ones(done.ttc.shape, dtype=bool), TTC_BIN_S)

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
