"""The statistics of a closed-loop study: rates with Wilson intervals, scores with bootstrap
intervals over worlds, and paired comparisons between configurations (issue 13).

Pure numpy, no I/O: :func:`summarize` turns the :class:`~pcavoid.sim.loop.RunResult` of a study
into a :class:`SimSummary`; :mod:`pcavoid.reports.study_folder` writes it out.

Choices (each stated where it is made):

- A rate (success, collision, timeout) counts runs: ``k`` of ``n`` runs, with the Wilson score
  interval (:func:`wilson`). Runs of one world are not independent, so the Wilson interval is
  the interval of the runs, not of the worlds; the score's interval is over worlds.
- The mean score is the mean over worlds of each world's mean score over its seeds (equal to the
  mean over runs when every world has as many seeds). Its 95 % interval is a percentile bootstrap
  over worlds: worlds drawn with replacement, :data:`RESAMPLES` times, from a seeded generator.
- Comparisons are paired: two configurations are compared only when they ran on exactly the same
  (world, seed) pairs. The differences (A - B) in success rate and in mean score get a paired
  bootstrap interval over worlds (one resample of worlds serves both configurations, which is the
  same as resampling the per-world differences). The verdict is ``"A better"`` or ``"B better"``
  when the interval excludes 0, and ``"not supported"`` when it does not, or when fewer than
  :data:`MIN_WORLDS_FOR_VERDICT` worlds were compared.
- Which pairs: with at most :data:`ALL_PAIRS_UP_TO` configurations, every pair; with more, each
  configuration against the baseline. The baseline is the first configuration whose kernel is
  ``greedy`` (Q = P: the paper's question is whether smoothing beats it), else configuration 0.
  The baseline is always B; in other pairs B is the earlier configuration, A the later one.
  The intervals are each at 95 %, not corrected for the number of comparisons.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.engine import Config
from pcavoid.sim.loop import Outcome, RunResult

FloatArray = NDArray[np.float64]

#: z of a two-sided 95 % interval.
Z95: Final = 1.959964
#: Bootstrap resamples of worlds.
RESAMPLES: Final = 2000
#: Fewer worlds than this give no verdict: a percentile bootstrap over n worlds whose differences
#: all have one sign "excludes 0" for any n, while a two-sided sign test needs 6 of 6 for 5 %.
MIN_WORLDS_FOR_VERDICT: Final = 6
#: Every pair of configurations is compared up to this many configurations (28 pairs); beyond,
#: each against the baseline.
ALL_PAIRS_UP_TO: Final = 8

#: Interval bounds within this of 0 count as 0 (rates and scores are at most 1).
ROUNDING: Final = 1e-12

A_BETTER: Final = "A better"
B_BETTER: Final = "B better"
NOT_SUPPORTED: Final = "not supported"
NOT_COMPARED: Final = "not compared"


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of ``k`` successes in ``n`` trials (95 % by default).

    ``(nan, nan)`` for ``n = 0``; the interval of ``k = 0`` starts at exactly 0 and that of
    ``k = n`` ends at exactly 1.
    """
    if n < 0 or not 0 <= k <= max(n, 0):
        raise ValueError(f"wilson needs 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    z2 = z * z
    denom = 1.0 + z2 / n
    center = (p + z2 / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    low = 0.0 if k == 0 else max(0.0, center - half)
    high = 1.0 if k == n else min(1.0, center + half)
    return (low, high)


@dataclass(frozen=True)
class Rate:
    """``k`` of ``n`` runs, the rate ``k / n`` and its Wilson 95 % interval (nan for n = 0)."""

    k: int
    n: int
    rate: float
    low: float
    high: float

    @classmethod
    def of(cls, k: int, n: int) -> Rate:
        low, high = wilson(k, n)
        return cls(k, n, k / n if n else math.nan, low, high)


@dataclass(frozen=True)
class Estimate:
    """A value and its 95 % interval (nan when there is nothing to estimate)."""

    value: float
    low: float
    high: float

    def excludes_zero(self) -> bool:
        """Whether 0 lies outside the interval by more than rounding (a bound of a mean of
        differences that is 0 in exact arithmetic can come out as 1e-17)."""
        return self.low > ROUNDING or self.high < -ROUNDING


NAN_ESTIMATE: Final = Estimate(math.nan, math.nan, math.nan)


@dataclass(frozen=True)
class StudyConfigSummary:
    """One configuration over the study.

    ``score``: the mean over worlds of the per-world mean BARN score, with its bootstrap
    interval over worlds. ``mean_time_s`` and ``mean_path_m``: over the successful runs only
    (nan when none succeeded).
    """

    config: int
    label: str
    runs: int
    worlds: int
    success: Rate
    collision: Rate
    timeout: Rate
    score: Estimate
    mean_time_s: float
    mean_path_m: float

    @property
    def successes(self) -> int:
        return self.success.k

    @property
    def collisions(self) -> int:
        return self.collision.k

    @property
    def timeouts(self) -> int:
        return self.timeout.k


@dataclass(frozen=True)
class Comparison:
    """Configuration ``a`` against ``b`` on their common (world, seed) pairs; differences are A - B.

    ``pairs`` and ``worlds``: the (world, seed) pairs and the worlds compared (0 when the two ran
    on different pairs: then ``comparable`` is false, the verdicts are ``"not compared"`` and
    ``note`` says why).
    """

    a: int
    b: int
    label_a: str
    label_b: str
    comparable: bool
    pairs: int
    worlds: int
    success_diff: Estimate
    score_diff: Estimate
    success_verdict: str
    score_verdict: str
    note: str = ""


@dataclass(frozen=True)
class SimSummary:
    configs: tuple[StudyConfigSummary, ...]
    comparisons: tuple[Comparison, ...]
    baseline: int  # the configuration compared against (always B in its comparisons)
    all_pairs: bool  # every pair compared, or each against the baseline
    resamples: int
    seed: int


def baseline_index(configs: Sequence[Config]) -> int:
    """The first configuration with the ``greedy`` kernel, else 0."""
    return next((i for i, c in enumerate(configs) if c.kernel.name == "greedy"), 0)


def bootstrap_mean(values: FloatArray, rng: np.random.Generator, resamples: int = RESAMPLES) -> Estimate:
    """The mean of ``values`` (one per world) and its percentile bootstrap 95 % interval."""
    return bootstrap_means(values[:, None], rng, resamples)[0]


def bootstrap_means(
    values: FloatArray, rng: np.random.Generator, resamples: int = RESAMPLES
) -> list[Estimate]:
    """Per column of ``values`` (W worlds, C columns): the mean over worlds and its percentile
    bootstrap 95 % interval, every column resampled with the same draws of worlds (paired)."""
    v = np.asarray(values, dtype=np.float64)
    w = v.shape[0]
    if w == 0:
        return [NAN_ESTIMATE] * v.shape[1]
    idx = rng.integers(0, w, size=(resamples, w))
    means = v[idx].mean(axis=1)  # (resamples, C)
    low, high = np.quantile(means, [0.025, 0.975], axis=0)
    est = v.mean(axis=0)
    return [Estimate(float(e), float(lo), float(hi)) for e, lo, hi in zip(est, low, high, strict=True)]


@dataclass(frozen=True)
class _Runs:
    """The study's results as columns (one entry per run)."""

    config: NDArray[np.intp]
    world: NDArray[np.intp]  # index into ``names``
    seed: NDArray[np.int64]
    success: FloatArray
    collision: NDArray[np.bool_]
    timeout: NDArray[np.bool_]
    score: FloatArray
    time_s: FloatArray
    path_m: FloatArray
    names: list[str]

    @classmethod
    def of(cls, results: Sequence[RunResult], n_configs: int) -> _Runs:
        index = {r.world: r.world_index for r in results}
        names = sorted(index, key=lambda n: (index[n], n))  # not the order of the runs
        where = {n: i for i, n in enumerate(names)}
        config = np.array([r.config for r in results], dtype=np.intp)
        if config.size and (config.min() < 0 or config.max() >= n_configs):
            raise ValueError(f"a run names configuration {int(config.max())} of {n_configs}")
        outcome = [r.outcome for r in results]
        return cls(
            config=config,
            world=np.array([where[r.world] for r in results], dtype=np.intp),
            seed=np.array([r.seed for r in results], dtype=np.int64),
            success=np.array([o is Outcome.SUCCESS for o in outcome], dtype=np.float64),
            collision=np.array([o is Outcome.COLLISION for o in outcome], dtype=bool),
            timeout=np.array([o is Outcome.TIMEOUT for o in outcome], dtype=bool),
            score=np.array([r.score for r in results], dtype=np.float64),
            time_s=np.array([r.time_s for r in results], dtype=np.float64),
            path_m=np.array([r.path_m for r in results], dtype=np.float64),
            names=names,
        )

    def per_world(self, rows: NDArray[np.intp], values: FloatArray) -> tuple[NDArray[np.intp], FloatArray]:
        """The worlds of ``rows`` and the mean of ``values`` over each world's rows."""
        w = len(self.names)
        counts = np.bincount(self.world[rows], minlength=w)
        sums = np.bincount(self.world[rows], weights=values[rows], minlength=w)
        seen = np.flatnonzero(counts)
        return seen, sums[seen] / counts[seen]

    def pairs(self, c: int) -> set[tuple[int, int]]:
        rows = self.config == c
        return set(zip(self.world[rows].tolist(), self.seed[rows].tolist(), strict=True))


def _summary(runs: _Runs, c: int, label: str, seed: int, resamples: int) -> StudyConfigSummary:
    rows = np.flatnonzero(runs.config == c)
    n = int(rows.size)
    ok = rows[runs.success[rows] > 0]
    worlds, scores = runs.per_world(rows, runs.score)
    score = bootstrap_mean(scores, np.random.default_rng([seed, c]), resamples)
    return StudyConfigSummary(
        config=c,
        label=label,
        runs=n,
        worlds=int(worlds.size),
        success=Rate.of(int(ok.size), n),
        collision=Rate.of(int(runs.collision[rows].sum()), n),
        timeout=Rate.of(int(runs.timeout[rows].sum()), n),
        score=score,
        mean_time_s=float(runs.time_s[ok].mean()) if ok.size else math.nan,
        mean_path_m=float(runs.path_m[ok].mean()) if ok.size else math.nan,
    )


def _verdict(diff: Estimate, worlds: int) -> str:
    if worlds < MIN_WORLDS_FOR_VERDICT or not diff.excludes_zero():
        return NOT_SUPPORTED
    return A_BETTER if diff.low > 0 else B_BETTER


def compare(
    runs: _Runs, a: int, b: int, labels: Sequence[str], seed: int, resamples: int = RESAMPLES
) -> Comparison:
    """Configuration ``a`` against ``b``, paired over their (world, seed) pairs."""
    pa, pb = runs.pairs(a), runs.pairs(b)
    if pa != pb or not pa:
        common = len(pa & pb)
        note = (
            f"not compared: #{a} ran {len(pa)} (world, seed) pairs and #{b} ran {len(pb)}, "
            f"{common} in common; only identical sets are compared"
        )
        return Comparison(
            a=a,
            b=b,
            label_a=labels[a],
            label_b=labels[b],
            comparable=False,
            pairs=0,
            worlds=0,
            success_diff=NAN_ESTIMATE,
            score_diff=NAN_ESTIMATE,
            success_verdict=NOT_COMPARED,
            score_verdict=NOT_COMPARED,
            note=note,
        )
    cols = []
    for c in (a, b):
        rows = np.flatnonzero(runs.config == c)
        worlds, success = runs.per_world(rows, runs.success)
        _, score = runs.per_world(rows, runs.score)
        cols.append((worlds, success, score))
    (wa, sa, qa), (wb, sb, qb) = cols
    assert np.array_equal(wa, wb)  # same (world, seed) pairs: same worlds, in the same order
    diffs = np.column_stack([sa - sb, qa - qb])
    d_success, d_score = bootstrap_means(diffs, np.random.default_rng([seed, a, b, 1]), resamples)
    n_worlds = int(wa.size)
    note = (
        f"only {n_worlds} worlds: no verdict below {MIN_WORLDS_FOR_VERDICT}"
        if n_worlds < MIN_WORLDS_FOR_VERDICT
        else ""
    )
    return Comparison(
        a=a,
        b=b,
        label_a=labels[a],
        label_b=labels[b],
        comparable=True,
        pairs=len(pa),
        worlds=n_worlds,
        success_diff=d_success,
        score_diff=d_score,
        success_verdict=_verdict(d_success, n_worlds),
        score_verdict=_verdict(d_score, n_worlds),
        note=note,
    )


def comparison_pairs(n_configs: int, baseline: int, all_pairs: bool) -> list[tuple[int, int]]:
    """(A, B) pairs to compare: the baseline is B; otherwise B is the earlier configuration."""
    order = [baseline, *(i for i in range(n_configs) if i != baseline)]
    if not all_pairs:
        return [(i, baseline) for i in order[1:]]
    return [(later, earlier) for earlier, later in itertools.combinations(order, 2)]


def summarize(
    results: Sequence[RunResult],
    configs: Sequence[Config],
    *,
    seed: int = 0,
    resamples: int = RESAMPLES,
    all_pairs: bool | None = None,
) -> SimSummary:
    """Per configuration its rates and mean score; the paired comparisons (see the module's notes).

    ``all_pairs``: compare every pair (True) or each against the baseline (False); by default
    every pair for at most :data:`ALL_PAIRS_UP_TO` configurations. ``seed`` seeds the bootstrap.
    """
    if resamples < 1:
        raise ValueError(f"resamples must be at least 1, got {resamples}")
    runs = _Runs.of(results, len(configs))
    labels = [c.label for c in configs]
    summaries = tuple(_summary(runs, c, labels[c], seed, resamples) for c in range(len(configs)))
    baseline = baseline_index(configs)
    every = len(configs) <= ALL_PAIRS_UP_TO if all_pairs is None else all_pairs
    comparisons = tuple(
        compare(runs, a, b, labels, seed, resamples)
        for a, b in comparison_pairs(len(configs), baseline, every)
    )
    return SimSummary(summaries, comparisons, baseline, every, resamples, seed)
