"""Rank correlations and the bootstrap over worlds, for bench/bench_agreement.py. Pure numpy.

Spearman's rho is Pearson's correlation of average ranks (ties share their mean rank);
Kendall's tau is tau-b (ties in either variable are not counted as agreement or disagreement,
and the denominator corrects for them), as ``scipy.stats`` computes both
(tests/bench/test_agreement_stats.py checks them against scipy where it is installed).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def average_ranks(x: FloatArray) -> FloatArray:
    """Ranks 1..n of ``x``, ties sharing their average rank."""
    x = np.asarray(x, dtype=np.float64)
    order = np.argsort(x, kind="mergesort")
    ranks = np.empty(x.size)
    sorted_x = x[order]
    i = 0
    while i < x.size:
        j = i
        while j + 1 < x.size and sorted_x[j + 1] == sorted_x[i]:
            j += 1
        ranks[order[i : j + 1]] = (i + j) / 2 + 1
        i = j + 1
    return ranks


def spearman(x: FloatArray, y: FloatArray) -> float:
    """Spearman's rho (NaN when either variable is constant)."""
    rx, ry = average_ranks(x), average_ranks(y)
    rx, ry = rx - rx.mean(), ry - ry.mean()
    den = math.sqrt(float((rx * rx).sum() * (ry * ry).sum()))
    return float((rx * ry).sum() / den) if den > 0 else math.nan


def kendall(x: FloatArray, y: FloatArray) -> float:
    """Kendall's tau-b (NaN when either variable is constant)."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    iu = np.triu_indices(x.size, k=1)
    dx = np.sign(x[:, None] - x[None, :])[iu]
    dy = np.sign(y[:, None] - y[None, :])[iu]
    n0 = dx.size
    n1 = int((dx == 0).sum())
    n2 = int((dy == 0).sum())
    den = math.sqrt(float((n0 - n1) * (n0 - n2)))
    return float((dx * dy).sum() / den) if den > 0 else math.nan


def interval(samples: list[float], level: float = 0.95) -> tuple[float, float]:
    """The percentile interval of bootstrap samples (NaNs left out)."""
    s = np.asarray([v for v in samples if not math.isnan(v)])
    if s.size == 0:
        return (math.nan, math.nan)
    lo, hi = np.quantile(s, [(1 - level) / 2, 1 - (1 - level) / 2])
    return (float(lo), float(hi))


def resample_counts(n: int, draws: int, seed: int) -> NDArray[np.int64]:
    """``draws`` bootstrap resamples of ``n`` worlds, as how often each world is drawn (draws, n)."""
    rng = np.random.default_rng(seed)
    out: NDArray[np.int64] = rng.multinomial(n, np.full(n, 1.0 / n), size=draws).astype(np.int64)
    return out


def in_top(best: int, success: FloatArray, k: int = 3) -> bool:
    """Whether configuration ``best`` is among the ``k`` most successful (a tie with the k-th counts)."""
    s = np.sort(np.asarray(success))[::-1]
    return bool(success[best] >= s[min(k, s.size) - 1] - 1e-12)
