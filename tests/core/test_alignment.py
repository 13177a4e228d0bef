"""Eq. 1's alignment term over a full view: the paper's ``|cos theta|`` and ``max(0, cos theta)``
(ALGORITHM.md section 2; docs/decisions.md, "Eq. 1 over a full view")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pcavoid.core import Edge, Settings, config_grid, parse_kernel
from pcavoid.core.clearance import Alignment, alignment_cos, clearance, default_alignment
from pcavoid.core.decision import decide
from pcavoid.core.engine import Config, Evaluator
from pcavoid.core.goal import goal_clearance
from pcavoid.core.records import ScanBatch, batch_scans
from pcavoid.core.sectors import SectorGrid
from pcavoid.core.spikes import SpikeInjection, spike_sectors
from pcavoid.errors import ConfigError
from pcavoid.sim.scenes import profile_scan

T0 = 1_700_000_000_000_000_000
FULL = Settings(fov_deg=360.0, edge=Edge.WRAP)


def _batch(profiles: np.ndarray, fov_deg: float) -> ScanBatch:
    scans = [profile_scan(p, fov_deg=fov_deg, time_ns=T0 + k) for k, p in enumerate(profiles)]
    (batch,) = batch_scans(scans, max_frames=len(scans))
    assert isinstance(batch, ScanBatch)
    return batch


def _behind_and_ahead() -> tuple[SectorGrid, np.ndarray, int, int]:
    """A 360 deg frame of 36 sectors of 10 deg: R = 1 m everywhere, 3 m in the sector centred at
    175 deg (behind), 2 m in the one centred at 5 deg (ahead)."""
    grid = SectorGrid.from_degrees(360, 10)
    deg = np.degrees(grid.centers)
    behind, ahead = int(np.argmin(np.abs(deg - 175))), int(np.argmin(np.abs(deg - 5)))
    r = np.ones(grid.n)
    r[behind], r[ahead] = 3.0, 2.0
    return grid, r, behind, ahead


def test_over_360_deg_abs_takes_the_sector_behind_and_forward_the_one_ahead() -> None:
    grid, r, behind, ahead = _behind_and_ahead()
    theta = grid.centers
    p_abs = clearance(r, theta, 1.0, 1.0, alignment=Alignment.ABS)
    p_fwd = clearance(r, theta, 1.0, 1.0, alignment=Alignment.FORWARD)
    # the analytic P of eq. 1 under each reading
    w_abs = r * np.abs(np.cos(theta))
    w_fwd = r * np.maximum(0.0, np.cos(theta))
    assert p_abs == pytest.approx(w_abs / w_abs.sum(), abs=1e-12)
    assert p_fwd == pytest.approx(w_fwd / w_fwd.sum(), abs=1e-12)
    # 3 cos 5 deg behind beats 2 cos 5 deg ahead under |cos|; max(0, cos) gives behind nothing
    assert p_abs[behind] == pytest.approx(3 * math.cos(math.radians(5)) / w_abs.sum())
    assert p_fwd[behind] == 0.0 and (p_fwd[np.abs(theta) > math.pi / 2] == 0).all()
    assert int(decide(p_abs, theta).sector) == behind
    assert int(decide(p_fwd, theta).sector) == ahead
    # the same through the engine, greedy and the gaussian, on a scan of that frame
    batch = _batch(r[None, :], 360.0)
    configs = config_grid([parse_kernel("greedy"), parse_kernel("gaussian")], widths_deg=[10.0])
    for alignment, want in ((Alignment.ABS, 175.0), (Alignment.FORWARD, 5.0), (None, 5.0)):
        settings = Settings(fov_deg=360.0, edge=Edge.WRAP, alignment=alignment)
        res = Evaluator(configs, settings).evaluate(batch)
        assert np.degrees(res.heading[:, 0]) == pytest.approx([want, want]), alignment


def test_up_to_180_deg_the_two_readings_decide_alike() -> None:
    rng = np.random.default_rng(22)
    kernels = [parse_kernel(k) for k in ("greedy", "gaussian", "box:radius=2", "erosion")]
    for fov, widths in ((180.0, [5.0, 10.0]), (120.0, [4.0, 10.0]), (90.0, [5.0]), (179.0, [1.0])):
        for w in widths:
            grid = SectorGrid.from_degrees(fov, w)
            assert np.array_equal(
                alignment_cos(grid.centers, Alignment.ABS), alignment_cos(grid.centers, Alignment.FORWARD)
            )
        n = round(fov / widths[0])
        profiles = rng.uniform(0.2, 11.0, (30, n))
        profiles[rng.random(profiles.shape) < 0.2] = 12.0  # plateaus: ties
        profiles[3] = 0.0  # a blocked frame
        batch = _batch(profiles, fov)
        configs = config_grid(kernels, [0.5, 1.0], [0.0, 1.0, 2.0], widths)
        ev_abs = Evaluator(configs, Settings(fov_deg=fov, alignment=Alignment.ABS))
        ev_fwd = Evaluator(configs, Settings(fov_deg=fov, alignment=Alignment.FORWARD))
        a, f = ev_abs.evaluate(batch), ev_fwd.evaluate(batch)
        for name in ("sector", "heading", "q_max", "margin", "blocked", "greedy_sector"):
            assert np.array_equal(getattr(a, name), getattr(f, name), equal_nan=name != "blocked"), (
                fov,
                name,
            )
        assert Settings(fov_deg=fov).eq1_alignment() is Alignment.ABS  # the paper's, as before


def test_the_default_follows_the_field_of_view_and_bad_values_are_refused() -> None:
    assert default_alignment(180.0) is Alignment.ABS and default_alignment(90.0) is Alignment.ABS
    assert default_alignment(180.5) is Alignment.FORWARD and default_alignment(360.0) is Alignment.FORWARD
    assert Settings().eq1_alignment() is Alignment.ABS and FULL.eq1_alignment() is Alignment.FORWARD
    assert Settings(fov_deg=270.0).eq1_alignment() is Alignment.FORWARD
    assert Settings(alignment=Alignment.FORWARD).eq1_alignment() is Alignment.FORWARD
    assert Settings(fov_deg=360.0, alignment=Alignment.ABS).eq1_alignment() is Alignment.ABS
    assert Settings().eq1_alignment(goal=True) is Alignment.FORWARD  # the closed loop's
    assert Settings(alignment="abs").alignment is Alignment.ABS  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="alignment must be abs or forward, got 'back'"):
        Settings(alignment="back")  # type: ignore[arg-type]


def test_about_a_goal_abs_is_the_papers_cosine_of_the_goal_offset() -> None:
    grid = SectorGrid.from_degrees(180, 10)
    r = np.full((1, grid.n), 4.0)
    goal = np.array([math.radians(80.0)])
    fwd = goal_clearance(r, grid.centers, goal)
    absolute = goal_clearance(r, grid.centers, goal, alignment=Alignment.ABS)
    off = grid.centers - goal[0]
    assert fwd[0] == pytest.approx(np.maximum(0, np.cos(off)) / np.maximum(0, np.cos(off)).sum(), abs=1e-12)
    assert absolute[0] == pytest.approx(np.abs(np.cos(off)) / np.abs(np.cos(off)).sum(), abs=1e-12)
    assert fwd[0, 0] == 0.0 < absolute[0, 0]  # -85 deg: 165 deg from the goal


def _spikes_in_full(ev: Evaluator, batch: ScanBatch, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Eligible and jumped (C, F) by spiking R and evaluating every configuration in full."""
    res = ev.evaluate(batch)
    value = min(batch.max_range, batch.horizon(ev.settings.binning))
    rows = np.arange(len(batch))
    spiked, at = [], []
    for gi, grid in enumerate(ev.grids()):
        a = spike_sectors(seed + 7919 * gi, batch.frame, grid.n)
        r = res.ranges[gi].copy()
        r[rows, a] = value
        spiked.append(r)
        at.append(a)
    at_c = np.stack([at[g] for g in ev.group_of])
    raised = np.stack([res.ranges[g][rows, at[g]] < value for g in ev.group_of])
    eligible = raised & ~res.blocked & (res.sector != at_c)
    return eligible, ev.sectors_from_ranges(spiked) == at_c


@pytest.mark.parametrize("seed", range(3))
def test_the_spike_rate_with_forward_alignment_is_that_of_a_full_evaluation(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    profiles = rng.uniform(0.5, 11.0, (60, 72))
    profiles[rng.random(profiles.shape) < 0.1] = 12.0
    batch = _batch(profiles, 360.0)
    kernels = [parse_kernel(k) for k in ("greedy", "gaussian", "rational", "triangular", "box:radius=2")]
    configs = config_grid(kernels, [0.5, 1.0, 2.0], [0.0, 1.0, 2.0], [5.0, 10.0])
    rates = {}
    for alignment in Alignment:
        ev = Evaluator(configs, Settings(fov_deg=360.0, edge=Edge.WRAP, alignment=alignment))
        spikes = SpikeInjection(ev, batch, seed)
        ev.evaluate(batch, decisions_only=True, observe=spikes.observe)
        eligible, jumps = spikes.per_config()
        full_eligible, full_jumps = _spikes_in_full(ev, batch, seed)
        assert np.array_equal(eligible, full_eligible)
        assert np.array_equal(eligible & jumps, eligible & full_jumps), alignment
        rates[alignment] = (eligible & jumps).sum() / eligible.sum()
        # where eq. 1 gives a sector behind no alignment (beta > 0), a spike there cannot win
        at = np.stack([spike_sectors(seed + 7919 * g, batch.frame, ev.grids()[g].n) for g in ev.group_of])
        centers = [ev.grids()[g].centers for g in ev.group_of]
        behind = np.stack([np.abs(c[a]) > math.pi / 2 for c, a in zip(centers, at, strict=True)])
        aligned = np.array([c.beta > 0 for c in configs])[:, None]
        won_behind = (eligible & jumps & behind & aligned).sum()
        assert (won_behind == 0) if alignment is Alignment.FORWARD else (won_behind > 0), alignment
    assert rates[Alignment.FORWARD] < rates[Alignment.ABS]


def test_an_explicit_alignment_about_a_goal_is_honoured() -> None:
    """``--alignment abs`` with a goal is the closed loop's ``|cos(theta - g)|^beta`` in replay and
    sweep too (so replaying such a run makes its decisions); the default about a goal is forward."""
    r = np.linspace(1.0, 3.0, 36)[None, :]
    goal = np.array([math.radians(80.0)])
    for alignment in (Alignment.ABS, Alignment.FORWARD, None):
        ev = Evaluator([Config(parse_kernel("greedy"))], Settings(alignment=alignment))
        p, _ = ev.group_arrays(0, r, goal)
        expected = goal_clearance(r, ev.grids()[0].centers, goal, 1.0, 1.0, alignment or Alignment.FORWARD)
        assert np.array_equal(p[0], expected)
