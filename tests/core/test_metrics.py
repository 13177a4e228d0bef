"""The decision-quality metrics (core/metrics.py) on hand-made frames with known answers."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from pcavoid.core import Settings, config_grid, parse_kernel
from pcavoid.core.engine import Config, Evaluator
from pcavoid.core.metrics import (
    TIE_BREAKS,
    MetricAccumulator,
    MetricOptions,
    MetricSums,
    ranking,
)
from pcavoid.core.records import ConeBatch, Scan, ScanBatch, batch_scans
from pcavoid.core.spikes import spike_sectors
from pcavoid.errors import ConfigError
from pcavoid.frames.spec import RunSpec
from pcavoid.io.writers import write_mcap
from pcavoid.jobs.sweep import SweepPlan, sweep_log
from pcavoid.sim.scenes import profile_scan

T0 = 1_700_000_000_000_000_000
GREEDY = parse_kernel("greedy")


def _scan(ranges: np.ndarray, k: int = 0, range_max: float = 30.0) -> Scan:
    """One scan of ``ranges`` over [-90, +90] deg (beam b at -90 + b * 180 / (B - 1) deg)."""
    inc = math.pi / (ranges.size - 1)
    r = np.asarray(ranges, dtype=np.float32)
    return Scan("/scan", T0 + k * 100_000_000, T0 + k, "laser", -math.pi / 2, inc, 0.05, range_max, r)


def _beam_angles(n: int) -> np.ndarray:
    return -math.pi / 2 + np.arange(n) * (math.pi / (n - 1))


def _measure(
    batches: Sequence[ScanBatch | ConeBatch],
    configs: Sequence[Config],
    settings: Settings | None = None,
    options: MetricOptions | None = None,
) -> MetricSums:
    acc = MetricAccumulator(Evaluator(configs, settings), options)
    for b in batches:
        acc.add(b)
    return acc.sums


def _one_batch(scans: Sequence[Scan]) -> ScanBatch:
    (batch,) = batch_scans(scans, max_frames=len(scans))
    return batch


def _walls(front: float = 8.0, side: float = 1.0, beams: int = 721) -> np.ndarray:
    """Ranges of a dead end: walls at y = +-``side`` and x = ``front`` (every beam hits)."""
    a = _beam_angles(beams)
    with np.errstate(divide="ignore"):
        to_side = np.where(np.abs(np.sin(a)) > 1e-12, side / np.abs(np.sin(a)), np.inf)
        to_front = np.where(np.cos(a) > 1e-12, front / np.cos(a), np.inf)
    return np.minimum(to_side, to_front)


def test_a_wall_ahead_gives_its_distance_as_the_corridor_clearance() -> None:
    # 9 sectors of 20 deg: the middle one looks straight down the dead end and is the roomiest
    configs = [Config(GREEDY, 1.0, 1.0, 20.0)]
    sums = _measure([_one_batch([_scan(_walls(front=8.0))])], configs)
    v = sums.values(0)
    assert v["frames"] == 1 and v["blocked_rate"] == 0.0
    assert v["clearance_mean"] == pytest.approx(8.0, abs=1e-5)  # the wall, 8 m ahead
    assert v["clearance_p5"] in (7.99, 8.0)  # rounded down to a 1 cm bin (float32 beams)
    assert v["regret_mean"] == pytest.approx(0.0, abs=1e-5)  # no other corridor is longer
    # a robot wider than the dead end: the walls beside it are in its corridor, at 0 m
    narrow_end = _one_batch([_scan(_walls(front=5.0, side=0.3))])
    wide = _measure([narrow_end], configs, options=MetricOptions(robot_width=0.7)).values(0)
    assert wide["clearance_mean"] == pytest.approx(0.0, abs=1e-6)
    assert _measure([narrow_end], configs).values(0)["clearance_mean"] == pytest.approx(5.0, abs=1e-5)


def test_regret_is_zero_for_the_best_corridor_and_the_known_difference_otherwise() -> None:
    # open space (no returns), and one point 0.5 m out at 15 deg left: sector 4 (-10..+10 deg)
    # still reads 30 m, so greedy goes straight ahead, into a corridor the point is in
    ranges = np.full(721, np.inf)
    post = 4 * 15 + 360  # beam at +15 deg (0.25 deg per beam)
    ranges[post] = 0.5
    batch = _one_batch([_scan(ranges)])
    ahead = Config(GREEDY, 1.0, 1.0, 20.0)
    sums = _measure([batch], [ahead], options=MetricOptions(robot_width=0.5))
    v = sums.values(0)
    inside = 0.5 * math.cos(math.radians(15.0))  # along the heading; 0.129 m to the side, < 0.25
    assert v["clearance_mean"] == pytest.approx(inside, abs=1e-6)
    assert v["regret_mean"] == pytest.approx(30.0 - inside, abs=1e-5)  # -20 deg: free to 30 m
    # with a narrower robot the point is outside the corridor: the corridor is free, no regret
    narrow = _measure([batch], [ahead], options=MetricOptions(robot_width=0.2)).values(0)
    assert narrow["clearance_mean"] == 30.0 and narrow["regret_mean"] == 0.0


def _profiles(chosen: Sequence[int], n: int = 36) -> list[Scan]:
    """Frames whose greedy (beta 0) decision is sector ``chosen[k]``: 2 m there, 1 m elsewhere."""
    scans = []
    for k, c in enumerate(chosen):
        r = np.ones(n)
        r[c] = 2.0
        scans.append(profile_scan(r, time_ns=T0 + k * 100_000_000))
    return scans


def _split(scans: Sequence[Scan], sizes: Sequence[int]) -> list[ScanBatch]:
    out, at = [], 0
    big = _one_batch(scans)
    for size in sizes:
        out.append(big.take(slice(at, at + size)))
        at += size
    assert at == len(scans)
    return out


def _same_sums(a: MetricSums, b: MetricSums) -> None:
    for f in dataclasses.fields(MetricSums):
        if f.name in ("compute_s", "compute_frames"):
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        if np.asarray(x).dtype.kind == "f":
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12, err_msg=f.name)
        else:
            np.testing.assert_array_equal(x, y, err_msg=f.name)


def test_jitter_and_switches_are_counted_across_batch_boundaries() -> None:
    chosen = [18, 18, 20, 20, 20, 17, 18, 18]  # 5 deg sectors: heading changes 0,10,0,0,15,5,0
    scans = _profiles(chosen)
    configs = [Config(GREEDY, 1.0, 0.0, 5.0)]
    whole = _measure([_one_batch(scans)], configs)
    v = whole.values(0)
    assert int(whole.pairs[0]) == 7 and int(whole.switches[0]) == 3
    assert v["jitter_mean_deg"] == pytest.approx(30.0 / 7)
    assert v["switch_rate"] == pytest.approx(3 / 7)
    assert v["jitter_p95_deg"] == 15.0
    for sizes in ([1] * 8, [3, 5], [2, 1, 4, 1]):
        _same_sums(_measure(_split(scans, sizes), configs), whole)


def test_spike_injection_hits_the_hashed_sector_whatever_the_batching() -> None:
    rng = np.random.default_rng(3)
    chosen = rng.integers(0, 36, 60).tolist()
    scans = _profiles(chosen)
    configs = config_grid([GREEDY, parse_kernel("gaussian")], betas=[0.0])
    options = MetricOptions(seed=11)
    whole = _measure([_one_batch(scans)], configs, options=options)
    at = spike_sectors(11, np.arange(60, dtype=np.int64), 36)  # width group 0, frames 0..59
    moved = int(np.count_nonzero(at != np.array(chosen)))  # 1 m or 2 m: all below range_max
    assert int(whole.spike_eligible[0]) == moved
    assert int(whole.spike_jumps[0]) == moved  # greedy, beta 0: a lone 12 m reading always wins
    assert whole.values(0)["spike_rate"] == 1.0
    assert int(whole.spike_eligible[1]) == moved  # the Gaussian sees the same spikes...
    for sizes in ([7] * 8 + [4], [1, 59], [30, 30]):
        split = _measure(_split(scans, sizes), configs, options=options)
        _same_sums(split, whole)


def test_pooling_two_accumulators_equals_one_over_both_but_the_pair_between() -> None:
    first, second = _profiles([18, 18, 20]), _profiles([17, 17, 22, 22])
    second = [s._replace(time_ns=s.time_ns + 10**9, stamp_ns=s.stamp_ns + 10**9) for s in second]
    configs = config_grid([GREEDY, parse_kernel("gaussian")], betas=[0.0], widths_deg=[5.0, 10.0])
    a = _measure([_one_batch(first)], configs)
    both = _measure(_split(first + second, [3, 4]), configs)
    # frame numbers restart in the second accumulator: number them as a log of its own
    b = _measure([_one_batch(second)], configs)
    pooled = a + b
    for name in ("frames", "blocked", "with_heading", "clearance_hist"):  # (spikes hash frame numbers)
        np.testing.assert_array_equal(getattr(pooled, name), getattr(both, name), err_msg=name)
    np.testing.assert_allclose(pooled.clearance_sum, both.clearance_sum, rtol=1e-12)
    np.testing.assert_allclose(pooled.regret_sum, both.regret_sum, rtol=1e-12)
    # one stream pairs frame 2 (sector 20) with frame 3 (sector 17): 15 deg at 5 deg sectors
    np.testing.assert_array_equal(both.pairs - pooled.pairs, 1)
    assert both.jitter_sum[0] - pooled.jitter_sum[0] == pytest.approx(15.0)
    assert int(pooled.frames[0]) == 7 and int(pooled.pairs[0]) == 5


def _sums(**columns: list[float]) -> MetricSums:
    n = len(next(iter(columns.values())))
    s = MetricSums.zeros(n)
    s.frames[:] = 10
    s.with_heading[:] = 10
    s.pairs[:] = 10
    for name, values in columns.items():
        getattr(s, name)[:] = values
    return s


def test_ranking_orders_by_the_metric_then_the_tie_breaks_with_nan_last() -> None:
    assert TIE_BREAKS == ("spike_rate", "regret_mean", "jitter_mean_deg")
    s = _sums(
        clearance_sum=[20.0, 30.0, 30.0, 0.0, 30.0],  # means 2, 3, 3, NaN, 3
        with_heading=[10, 10, 10, 0, 10],
        spike_eligible=[10, 10, 10, 10, 10],
        spike_jumps=[0, 5, 2, 0, 2],  # 1 and 2 and 4 tie on clearance: spikes decide 2/4 vs 1
        regret_sum=[0.0, 0.0, 4.0, 0.0, 1.0],  # then the regret: 4 before 2
    )
    assert ranking(s, "clearance_mean") == [4, 2, 1, 0, 3]
    assert ranking(s, "spike_rate") == [0, 3, 4, 2, 1]  # lower is better; 3's regret is NaN: after 0
    with pytest.raises(ConfigError, match="cannot rank by 'speed'"):
        ranking(s, "speed")


def _ring(front: float, others: float) -> ConeBatch:
    """Four 30 deg sonar cones (ahead, left, behind, right), one frame."""
    center = np.radians([0.0, 90.0, 180.0, -90.0])
    return ConeBatch(
        topic="/sonar",
        sensors=("s0", "s1", "s2", "s3"),
        center=center,
        half_width=np.full(4, math.radians(15.0)),
        range_min=np.full(4, 0.02),
        range_max=np.full(4, 3.0),
        values=np.array([[front, others, others, others]]),
        time_ns=np.array([T0], dtype=np.int64),
        stamp_ns=np.array([T0], dtype=np.int64),
        frame=np.zeros(1, dtype=np.int64),
        reported=np.ones((1, 4), dtype=bool),
    )


def test_a_sonar_cone_counts_as_the_arc_across_it() -> None:
    # 20 deg sectors: the front cone (2 m) overlaps the middle three, the side cones (0.3 m) the
    # outer ones; the middle sector (heading 0) is the roomiest
    sums = _measure([_ring(2.0, 0.3)], [Config(GREEDY, 1.0, 1.0, 20.0)])
    arc = np.radians(np.linspace(-15.0, 15.0, 9))  # the cone as 9 points 2 m out
    inside = np.abs(2.0 * np.sin(arc)) <= 0.25
    expected = float((2.0 * np.cos(arc))[inside].min())  # 2 cos(3.75 deg)
    assert expected == pytest.approx(1.99572, abs=1e-5)
    v = sums.values(0)
    assert v["clearance_mean"] == pytest.approx(expected, abs=1e-6)
    # a max_range reading is no echo: nothing in the corridor, up to the horizon (3 m)
    assert _measure([_ring(3.0, 0.3)], [Config(GREEDY, 1.0, 1.0, 20.0)]).values(0)["clearance_mean"] == 3.0


def _brute_force(
    x: np.ndarray, y: np.ndarray, obstacle: np.ndarray, headings: np.ndarray, hw: float, horizon: float
) -> np.ndarray:
    """The definition, every point against every heading, in one 2-D matrix product (at least
    two headings: see Corridors._nearest)."""
    assert headings.size >= 2
    to_along = np.stack([np.cos(headings), np.sin(headings)]).astype(np.float32)
    to_lateral = np.stack([-np.sin(headings), np.cos(headings)]).astype(np.float32)
    xy = np.stack([x, y], axis=-1).astype(np.float32).reshape(-1, 2)
    shape = (*x.shape, headings.size)
    along = (xy @ to_along).reshape(shape)
    lateral = np.abs(xy @ to_lateral).reshape(shape)
    cap = np.float32(horizon)
    inside = (lateral <= np.float32(hw)) & (along >= 0) & obstacle[..., None]
    out: np.ndarray = np.minimum(np.where(inside, along, cap).min(axis=1), cap).astype(np.float64)
    return out


def _rays(rng: np.random.Generator, frames: int, beams: int, span_deg: float) -> tuple[np.ndarray, ...]:
    start = rng.uniform(-math.pi, math.pi)
    bearings = start + np.linspace(0.0, math.radians(span_deg), beams, endpoint=span_deg < 360)
    if rng.random() < 0.3:
        bearings = rng.permutation(bearings)  # any column order (a ring of cones)
    d = rng.choice([0.05, 0.3, 1.0, 4.0, 20.0], (frames, beams)) * rng.uniform(0.5, 1.5, (frames, beams))
    d[rng.random(d.shape) < 0.05] = 0.0  # too close: an obstacle at the sensor
    d[rng.random(d.shape) < 0.02] = -0.4  # behind the sensor (a negative reading)
    obstacle = rng.random(d.shape) < 0.85
    return bearings, d.astype(np.float32), obstacle


@pytest.mark.parametrize("seed", range(16))
def test_the_corridor_search_is_the_brute_force_bit_for_bit(seed: int) -> None:
    from pcavoid.core.corridors import Corridors, corridor_clearance

    rng = np.random.default_rng(seed)
    bearings, d, obstacle = _rays(rng, 40, int(rng.integers(2, 400)), float(rng.choice([90, 270, 360])))
    hw = float(rng.choice([0.05, 0.25, 0.65, 2.0]))
    horizon = float(rng.choice([3.0, 12.0, 30.0]))
    corridors = Corridors.of_rays(bearings, d, obstacle, hw, horizon)
    c, s = np.cos(bearings).astype(np.float32), np.sin(bearings).astype(np.float32)
    x, y = d * c, d * s
    for width in (2.0, 5.0, 7.5, 45.0):
        for reference in (0.0, float(rng.uniform(-4, 4))):
            headings = np.radians((np.arange(int(360 // width)) + 0.5) * width - 180.0) + reference
            expected = _brute_force(x, y, obstacle, headings, hw, horizon)
            assert np.array_equal(corridors.clearance(headings), expected), (width, reference)
            rows = np.asarray(rng.random(d.shape[0]) < 0.4, dtype=bool)
            assert np.array_equal(corridors.clearance(headings, rows), expected[rows])
    irregular = np.sort(rng.uniform(-7.0, 7.0, 9)).astype(np.float64)
    expected = _brute_force(x, y, obstacle, irregular, hw, horizon)
    assert np.array_equal(corridors.clearance(irregular), expected)
    assert np.array_equal(corridor_clearance(x, y, obstacle, irregular, hw, horizon), expected)


@pytest.mark.parametrize("far_m", [0.2, 0.6, 1.01, 3.0])
def test_the_corridor_search_keeps_points_on_the_corridor_edges(far_m: float) -> None:
    from pcavoid.core.corridors import Corridors

    # points half a width to the side of each heading (just inside and just outside), at the
    # far distance, just below it and well beyond it; around the whole circle
    hw, headings = 0.25, np.radians(np.arange(-178.5, 180.0, 3.0))
    r = np.array([0.7 * far_m, far_m, 1.0001 * far_m, 4 * far_m, 29.0])
    edge = np.arcsin(np.minimum(1.0, hw / r))
    offsets = np.concatenate([edge * (1 - 1e-4), -edge * (1 - 1e-4), edge * (1 + 1e-4), -edge])
    bearings = (headings[::7, None] + offsets[None, :]).ravel()
    d = np.tile(np.concatenate([r, r, r, r]), headings[::7].size)[None, :].astype(np.float32)
    d = np.repeat(d, 3, axis=0)
    obstacle = np.ones(d.shape, dtype=bool)
    obstacle[2, ::2] = False  # no return: not an obstacle
    corridors = Corridors.of_rays(bearings, d, obstacle, hw, 30.0, far_m=far_m)
    x, y = d * np.cos(bearings).astype(np.float32), d * np.sin(bearings).astype(np.float32)
    for h in (headings, headings + math.radians(1.0), headings[::5] - math.radians(0.3)):
        h = h.astype(np.float64)
        expected = _brute_force(x, y, obstacle, h, hw, 30.0)
        assert np.array_equal(corridors.clearance(h), expected)
    assert (_brute_force(x, y, obstacle, headings[::7], hw, 30.0) < 30.0).all()  # edge points count


def _spikes_in_full(ev: Evaluator, batch: ScanBatch, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Eligible and jumped (C, F) the plain way: evaluate the spiked R of every frame."""
    res = ev.evaluate(batch, decisions_only=True)
    rows = np.arange(len(batch))
    value = min(batch.max_range, batch.horizon(ev.settings.binning))
    spiked, at, raised = [], [], []
    for gi, grid in enumerate(ev.grids()):
        a = spike_sectors(seed + 7919 * gi, batch.frame, grid.n)
        r = res.ranges[gi].copy()
        raised.append(r[rows, a] < value)
        r[rows, a] = value
        spiked.append(r)
        at.append(a)
    at_c = np.stack([at[g] for g in ev.group_of])
    eligible = np.stack([raised[g] for g in ev.group_of]) & ~res.blocked & (res.sector != at_c)
    return eligible, ev.sectors_from_ranges(spiked) == at_c


@pytest.mark.parametrize("seed", range(6))
def test_the_spike_shortcut_decides_as_the_full_evaluation(seed: int) -> None:
    from pcavoid.core.spikes import SpikeInjection

    rng = np.random.default_rng(seed)
    frames, n = 40, 36
    profiles = rng.uniform(0.5, 11.0, (frames, n))
    profiles[rng.random(profiles.shape) < 0.3] = 12.0  # free sectors: plateaus at range_max
    profiles[:, : int(rng.integers(0, 8))] = 0.0  # a blocked edge
    profiles[rng.integers(0, frames)] = 12.0  # all free
    profiles[rng.integers(0, frames)] = 0.0  # all blocked
    mirror = rng.integers(0, frames, 5)
    profiles[mirror] = (profiles[mirror] + profiles[mirror, ::-1]) / 2  # symmetric: exact ties
    batch = _one_batch([profile_scan(p, time_ns=T0 + k) for k, p in enumerate(profiles)])
    kernels = [parse_kernel(k) for k in ("greedy", "gaussian", "rational", "box:radius=2", "triangular")]
    ev = Evaluator(config_grid(kernels, [0.0, 0.5, 1, 3], [0.0, 1, 2], [5.0, 10.0, 20.0]))
    spikes = SpikeInjection(ev, batch, seed)
    ev.evaluate(batch, decisions_only=True, observe=spikes.observe)
    eligible, jumps = spikes.per_config()
    full_eligible, full_jumps = _spikes_in_full(ev, batch, seed)
    assert np.array_equal(eligible, full_eligible)
    assert np.array_equal(eligible & jumps, eligible & full_jumps)
    assert eligible.sum() > 1000 and (eligible & jumps).sum() > 100
    assert spikes.full_groups >= 1  # the ties (greedy on plateaus, mirrors) were computed in full


def test_the_spike_shortcut_alone_decides_clear_calls() -> None:
    from pcavoid.core.spikes import SpikeInjection

    rng = np.random.default_rng(9)
    profiles = rng.uniform(0.5, 11.0, (50, 36))  # no two sectors alike, none at range_max
    batch = _one_batch([profile_scan(p, time_ns=T0 + k) for k, p in enumerate(profiles)])
    ev = Evaluator(config_grid([parse_kernel("gaussian"), parse_kernel("rational")], [0.5, 2], [0.0, 1.0]))
    spikes = SpikeInjection(ev, batch, 3)
    ev.evaluate(batch, decisions_only=True, observe=spikes.observe)
    assert spikes.full_groups == 0
    eligible, jumps = spikes.per_config()
    full_eligible, full_jumps = _spikes_in_full(ev, batch, 3)
    assert np.array_equal(eligible & jumps, full_eligible & full_jumps)
    assert 0 < (eligible & jumps).sum() < eligible.sum()  # some spikes win, some do not


def test_the_best_corridor_is_found_from_the_chosen_ones_first() -> None:
    from pcavoid.core.corridors import Corridors, chosen_and_best

    rng = np.random.default_rng(4)
    bearings, d, obstacle = _rays(rng, 60, 300, 360)
    d[::3] = np.float32(50.0)  # every third frame: nothing in reach, every corridor free
    corridors = Corridors.of_rays(bearings, d, obstacle, 0.25, 12.0)
    headings = np.radians(np.arange(-88.0, 90.0, 4.0))
    full = corridors.clearance(headings)
    sectors = rng.integers(0, headings.size, (5, 60))
    sectors[:, 1::3] = 7  # some frames agree on a sector
    chosen, best = chosen_and_best(corridors, headings, sectors)
    assert np.array_equal(chosen, full[np.arange(60), sectors])
    assert np.array_equal(best, full.max(axis=1))
    assert (best[::3] == 12.0).all() and (best < 12.0).any()


def test_jitter_percentile_of_whole_sector_steps_is_exact(tmp_path: Path) -> None:
    r = np.full(36, 2.0)
    profiles = []
    for k in range(40):
        x = r.copy()
        x[10 + 3 * (k % 2)] = 9.0  # the open sector alternates 3 sectors (15 deg) apart
        profiles.append(profile_scan(x, time_ns=T0 + k * 100_000_000))
    p = tmp_path / "alt.mcap"
    write_mcap(p, profiles)
    res = sweep_log(p, SweepPlan(RunSpec(config_grid([parse_kernel("greedy")], betas=[0.0]))))
    assert res.sums is not None
    v = res.sums.values(0)
    assert v["jitter_p95_deg"] == 15.0 and v["jitter_mean_deg"] == pytest.approx(15.0)


def test_a_too_close_sonar_reading_is_an_obstacle_for_the_sweep_too() -> None:
    from pcavoid.core.records import ConeBatch
    from pcavoid.core.sectors import BinningPolicy

    b = ConeBatch(
        topic="/s",
        sensors=("a", "b"),
        center=np.array([0.0, 1.5]),
        half_width=np.array([0.2, 0.2]),
        range_min=np.full(2, 0.02),
        range_max=np.full(2, 3.0),
        values=np.array([[-np.inf, 3.0]]),
        time_ns=np.zeros(1, np.int64),
        stamp_ns=np.zeros(1, np.int64),
        frame=np.zeros(1, np.int64),
        reported=np.ones((1, 2), bool),
    )
    _, ranges, obstacle = b.points(BinningPolicy(), per_cone=3)
    # -inf: an obstacle at the sensor's range_min across its cone (not at the robot's centre)
    assert obstacle[0, :3].all() and (ranges[0, :3] == 0.02).all()
    assert not obstacle[0, 3:].any()  # max_range: no echo
