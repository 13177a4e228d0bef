"""Robust filters (erosion, median, trimmed) in the kernel registry, on profiles with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from pcavoid.core import smoothing
from pcavoid.core.clearance import clearance
from pcavoid.core.decision import decide
from pcavoid.core.engine import Evaluator
from pcavoid.core.kernels import KERNELS, parse_kernel
from pcavoid.core.param_grid import config_grid
from pcavoid.core.records import batch_scans
from pcavoid.core.sectors import SectorGrid
from pcavoid.core.smoothing import Edge, apply_filter, kernel_bank, kernel_matrix, smooth
from pcavoid.core.spikes import SpikeInjection
from pcavoid.errors import ConfigError
from pcavoid.sim.scenes import paper_profile, profile_scan

T0 = 1_700_000_000_000_000_000
P5 = np.array([0.1, 0.5, 0.2, 0.0, 0.2])
FILTERS = ("erosion", "median", "trimmed")


def _raw(spec: str, p: np.ndarray, edge: Edge = Edge.TRUNCATE) -> np.ndarray:
    return apply_filter(p, parse_kernel(spec), edge, full_circle=edge is Edge.WRAP)


def test_the_filters_are_registered_with_their_defaults() -> None:
    assert {name for name, kt in KERNELS.items() if kt.is_filter} == set(FILTERS)
    assert [parse_kernel(s).label for s in FILTERS] == ["erosion:k=1", "median:k=1", "trimmed:cut=1,k=2"]
    for spec in ("erosion:k=3", "median:k=0", "trimmed:cut=2,k=4"):
        assert parse_kernel(parse_kernel(spec).label) == parse_kernel(spec)
    assert not parse_kernel("gaussian").is_filter and parse_kernel("median").is_filter


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("median:radius=2", "takes no radius"),
        ("erosion:k=1.5", "k must be a whole number"),
        ("erosion:k=inf", "k must be a finite number"),
        ("trimmed:cut=3", "cut must be at most k"),
        ("trimmed:cut=0.5", "cut must be a whole number"),
        ("median:w=1", "has no parameter 'w'"),
    ],
)
def test_bad_filter_parameters_are_refused(spec: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_kernel(spec)


def test_a_filter_has_no_kernel_matrix() -> None:
    with pytest.raises(ConfigError, match="is a filter"):
        kernel_matrix(parse_kernel("median"), 8)


def test_truncated_edges_take_only_the_sectors_of_the_view() -> None:
    assert _raw("erosion", P5).tolist() == [0.1, 0.1, 0.0, 0.0, 0.0]
    assert _raw("median", P5) == pytest.approx([0.3, 0.2, 0.2, 0.2, 0.1])  # an edge: mean of two
    assert _raw("trimmed", P5) == pytest.approx([0.2, 0.15, 0.5 / 3, 0.2, 0.2])
    assert _raw("erosion:k=0", P5).tolist() == P5.tolist()
    assert _raw("median:k=9", P5) == pytest.approx(np.full(5, 0.2))  # the whole view
    for spec in FILTERS:  # nothing to renormalise: renormalize is truncate
        assert np.array_equal(_raw(spec, P5, Edge.RENORMALIZE), _raw(spec, P5))


def test_wrapped_edges_go_round_the_circle() -> None:
    assert _raw("erosion", P5, Edge.WRAP).tolist() == [0.1, 0.1, 0.0, 0.0, 0.0]
    assert _raw("median", P5, Edge.WRAP).tolist() == [0.2, 0.2, 0.2, 0.2, 0.1]
    assert _raw("erosion:k=2", P5, Edge.WRAP).tolist() == [0.0] * 5
    # a window wider than the circle holds each sector once: the median of all four
    assert _raw("median:k=5", np.array([0.1, 0.2, 0.3, 0.4]), Edge.WRAP) == pytest.approx([0.25] * 4)
    assert _raw("trimmed:k=3,cut=3", P5, Edge.WRAP) == pytest.approx([0.2] * 5)  # keeps one of five
    with pytest.raises(ConfigError, match="360"):
        apply_filter(P5, parse_kernel("median"), Edge.WRAP)
    with pytest.raises(ConfigError, match="360"):
        kernel_bank([parse_kernel("median")], 5, Edge.WRAP)


@pytest.mark.parametrize("spec", FILTERS)
def test_q_is_normalised_and_all_zero_stays_zero(spec: str) -> None:
    q = smooth(np.stack([P5, np.zeros(5)]), parse_kernel(spec))
    assert q[0].sum() == pytest.approx(1.0)
    assert np.allclose(q[0], _raw(spec, P5) / _raw(spec, P5).sum())
    assert q[1].tolist() == [0.0] * 5


def test_the_paper_profile_erosion_and_median_pick_the_broad_region() -> None:
    """ALGORITHM.md section 5: R = 1 m, 10 m in sector 4, 8 m in 22-26; alpha 1, beta 0."""
    grid = SectorGrid.from_degrees(180, 5)
    r = np.ones(36)
    r[4], r[22:27] = 10.0, 8.0
    assert np.array_equal(r, paper_profile(36))
    p = clearance(r, grid.centers, 1.0, 0.0)
    assert int(decide(smooth(p, parse_kernel("greedy")), grid.centers).sector) == 4
    for spec in ("erosion", "erosion:k=2", "median", "median:k=2", "trimmed"):
        q = smooth(p, parse_kernel(spec))
        assert 22 <= int(decide(q, grid.centers).sector) <= 26, spec
    eroded = smooth(p, parse_kernel("erosion"))
    assert eroded[4] == eroded[0] == eroded.min()  # the isolated spike is gone entirely
    median = smooth(p, parse_kernel("median"))
    assert median[4] == median[0] == median.min()


@pytest.mark.parametrize("edge", [Edge.TRUNCATE, Edge.WRAP])
def test_frames_are_filtered_at_once_as_one_by_one(edge: Edge, monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(1)
    p = rng.uniform(0, 1, (3, 4, 24))
    for spec in ("erosion:k=2", "median:k=3", "trimmed:k=4,cut=2"):
        whole = _raw(spec, p, edge)
        assert whole.shape == p.shape
        one_by_one = np.array([[_raw(spec, row, edge) for row in block] for block in p])
        assert np.array_equal(whole, one_by_one)
        monkeypatch.setattr(smoothing, "FILTER_CHUNK_VALUES", 50)  # blocks of a few rows
        assert np.array_equal(_raw(spec, p, edge), whole)
        monkeypatch.undo()
        # the same values as sorting each window by hand
        k = int(parse_kernel(spec).radius_value)
        row = p[1, 2]
        i = 11
        window = np.sort(row[np.arange(i - k, i + k + 1) % 24])  # sector 11: no edge within k
        expected = {"erosion": window[0], "median": window[k]}.get(spec.split(":")[0])
        if expected is None:
            expected = window[2:-2].mean()
        assert whole[1, 2, i] == pytest.approx(expected)


@pytest.mark.parametrize("spec", FILTERS)
def test_mirror_symmetric_p_gets_exactly_mirror_symmetric_q(spec: str) -> None:
    rng = np.random.default_rng(2)
    half = rng.uniform(0, 1, (20, 18))
    p = np.concatenate([half, half[:, ::-1]], axis=1)
    p /= p.sum(axis=1, keepdims=True)
    q = smooth(p, parse_kernel(spec))
    assert np.array_equal(q, q[:, ::-1])


def test_a_bank_of_kernels_and_filters_gives_each_its_own_q() -> None:
    rng = np.random.default_rng(4)
    p = rng.uniform(0, 1, (6, 36))
    specs = ["gaussian", "median:k=2", "greedy", "erosion"]
    kernels = [parse_kernel(s) for s in specs]
    bank = kernel_bank(kernels, 36)
    assert bank.linear.tolist() == [True, False, True, False]
    q = bank.smooth(p)
    for i, k in enumerate(kernels):
        alone = kernel_bank([k], 36).smooth(p)[0]
        assert np.array_equal(q[i], alone), specs[i]  # the kernels' Q bit for bit as without filters
    assert np.array_equal(bank.select([3, 0]).smooth(p), q[[3, 0]])
    m = bank.matrices()
    assert np.isnan(m[1]).all() and np.isnan(m[3]).all()
    assert np.array_equal(m[2], np.eye(36))
    raw = bank.smooth(p, normalize=False)
    assert np.array_equal(raw[3], _raw("erosion", p))


def test_the_evaluator_decides_on_the_filtered_q() -> None:
    rng = np.random.default_rng(6)
    profiles = rng.uniform(0.5, 11.0, (30, 36))
    (batch,) = batch_scans([profile_scan(r, time_ns=T0 + i) for i, r in enumerate(profiles)])
    kernels = [parse_kernel(s) for s in ("greedy", "erosion:k=2", "trimmed")]
    ev = Evaluator(config_grid(kernels, [1.0, 2.0], [0.0, 1.0]))
    res = ev.evaluate(batch)
    grid = ev.grids()[0]
    for c, cfg in enumerate(ev.configs):
        p = clearance(res.ranges[0], grid.centers, np.array([cfg.alpha]), np.array([cfg.beta]))[0]
        dec = decide(smooth(p, cfg.kernel), grid.centers, grid.reference, res.ranges[0])
        assert np.array_equal(res.sector[c], dec.sector), cfg.label
    detail = ev.detail(batch, 3, 2)
    assert detail.q.sum() == pytest.approx(1.0) and int(detail.decision.sector) == res.sector[2, 3]


def test_a_filter_resists_the_injected_spikes() -> None:
    """One spurious max-range reading per frame: greedy (beta 0) always jumps to it, the Gaussian
    often, a filter with k >= 1 rarely: only where the spike fills a notch between high sectors
    (uniform random profiles are full of them; about 2-10 % over 400 frames)."""
    rng = np.random.default_rng(8)
    profiles = rng.uniform(0.5, 11.0, (200, 36))
    (batch,) = batch_scans([profile_scan(r, time_ns=T0 + i) for i, r in enumerate(profiles)])
    specs = ("greedy", "gaussian", "erosion", "erosion:k=2", "median", "trimmed")
    ev = Evaluator(config_grid([parse_kernel(s) for s in specs], [1.0], [0.0, 1.0]))
    spikes = SpikeInjection(ev, batch, 5)
    res = ev.evaluate(batch, decisions_only=True, observe=spikes.observe)
    eligible, jumps = spikes.per_config()
    rate = (eligible & jumps).sum(axis=1) / eligible.sum(axis=1)
    by_kernel = {cfg.kernel.label: float(rate[c]) for c, cfg in enumerate(ev.configs) if cfg.beta == 0}
    assert by_kernel.pop("greedy") == 1.0
    assert by_kernel.pop("gaussian:w=1,radius=4") > 0.3
    assert max(by_kernel.values()) <= 0.12, by_kernel
    assert by_kernel["erosion:k=2"] < by_kernel["erosion:k=1"]
    assert spikes.full_groups == 1  # the filters' spiked decisions were computed in full
    # ... and they are those of evaluating the spiked ranges
    rows = np.arange(len(batch))
    at = spikes.at[0]
    spiked = res.ranges[0].copy()
    spiked[rows, at] = spikes.value
    full = ev.sectors_from_ranges([spiked]) == at[None, :]
    assert np.array_equal(eligible & jumps, eligible & full)
