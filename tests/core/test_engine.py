from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from pcavoid.core import (
    Config,
    Edge,
    Evaluator,
    Settings,
    batch_scans,
    config_grid,
    parse_kernel,
)
from pcavoid.core.records import Scan
from pcavoid.sim.scenes import corridor_run, paper_profile, profile_scan


def _scan(ranges: np.ndarray, angle_min: float, inc: float, t: int = 0, topic: str = "/scan") -> Scan:
    r = np.asarray(ranges, dtype=np.float32)
    return Scan(topic, t, t, "laser", angle_min, inc, 0.05, 12.0, r)


def test_paper_claim_end_to_end_in_the_core() -> None:
    configs = config_grid([parse_kernel("greedy"), parse_kernel("gaussian")], betas=[0.0])
    ev = Evaluator(configs)
    (result,) = ev.run([profile_scan(paper_profile())])
    assert result.sector[:, 0].tolist() == [4, 24]
    assert result.greedy_sector[:, 0].tolist() == [4, 4]
    assert np.degrees(result.heading[:, 0]).tolist() == pytest.approx([-67.5, 32.5])


def test_vectorised_evaluation_equals_frame_by_frame_detail() -> None:
    kernels = [
        parse_kernel(s) for s in ("greedy", "gaussian:w=1.5", "rational", "triangular", "box:radius=2")
    ]
    configs = config_grid(kernels, [0.5, 2.0], [0.0, 1.0], [5.0, 10.0])
    ev = Evaluator(configs, Settings(safety_distance=0.3))
    scans = list(corridor_run(40))
    (batch,) = list(batch_scans(scans, 64))
    res = ev.evaluate(batch)
    assert res.sector.shape == (len(configs), 40)
    for c in range(0, len(configs), 7):
        for f in (0, 13, 39):
            d = ev.detail(batch, f, c)
            assert int(d.decision.sector) == res.sector[c, f]
            assert bool(d.decision.blocked) == res.blocked[c, f]
            assert float(d.decision.q_max) == pytest.approx(res.q_max[c, f])
            assert d.p.sum() == pytest.approx(1.0)


def test_batches_split_on_geometry_and_keep_frame_numbers() -> None:
    inc = math.radians(1)
    scans = [_scan(np.full(180, 2.0), -math.pi / 2, inc, t) for t in range(5)]
    scans += [_scan(np.full(90, 2.0), -math.pi / 2, 2 * inc, t) for t in range(5, 8)]
    batches = list(batch_scans(scans, max_frames=3))
    assert [len(b) for b in batches] == [3, 2, 3]
    assert np.concatenate([b.frame for b in batches]).tolist() == list(range(8))
    ev = Evaluator(config_grid([parse_kernel("gaussian")]))
    assert sum(r.sector.shape[1] for r in ev.run(scans, 3)) == 8


def test_unknown_sectors_are_counted_and_all_blocked_frames_have_no_sector() -> None:
    inc = math.radians(1)
    empty = _scan(np.full(180, np.nan), -math.pi / 2, inc)
    (res,) = Evaluator(config_grid([parse_kernel("gaussian")])).run([empty])
    assert res.sector.tolist() == [[-1]] and res.blocked.tolist() == [[True]]
    assert res.unknown_sectors.tolist() == [[36]] and res.dropped_nan == 180


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(0.1, 10.0), min_size=36, max_size=36),
    st.integers(1, 35),
    st.sampled_from(["greedy", "gaussian", "rational:radius=inf", "triangular", "box:radius=2"]),
)
def test_rotating_a_360_scan_by_whole_sectors_rotates_the_decision(
    r: list[float], shift: int, spec: str
) -> None:
    n = 36
    ranges = np.array(r)
    ev = Evaluator(
        [Config(parse_kernel(spec), alpha=1.0, beta=0.0, sector_width_deg=10.0)],
        Settings(fov_deg=360, edge=Edge.WRAP),
    )
    base = profile_scan(ranges, fov_deg=360, beams_per_sector=3)
    moved = profile_scan(np.roll(ranges, shift), fov_deg=360, beams_per_sector=3)
    (a,) = ev.run([base])
    (b,) = ev.run([moved])
    assume(a.margin[0, 0] > 1e-9)  # a unique maximum: the tie rule is not rotation-invariant
    assert b.sector[0, 0] == (a.sector[0, 0] + shift) % n
    assert b.q_max[0, 0] == pytest.approx(a.q_max[0, 0])


def test_decisions_only_gives_the_same_decisions() -> None:
    kernels = [parse_kernel(s) for s in ("greedy", "gaussian", "rational:radius=inf", "box:radius=2")]
    ev = Evaluator(config_grid(kernels, [0.5, 2.0], [0.0, 1.0], [5.0, 15.0]), Settings(safety_distance=0.4))
    (batch,) = list(batch_scans(list(corridor_run(60)), 64))
    full, fast = ev.evaluate(batch), ev.evaluate(batch, decisions_only=True)
    for name in ("sector", "heading", "blocked", "greedy_sector"):
        assert np.array_equal(getattr(full, name), getattr(fast, name), equal_nan=True), name
    assert np.isnan(fast.q_max).all() and np.isnan(fast.margin).all()
    assert np.array_equal(ev.sectors_from_ranges(full.ranges), full.sector)
