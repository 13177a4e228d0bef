"""The rank correlations and bootstrap of bench/bench_agreement.py (bench/agreement_stats.py)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

from agreement_stats import average_ranks, in_top, interval, kendall, resample_counts, spearman


def test_ties_share_their_average_rank() -> None:
    assert average_ranks(np.array([3.0, 1.0, 3.0, 2.0])).tolist() == [3.5, 1.0, 3.5, 2.0]


def test_perfect_and_reversed_orders() -> None:
    x = np.arange(10.0)
    assert spearman(x, x**3) == pytest.approx(1.0)
    assert spearman(x, -x) == pytest.approx(-1.0)
    assert kendall(x, np.exp(x)) == pytest.approx(1.0)
    assert kendall(x, -x) == pytest.approx(-1.0)
    assert math.isnan(spearman(x, np.ones(10)))  # a constant has no ranks to correlate


def test_they_are_scipys() -> None:
    stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(5)
    for _ in range(50):
        n = int(rng.integers(4, 40))
        x = rng.integers(0, 6, n).astype(float)  # many ties
        y = x + rng.normal(0, 2, n).round(0)
        assert spearman(x, y) == pytest.approx(stats.spearmanr(x, y).statistic, abs=1e-12)
        assert kendall(x, y) == pytest.approx(stats.kendalltau(x, y).statistic, abs=1e-12)


def test_resamples_draw_every_world_n_times_in_all() -> None:
    counts = resample_counts(125, 200, seed=1)
    assert counts.shape == (200, 125) and (counts.sum(axis=1) == 125).all()
    assert 0.55 < (counts > 0).mean() < 0.72  # about 1 - 1/e of the worlds are in a draw
    assert (resample_counts(125, 3, seed=1) == counts[:3]).all()  # seeded


def test_the_top_three_counts_a_tie_with_the_third() -> None:
    success = np.array([0.5, 0.7, 0.6, 0.6, 0.4])
    assert in_top(1, success) and in_top(2, success) and in_top(3, success)
    assert not in_top(0, success)
    assert interval([1.0, 2.0, math.nan, 3.0]) == pytest.approx((1.05, 2.95))
