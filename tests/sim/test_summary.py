"""The statistics of a closed-loop study: Wilson intervals, bootstrap over worlds, paired verdicts."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import astuple

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pcavoid.core.engine import Config
from pcavoid.core.kernels import Kernel
from pcavoid.sim.loop import Outcome, RunResult
from pcavoid.sim.summary import (
    A_BETTER,
    B_BETTER,
    MIN_WORLDS_FOR_VERDICT,
    NOT_COMPARED,
    NOT_SUPPORTED,
    Estimate,
    baseline_index,
    bootstrap_mean,
    comparison_pairs,
    summarize,
    wilson,
)

GREEDY = Config(Kernel("greedy"))
GAUSSIAN = Config(Kernel("gaussian"))
BOX = Config(Kernel("box"))


def run(
    world: int, config: int, seed: int, outcome: Outcome, score: float = 0.0, time_s: float = 10.0
) -> RunResult:
    return RunResult(
        world=f"w{world}",
        world_index=world,
        config=config,
        seed=seed,
        outcome=outcome,
        time_s=time_s,
        path_m=2.0 * time_s,
        score=score,
        steps=int(time_s * 10),
        blocked_steps=0,
        contact=(1.0, 2.0) if outcome is Outcome.COLLISION else None,
        trace=np.zeros((2, 3), dtype=np.float32),
    )


def study(outcomes: dict[int, Sequence[Outcome]], worlds: int, seeds: int = 3) -> list[RunResult]:
    """Per configuration, the outcome of each world (cycled); every run of a world scores 0.25
    on success."""
    out = []
    for c, pattern in outcomes.items():
        for w in range(worlds):
            o = pattern[w % len(pattern)]
            for s in range(seeds):
                out.append(run(w, c, s, o, 0.25 if o is Outcome.SUCCESS else 0.0))
    return out


S, C, T = Outcome.SUCCESS, Outcome.COLLISION, Outcome.TIMEOUT


# -- Wilson -----------------------------------------------------------------------------------------


def test_wilson_textbook_values() -> None:
    low, high = wilson(8, 10)
    assert low == pytest.approx(0.4902, abs=5e-4) and high == pytest.approx(0.9433, abs=5e-4)
    low, high = wilson(0, 10)  # the "rule of three"-like bound of no events: 0 to 0.2775
    assert low == 0.0 and high == pytest.approx(0.2775, abs=5e-4)
    low, high = wilson(10, 10)
    assert low == pytest.approx(1 - 0.2775, abs=5e-4) and high == 1.0
    low, high = wilson(50, 100)
    assert low == pytest.approx(0.4038, abs=5e-4) and high == pytest.approx(0.5962, abs=5e-4)
    assert all(math.isnan(v) for v in wilson(0, 0))


@pytest.mark.parametrize("n", [1, 2, 5, 30])
def test_wilson_every_k_of_n(n: int) -> None:
    intervals = [wilson(k, n) for k in range(n + 1)]
    assert intervals[0][0] == 0.0 and intervals[-1][1] == 1.0
    for k, (low, high) in enumerate(intervals):
        assert 0.0 <= low <= k / n <= high <= 1.0
        mirror = wilson(n - k, n)  # symmetric in success and failure
        assert low == pytest.approx(1 - mirror[1]) and high == pytest.approx(1 - mirror[0])
    lows = [i[0] for i in intervals]
    assert lows == sorted(lows)


@given(st.integers(1, 10_000), st.data())
def test_wilson_narrows_with_more_trials(n: int, data: st.DataObject) -> None:
    k = data.draw(st.integers(0, n))
    low, high = wilson(k, n)
    low4, high4 = wilson(4 * k, 4 * n)
    assert high4 - low4 < high - low


def test_wilson_refuses_impossible_counts() -> None:
    with pytest.raises(ValueError, match="0 <= k <= n"):
        wilson(3, 2)
    with pytest.raises(ValueError, match="0 <= k <= n"):
        wilson(-1, 2)


# -- bootstrap over worlds ----------------------------------------------------------------------------


def test_bootstrap_interval_contains_the_mean_and_shrinks_with_more_worlds() -> None:
    values = np.random.default_rng(7).uniform(0.0, 0.5, 400)
    widths = []
    for w in (10, 40, 400):
        e = bootstrap_mean(values[:w], np.random.default_rng(0))
        assert e.value == pytest.approx(values[:w].mean())
        assert e.low < e.value < e.high
        widths.append(e.high - e.low)
    assert widths[0] > widths[1] > widths[2]
    # about 2 * 1.96 * sd / sqrt(n) for 400 worlds (sd of U(0, 0.5) is 0.144)
    assert widths[2] == pytest.approx(2 * 1.96 * 0.5 / math.sqrt(12 * 400), rel=0.2)


def test_bootstrap_is_seeded() -> None:
    values = np.random.default_rng(1).uniform(0, 1, 30)
    a = bootstrap_mean(values, np.random.default_rng(5))
    assert a == bootstrap_mean(values, np.random.default_rng(5))
    assert a != bootstrap_mean(values, np.random.default_rng(6))
    one = bootstrap_mean(np.array([0.3]), np.random.default_rng(0))
    assert (one.value, one.low, one.high) == (0.3, 0.3, 0.3)
    none = bootstrap_mean(np.zeros(0), np.random.default_rng(0))
    assert math.isnan(none.value) and math.isnan(none.low) and math.isnan(none.high)


# -- per configuration ---------------------------------------------------------------------------------


def test_summary_counts_rates_and_success_only_means() -> None:
    results = [
        run(0, 0, 0, S, 0.4, time_s=10.0),
        run(0, 0, 1, C),
        run(1, 0, 0, S, 0.2, time_s=20.0),
        run(1, 0, 1, T, time_s=100.0),
        run(1, 0, 2, T, time_s=100.0),
    ]
    s = summarize(results, [GREEDY]).configs[0]
    assert (s.runs, s.worlds, s.successes, s.collisions, s.timeouts) == (5, 2, 2, 1, 2)
    assert s.success.rate == pytest.approx(0.4) and (s.success.low, s.success.high) == wilson(2, 5)
    assert s.timeout.rate == pytest.approx(0.4) and s.collision.rate == pytest.approx(0.2)
    assert s.mean_time_s == pytest.approx(15.0) and s.mean_path_m == pytest.approx(30.0)
    # the mean over worlds of per-world means: world 0 (0.4 + 0) / 2, world 1 (0.2 + 0 + 0) / 3
    assert s.score.value == pytest.approx((0.2 + 0.2 / 3) / 2)
    assert s.label == GREEDY.label


def test_a_configuration_with_no_success_has_no_mean_time() -> None:
    s = summarize([run(0, 0, 0, C), run(0, 1, 0, S, 0.3)], [GREEDY, BOX]).configs
    assert math.isnan(s[0].mean_time_s) and math.isnan(s[0].mean_path_m)
    assert s[1].mean_time_s == 10.0


def test_runs_naming_a_missing_configuration_are_refused() -> None:
    with pytest.raises(ValueError, match="configuration 2 of 2"):
        summarize([run(0, 2, 0, S)], [GREEDY, BOX])


# -- paired comparisons --------------------------------------------------------------------------------


def test_a_clear_winner_is_supported_and_equal_configurations_are_not() -> None:
    # greedy collides in 3 of 4 worlds; gaussian always succeeds; box is greedy's twin
    results = study({0: [C, C, S, C], 1: [S], 2: [C, C, S, C]}, worlds=24)
    summary = summarize(results, [GREEDY, GAUSSIAN, BOX])
    by_pair = {(c.a, c.b): c for c in summary.comparisons}
    assert set(by_pair) == {(1, 0), (2, 0), (2, 1)}  # every pair; the baseline greedy is B
    win = by_pair[1, 0]
    assert win.comparable and win.pairs == 72 and win.worlds == 24
    assert win.success_diff.value == pytest.approx(0.75)
    assert win.success_diff.low > 0.4 and win.success_verdict == A_BETTER
    assert win.score_diff.value == pytest.approx(0.75 * 0.25) and win.score_verdict == A_BETTER
    twin = by_pair[2, 0]
    assert (twin.success_diff.value, twin.success_diff.low, twin.success_diff.high) == (0.0, 0.0, 0.0)
    assert twin.success_verdict == NOT_SUPPORTED and twin.score_verdict == NOT_SUPPORTED
    lose = by_pair[2, 1]
    assert lose.success_diff.high < 0 and lose.success_verdict == B_BETTER


def test_a_small_noisy_difference_is_not_supported() -> None:
    # gaussian wins one world more than greedy of 20: the interval spans 0
    greedy = [S] * 10 + [C] * 10
    gaussian = [S] * 10 + [C] * 9 + [S]
    cmp = summarize(study({0: greedy, 1: gaussian}, worlds=20), [GREEDY, GAUSSIAN]).comparisons[0]
    assert cmp.success_diff.low <= 0 <= cmp.success_diff.high
    assert cmp.success_verdict == NOT_SUPPORTED


def test_an_interval_touching_zero_by_rounding_does_not_exclude_it() -> None:
    assert not Estimate(0.07, 1e-17, 0.15).excludes_zero()
    assert not Estimate(-0.07, -0.15, -1e-17).excludes_zero()
    assert Estimate(0.07, 1e-3, 0.15).excludes_zero() and Estimate(-0.07, -0.15, -1e-3).excludes_zero()


def test_too_few_worlds_give_no_verdict() -> None:
    n = MIN_WORLDS_FOR_VERDICT - 1
    cmp = summarize(study({0: [C], 1: [S]}, worlds=n), [GREEDY, GAUSSIAN]).comparisons[0]
    assert cmp.success_diff.low == 1.0  # every world agrees: the bootstrap alone would say so
    assert cmp.success_verdict == NOT_SUPPORTED and f"only {n} worlds" in cmp.note
    enough = summarize(study({0: [C], 1: [S]}, worlds=n + 1), [GREEDY, GAUSSIAN]).comparisons[0]
    assert enough.success_verdict == A_BETTER and enough.note == ""


def test_only_identical_world_seed_sets_are_compared() -> None:
    results = study({0: [C], 1: [S]}, worlds=10, seeds=3)
    results = [r for r in results if not (r.config == 1 and r.seed == 2)]  # one seed fewer for #1
    cmp = summarize(results, [GREEDY, GAUSSIAN]).comparisons[0]
    assert not cmp.comparable and cmp.success_verdict == NOT_COMPARED == cmp.score_verdict
    assert "#1 ran 20" in cmp.note and "#0 ran 30" in cmp.note and "20 in common" in cmp.note
    assert math.isnan(cmp.success_diff.value)


def test_the_baseline_is_greedy_when_present_and_is_always_b() -> None:
    assert baseline_index([GAUSSIAN, BOX, GREEDY]) == 2
    assert baseline_index([GAUSSIAN, BOX]) == 0
    results = study({0: [S], 1: [S], 2: [C]}, worlds=8)
    summary = summarize(results, [GAUSSIAN, BOX, GREEDY])
    assert summary.baseline == 2
    assert [(c.a, c.b) for c in summary.comparisons] == [(0, 2), (1, 2), (1, 0)]
    assert summary.comparisons[0].success_verdict == A_BETTER  # gaussian beats greedy


def test_many_configurations_are_compared_against_the_baseline_only() -> None:
    assert comparison_pairs(10, 3, all_pairs=False) == [(i, 3) for i in range(10) if i != 3]
    assert len(comparison_pairs(10, 3, all_pairs=True)) == 45
    configs = [Config(Kernel("gaussian"), alpha=float(a)) for a in range(9)]
    summary = summarize(study({c: [S] for c in range(9)}, worlds=2, seeds=1), configs)
    assert not summary.all_pairs and len(summary.comparisons) == 8
    assert summarize(study({c: [S] for c in range(9)}, worlds=2, seeds=1), configs, all_pairs=True).all_pairs


def test_summaries_do_not_depend_on_the_order_of_the_runs() -> None:
    rng = np.random.default_rng(3)
    results = [
        run(w, c, s, [S, C, T][int(rng.integers(3))], float(rng.uniform(0, 0.5)))
        for w in range(12)
        for c in range(2)
        for s in range(2)
    ]
    a = summarize(results, [GREEDY, GAUSSIAN], seed=4)
    b = summarize(results[::-1], [GREEDY, GAUSSIAN], seed=4)
    assert a.configs[0].success == b.configs[0].success
    # the worlds in the same order: the same draws, the same intervals (the sums may differ in the last bit)
    assert astuple(a.configs[1].score) == pytest.approx(astuple(b.configs[1].score), abs=1e-12)
    assert astuple(a.comparisons[0].score_diff) == pytest.approx(
        astuple(b.comparisons[0].score_diff), abs=1e-12
    )
    other = summarize(results, [GREEDY, GAUSSIAN], seed=5).comparisons[0].score_diff
    assert other.value == a.comparisons[0].score_diff.value and other.low != a.comparisons[0].score_diff.low
