from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pcavoid.core.clearance import clearance
from pcavoid.core.decision import decide, tie_rank
from pcavoid.core.kernels import parse_kernel
from pcavoid.core.sectors import SectorGrid
from pcavoid.core.smoothing import smooth
from pcavoid.sim.scenes import paper_profile


@given(
    st.lists(st.one_of(st.just(0.0), st.floats(1e-3, 100.0)), min_size=1, max_size=72),
    st.floats(0.0, 3.0),
    st.floats(0.0, 3.0),
)
def test_p_sums_to_one_unless_every_sector_is_blocked(r: list[float], alpha: float, beta: float) -> None:
    ranges = np.array(r)
    grid_centers = np.linspace(-1.5, 1.5, ranges.size)
    p = clearance(ranges, grid_centers, alpha, beta)
    assert np.isfinite(p).all() and (p >= 0).all()
    if p.any():
        assert p.sum() == pytest.approx(1.0)
    else:
        assert not (ranges > 0).any()


def test_eq1_exact_values() -> None:
    centers = np.radians([-60.0, 0.0, 60.0])
    p = clearance(np.array([2.0, 1.0, 4.0]), centers, alpha=1.0, beta=1.0)
    w = np.array([2 * 0.5, 1.0, 4 * 0.5])
    assert p == pytest.approx(w / w.sum())
    p2 = clearance(np.array([2.0, 1.0, 4.0]), centers, alpha=2.0, beta=0.0)
    assert p2 == pytest.approx(np.array([4.0, 1.0, 16.0]) / 21)


def test_all_blocked_is_zero_not_nan_and_alpha_zero_keeps_blocked_sectors_at_zero() -> None:
    assert clearance(np.zeros(5), np.zeros(5)).tolist() == [0.0] * 5
    p = clearance(np.array([0.0, 2.0, 0.0]), np.zeros(3), alpha=0.0, beta=0.0)
    assert p.tolist() == [0.0, 1.0, 0.0]


def test_vectorised_parameters_equal_one_by_one() -> None:
    rng = np.random.default_rng(1)
    r = rng.uniform(0, 5, (7, 12))
    centers = SectorGrid.from_degrees(180, 15).centers
    alphas, betas = np.array([0.5, 1.0, 2.0]), np.array([0.0, 1.0, 2.0])
    many = clearance(r, centers, alphas, betas)
    assert many.shape == (3, 7, 12)
    for i in range(3):
        assert np.allclose(many[i], clearance(r, centers, alphas[i], betas[i]))


def test_paper_claim_greedy_takes_the_isolated_peak_gaussian_the_broad_region() -> None:
    grid = SectorGrid.from_degrees(180, 5)
    p = clearance(paper_profile(), grid.centers, 1.0, 0.0)
    greedy = decide(p, grid.centers)
    assert int(greedy.sector) == 4
    q = smooth(p, parse_kernel("gaussian"))
    gauss = decide(q, grid.centers)
    assert int(gauss.sector) == 24
    assert q[4] < p[4]  # A is lowered to B
    assert q[24] > q[4]  # D is now the highest


def test_tie_goes_to_the_sector_closest_to_the_reference_then_lower_index() -> None:
    centers = SectorGrid.from_degrees(180, 45).centers  # -67.5, -22.5, 22.5, 67.5
    assert tie_rank(centers).tolist() == [2, 0, 1, 3]
    q = np.array([0.3, 0.2, 0.2, 0.3])
    assert int(decide(q, centers).sector) == 0
    q = np.array([0.1, 0.4, 0.4, 0.1])
    d = decide(q, centers)
    assert int(d.sector) == 1
    assert float(d.margin) == 0.0
    q = np.array([0.1, 0.2, 0.4, 0.3])
    d = decide(q, centers)
    assert int(d.sector) == 2
    assert float(d.heading) == pytest.approx(math.radians(22.5))
    assert float(d.q_max) == 0.4
    assert float(d.margin) == pytest.approx(0.1)


def test_blocked_status() -> None:
    centers = np.radians([-45.0, 45.0])
    d = decide(np.zeros((1, 2)), centers)
    assert d.sector.tolist() == [-1] and d.blocked.tolist() == [True] and np.isnan(d.heading).all()
    d = decide(np.array([[0.4, 0.6]]), centers, ranges=np.array([[1.0, 0.2]]), safety_distance=0.3)
    assert d.sector.tolist() == [1] and d.blocked.tolist() == [True]
    d = decide(np.array([[0.4, 0.6]]), centers, ranges=np.array([[1.0, 0.5]]), safety_distance=0.3)
    assert d.blocked.tolist() == [False]


def test_huge_alpha_or_ranges_never_give_nan() -> None:
    centers = SectorGrid.from_degrees(180, 5).centers
    p = clearance(paper_profile(), centers, alpha=400.0, beta=0.0)
    assert np.isfinite(p).all() and p.sum() == pytest.approx(1.0) and int(p.argmax()) == 4
    p = clearance(np.full(36, 1e300), centers, alpha=3.0, beta=1.0)
    assert np.isfinite(p).all() and p.sum() == pytest.approx(1.0)


def test_a_sector_centred_at_90_degrees_has_no_alignment_with_beta_above_zero() -> None:
    grid = SectorGrid.from_degrees(360, 60)  # centres -150, -90, -30, 30, 90, 150
    r = np.array([0.0, 5.0, 0.0, 0.0, 0.0, 0.0])
    p = clearance(r, grid.centers, 1.0, 1.0)
    assert p.tolist() == [0.0] * 6
    assert decide(p, grid.centers).blocked.item()


def test_a_chosen_sector_with_no_clearance_is_blocked_even_without_a_safety_distance() -> None:
    centers = SectorGrid.from_degrees(180, 36).centers
    r = np.array([5.0, 5.0, 0.0, 5.0, 5.0])
    q = smooth(clearance(r, centers, 1.0, 0.0), parse_kernel("box:radius=2"))
    d = decide(q, centers, ranges=r)
    assert int(d.sector) == 2 and bool(d.blocked)
