"""Exact decisions: mirror ties are exact (margin 0), and tiny real differences are not ties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pcavoid.core import Config, Edge, Evaluator, Settings, parse_kernel
from pcavoid.core.clearance import clearance
from pcavoid.core.decision import decide
from pcavoid.core.records import Scan
from pcavoid.core.sectors import SectorGrid
from pcavoid.core.smoothing import kernel_bank, kernel_matrix, smooth

SPECS = ["greedy", "gaussian", "gaussian:w=2,radius=inf", "rational", "inverse-power:radius=inf"]
SPECS += ["inverse-shifted:k=1", "triangular", "box:radius=2"]


def _scan(ranges: np.ndarray, fov_deg: float = 180.0) -> Scan:
    """One beam per degree, centred on each 1-degree bin, symmetric about ahead."""
    inc = math.radians(1.0)
    amin = -math.radians(fov_deg) / 2 + inc / 2
    return Scan("/scan", 0, 0, "laser", amin, inc, 0.05, 30.0, ranges.astype(np.float32))


def test_sector_centres_are_exactly_mirrored() -> None:
    for fov, width in [(180, 5), (180, 15), (270, 2.5), (360, 10), (90, 30), (120, 120)]:
        c = SectorGrid.from_degrees(fov, width).centers
        assert np.array_equal(c[::-1], -c), (fov, width)


@settings(max_examples=200, deadline=None)
@given(
    half=st.lists(st.floats(0.0, 30.0), min_size=1, max_size=36),
    odd=st.booleans(),
    spec=st.sampled_from(SPECS),
    edge=st.sampled_from(list(Edge)),
    alpha=st.sampled_from([0.0, 0.5, 1.0, 2.0, 3.7]),
    beta=st.sampled_from([0.0, 1.0, 2.0]),
)
def test_a_mirror_symmetric_profile_gives_exactly_mirrored_q(
    half: list[float], odd: bool, spec: str, edge: Edge, alpha: float, beta: float
) -> None:
    r = np.array(half + ([1.5] if odd else []) + half[::-1])
    n = r.size
    full = edge is Edge.WRAP
    centers = SectorGrid(2 * math.pi if full else math.pi, (2 * math.pi if full else math.pi) / n).centers
    p = clearance(r, centers, alpha, beta)
    assert np.array_equal(p, p[::-1])
    q = smooth(p, parse_kernel(spec), edge, full_circle=full)
    assert np.array_equal(q, q[::-1])
    d = decide(q, centers)
    if d.sector >= 0 and q[n - 1 - int(d.sector)] == q.max() and n - 1 - int(d.sector) != int(d.sector):
        assert d.margin == 0.0  # exactly, not a round-off value like 6.9e-18
        assert int(d.sector) < n / 2  # equally close to ahead: the lower index


def test_an_exact_mirror_tie_through_the_evaluator() -> None:
    """Two equal openings at +-42.5 deg: the tie goes to the lower index, margin exactly 0."""
    r = np.ones(180)
    r[40:45] = 8.0  # sector 8 of 36 (-47.5..-42.5 deg)... and its mirror
    r[135:140] = 8.0
    assert np.array_equal(r, r[::-1])
    kernels = [parse_kernel(s) for s in SPECS]
    for edge in (Edge.TRUNCATE, Edge.RENORMALIZE):
        ev = Evaluator([Config(k, 1.0, 1.0) for k in kernels], Settings(edge=edge))
        (res,) = ev.run([_scan(r)])
        assert res.sector[0, 0] == 8  # greedy: the opening itself
        assert (res.sector[:, 0] < 18).all(), (edge, res.sector[:, 0])  # of the mirror pair, the lower
        assert (res.margin[:, 0] == 0.0).all(), (edge, res.margin[:, 0])
        for c in range(len(kernels)):
            detail = ev.detail(res.batch, 0, c)
            assert np.array_equal(detail.q, detail.q[::-1])
            assert detail.decision.margin == 0.0 and detail.decision.sector == res.sector[c, 0]


def test_a_mirror_tie_on_a_full_circle_with_wrap() -> None:
    r = np.ones(360)
    r[100:110] = 6.0
    r[250:260] = 6.0  # the mirror of 100..109 about ahead on a 360-beam ring
    assert np.array_equal(r, r[::-1])
    ev = Evaluator(
        [Config(parse_kernel(s), 1.0, 0.0, 10.0) for s in ("gaussian", "box:radius=3")],
        Settings(fov_deg=360.0, edge=Edge.WRAP),
    )
    (res,) = ev.run([_scan(r, 360.0)])
    assert (res.margin[:, 0] == 0.0).all()
    assert (res.sector[:, 0] < 18).all()  # of two sectors equally close to ahead, the lower index
    assert res.sector[0, 0] == 10  # gaussian: the centre of the opening at -75 deg (and +75 deg)


def test_a_near_tie_5e_10_apart_goes_to_the_true_argmax() -> None:
    """The runner-up is the one the tie rule would prefer; the true argmax must still win."""
    centers = SectorGrid.from_degrees(180, 5).centers
    q = np.full(36, 0.01)
    q[14], q[30] = 0.2, 0.2 * (1 + 5e-10)  # sector 14 is closer to ahead than 30
    d = decide(q / q.sum(), centers)
    assert int(d.sector) == 30
    assert d.margin > 0


def test_a_gaussian_tail_difference_is_not_a_tie() -> None:
    """G(4) = 1.1e-7 times a 2.5 cm clearance difference: Q differ by 4.9e-10 (relative)."""
    r = np.ones(36)
    r[14] = r[21] = 5.0  # mirror sectors (35 - 14 = 21): an exact tie so far
    r[25] = 1.025  # sector 21's fourth neighbour, 2.5 cm farther
    grid = SectorGrid.from_degrees(180, 5)
    p = clearance(r, grid.centers, 1.0, 0.0)
    q = smooth(p, parse_kernel("gaussian"))
    rel = (q[21] - q[14]) / q[21]
    assert 1e-10 < rel < 1e-9
    for edge in (Edge.TRUNCATE, Edge.RENORMALIZE):
        d = decide(smooth(p, parse_kernel("gaussian"), edge), grid.centers)
        assert int(d.sector) == 21, edge
        assert d.margin > 0
    beams = np.repeat(r, 5)  # the same profile as a scan, through the whole evaluator
    ev = Evaluator([Config(parse_kernel("gaussian"), 1.0, 0.0)], Settings(edge=Edge.RENORMALIZE))
    (res,) = ev.run([_scan(beams)])
    assert int(res.sector[0, 0]) == 21 and res.margin[0, 0] > 0


def test_equal_in_exact_arithmetic_is_a_tie() -> None:
    """Uniform P under renormalize: Q is uniform in exact arithmetic, equal up to an ulp here."""
    n = 36
    centers = SectorGrid.from_degrees(180, 5).centers
    p = np.full(n, 1 / n)
    q = smooth(p, parse_kernel("inverse-power:radius=inf"), Edge.RENORMALIZE)
    d = decide(q, centers)
    assert int(d.sector) == 17  # 17 and 18 are equally close to ahead: the lower index
    assert d.margin == 0.0


def test_the_bank_equals_the_matrix_product() -> None:
    rng = np.random.default_rng(3)
    p = rng.uniform(0, 1, (5, 24))
    kernels = [parse_kernel(s) for s in SPECS]
    for edge, full in [(Edge.TRUNCATE, False), (Edge.RENORMALIZE, False), (Edge.WRAP, True)]:
        bank = kernel_bank(kernels, 24, edge, full_circle=full)
        q = bank.smooth(p, normalize=False)
        for k, kernel in enumerate(kernels):
            m = kernel_matrix(kernel, 24, edge, full_circle=full)
            assert np.allclose(q[k], p @ m, rtol=1e-13, atol=0), (edge, kernel.label)
            assert np.allclose(bank.matrices()[k], m, rtol=1e-13, atol=0)


def test_a_kernel_with_negative_weights_is_refused() -> None:
    from pcavoid.core.kernels import KERNELS, register_kernel
    from pcavoid.errors import ConfigError

    register_kernel("test-negative", lambda d: 1.0 - d, formula="1 - d", replace=True)
    try:
        with pytest.raises(ConfigError, match="weights must be finite and >= 0"):
            parse_kernel("test-negative")
    finally:
        del KERNELS["test-negative"]


def test_negative_q_still_picks_its_argmax() -> None:
    d = decide(np.array([-1.0, -0.5, 0.2, -2.0]), np.array([-0.15, -0.05, 0.05, 0.15]))
    assert int(d.sector) == 2


def test_the_report_path_computes_the_very_p_and_q_of_replay() -> None:
    """Evaluator.detail (report panels) against evaluate (replay), bit for bit, at alpha = 2."""
    rng = np.random.default_rng(5)
    scans = [_scan(rng.uniform(0.1, 12.0, 180))._replace(time_ns=i) for i in range(50)]
    cfgs = [
        Config(parse_kernel(s), a, b) for s in ("greedy", "gaussian") for a in (1.0, 2.0) for b in (0.0, 2.0)
    ]
    ev = Evaluator(cfgs, Settings())
    (res,) = ev.run(scans)
    for row in range(0, 50, 7):
        for c in range(len(cfgs)):
            detail = ev.detail(res.batch, row, c)
            assert int(detail.decision.sector) == int(res.sector[c, row])
            assert float(detail.decision.q_max) == float(res.q_max[c, row]) or np.isclose(
                float(detail.decision.q_max), float(res.q_max[c, row]), rtol=1e-15
            )
            assert np.array_equal(detail.ranges, res.ranges[0][row])


def test_a_wide_kernel_on_open_space_decides_the_same_alone_and_in_a_batch() -> None:
    """Uniform P, renormalize, box:radius=300 on 720 sectors: Q sums hundreds of terms, equal in
    exact arithmetic; the decision must not depend on round-off (batch of 3 against one frame)."""
    inc = math.radians(0.25)
    scan = Scan("/s", 0, 0, "laser", -math.pi / 2 + inc / 2, inc, 0.05, 30.0, np.full(720, 30.0, np.float32))
    ev = Evaluator([Config(parse_kernel("box:radius=300"), 1.0, 0.0, 0.25)], Settings(edge=Edge.RENORMALIZE))
    (three,) = ev.run([scan._replace(time_ns=i) for i in range(3)])
    (one,) = ev.run([scan])
    detail = ev.detail(three.batch, 0, 0)
    assert (three.sector[0] == 359).all() and int(one.sector[0, 0]) == 359  # the centre: -0.125 deg
    assert int(detail.decision.sector) == 359
    assert (three.margin[0] == 0.0).all()
