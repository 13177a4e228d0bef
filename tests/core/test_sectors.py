from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from pcavoid.core.records import ConeBatch, ScanBatch
from pcavoid.core.sectors import (
    BeamLayout,
    BinningPolicy,
    NoReturn,
    Reduction,
    SectorGrid,
    Unknown,
    beam_angles,
    clean_ranges,
    layout_beams,
    sector_ranges,
)
from pcavoid.errors import ConfigError


def test_default_grid_has_36_sectors_over_the_forward_half_plane() -> None:
    grid = SectorGrid.from_degrees(180, 5)
    assert grid.n == 36
    assert np.degrees(grid.centers[0]) == pytest.approx(-87.5)
    assert np.degrees(grid.centers[-1]) == pytest.approx(87.5)
    assert not grid.is_full_circle


@pytest.mark.parametrize("width", [7.0, 0.0, -5.0])
def test_width_that_does_not_divide_the_fov_is_rejected(width: float) -> None:
    with pytest.raises(ConfigError, match="sector width"):
        SectorGrid.from_degrees(180, width)


def test_sectors_are_half_open_and_outside_is_minus_one() -> None:
    grid = SectorGrid.from_degrees(180, 5)
    deg = np.array([-90.0, -85.0, -85.001, 0.0, 89.999, 90.0, 135.0, -100.0])
    assert grid.sector_of(np.radians(deg)).tolist() == [0, 1, 0, 18, 35, -1, -1, -1]


def test_float32_angle_min_at_minus_half_pi_still_falls_in_sector_0() -> None:
    grid = SectorGrid.from_degrees(180, 5)
    amin = float(np.float32(-math.pi / 2))
    assert amin < -math.pi / 2
    assert grid.sector_of(np.array([amin])).tolist() == [0]


@pytest.mark.parametrize(("beam_deg", "sector_deg"), [(0.5, 1.0), (0.25, 1.0), (5.0, 5.0), (1.0, 3.0)])
def test_float32_scanner_beams_on_boundaries_open_their_sector(beam_deg: float, sector_deg: float) -> None:
    """A scanner whose beams fall on sector boundaries, as float32 stores them (drift included)."""
    grid = SectorGrid.from_degrees(180, sector_deg)
    amin = float(np.float32(-math.pi / 2))
    inc = float(np.float32(math.radians(beam_deg)))
    n = round(180 / beam_deg)
    sec = grid.sector_of(beam_angles(amin, inc, n))
    per = round(sector_deg / beam_deg)
    assert sec.tolist() == [k // per for k in range(n)]


def test_full_circle_wraps_angles() -> None:
    grid = SectorGrid.from_degrees(360, 90)
    deg = np.array([-180.0, -91.0, 0.0, 179.0, 180.0, 270.0, 359.0])
    assert grid.sector_of(np.radians(deg)).tolist() == [0, 0, 2, 3, 0, 1, 1]


def test_reference_direction_shifts_the_sectors() -> None:
    grid = SectorGrid.from_degrees(180, 5, reference_deg=30)
    assert grid.sector_of(np.radians(np.array([30.0, -60.0, 119.0]))).tolist() == [18, 0, 35]


def test_rep117_special_values_and_limits() -> None:
    r = np.array([[1.0, np.inf, -np.inf, np.nan, 0.01, 20.0, 10.0, 0.0]], dtype=np.float32)
    c = clean_ranges(r, 0.05, 10.0, BinningPolicy())
    assert c.values.dtype == np.float32
    out = c.values[0]
    assert out[0] == pytest.approx(1.0)
    assert out[1] == 10.0  # +inf: free up to range_max
    assert out[2] == 0.0  # -inf: too close
    assert np.isnan(out[3])  # NaN dropped
    assert np.isnan(out[4]) and np.isnan(out[5])  # below range_min, above range_max
    assert out[6] == 10.0  # a range_max reading counts as free space at range_max
    assert np.isnan(out[7])  # 0 < range_min: dropped
    assert c.dropped_nan == 1
    assert c.dropped_out_of_range == 3


def test_no_return_switches_and_horizon() -> None:
    r = np.array([[np.nan, 0.0, 8.0, np.inf]], dtype=np.float32)
    policy = BinningPolicy(horizon=5.0, no_return=frozenset({NoReturn.NAN, NoReturn.ZERO}))
    c = clean_ranges(r, 0.05, 10.0, policy)
    assert c.values[0].tolist() == [10.0, 10.0, 8.0, 10.0]
    assert c.dropped_nan == 0 and c.dropped_out_of_range == 0
    grid = SectorGrid.from_degrees(180, 45)
    inc = math.pi / 4
    layout = layout_beams(beam_angles(-math.pi / 2 + inc / 2, inc, 4), grid)
    r_sec, _ = sector_ranges(c.values[:, layout.order], layout, policy, horizon=5.0)
    assert r_sec.tolist() == [[5.0, 5.0, 5.0, 5.0]]


def _layout(n_beams: int, fov: float = 180, width: float = 45) -> tuple[SectorGrid, BeamLayout]:
    grid = SectorGrid.from_degrees(fov, width)
    inc = math.radians(fov) / n_beams
    angles = beam_angles(-math.radians(fov) / 2 + inc / 2, inc, n_beams)
    return grid, layout_beams(angles, grid)


def test_sector_range_is_the_smallest_valid_beam() -> None:
    _, layout = _layout(8)
    cleaned = np.array([[3.0, 2.0, np.nan, 4.0, 5.0, 5.0, np.nan, np.nan]])
    r, known = sector_ranges(cleaned[:, layout.order], layout, BinningPolicy(), horizon=10.0)
    assert r.tolist() == [[2.0, 4.0, 5.0, 0.0]]
    assert known.tolist() == [[True, True, True, False]]


def test_unknown_sector_free_and_other_reductions() -> None:
    _, layout = _layout(8)
    cleaned = np.array([[3.0, 2.0, 1.0, 4.0, 5.0, 6.0, np.nan, np.nan]])
    r, _ = sector_ranges(cleaned[:, layout.order], layout, BinningPolicy(unknown=Unknown.FREE), horizon=10.0)
    assert r.tolist() == [[2.0, 1.0, 5.0, 10.0]]
    r, _ = sector_ranges(
        cleaned[:, layout.order], layout, BinningPolicy(reduction=Reduction.MEAN), horizon=10.0
    )
    assert r.tolist() == [[2.5, 2.5, 5.5, 0.0]]
    _, layout3 = _layout(12)
    cleaned3 = np.array([[1.0, 9.0, 2.0, 4.0, 4.0, np.nan, 1, 1, 1, 2, 2, 2]])
    r, _ = sector_ranges(
        cleaned3[:, layout3.order], layout3, BinningPolicy(reduction=Reduction.MEDIAN), horizon=10.0
    )
    assert r.tolist() == [[2.0, 4.0, 1.0, 2.0]]


def test_negative_increment_gives_the_same_sectors_reversed_order() -> None:
    grid = SectorGrid.from_degrees(180, 45)
    inc = math.radians(180) / 8
    fwd = layout_beams(beam_angles(-math.pi / 2 + inc / 2, inc, 8), grid)
    rev = layout_beams(beam_angles(math.pi / 2 - inc / 2, -inc, 8), grid)
    values = np.arange(1.0, 9.0)[None, :]
    r1, _ = sector_ranges(values[:, fwd.order], fwd, BinningPolicy(), 10.0)
    r2, _ = sector_ranges(values[:, ::-1][:, rev.order], rev, BinningPolicy(), 10.0)
    assert r1.tolist() == r2.tolist() == [[1.0, 3.0, 5.0, 7.0]]


def test_no_return_zero_also_when_zero_is_a_valid_reading() -> None:
    c = clean_ranges(np.array([[0.0, 1.0]]), 0.0, 10.0, BinningPolicy(no_return=frozenset({NoReturn.ZERO})))
    assert c.values.tolist() == [[10.0, 1.0]]
    c = clean_ranges(np.array([[0.0, 1.0]]), 0.0, 10.0, BinningPolicy())
    assert c.values.tolist() == [[0.0, 1.0]]


def test_sector_count_and_horizon_are_bounded() -> None:
    with pytest.raises(ConfigError, match="at most 3600"):
        SectorGrid.from_degrees(180, 0.01)
    with pytest.raises(ConfigError, match="finite positive"):
        BinningPolicy(horizon=math.inf)


def test_regular_layout_fast_path_equals_a_per_sector_nanmin() -> None:
    rng = np.random.default_rng(3)
    grid = SectorGrid.from_degrees(180, 10)
    inc = math.radians(1.0)
    layout = layout_beams(beam_angles(-math.pi / 2 + inc / 2, inc, 180), grid)
    assert layout.regular == 10
    values = rng.uniform(0.1, 9.0, (7, 180)).astype(np.float32)
    values[rng.random(values.shape) < 0.3] = np.nan
    values[0, 20:30] = np.nan  # one sector without any valid beam
    r, known = sector_ranges(layout.gather(values), layout, BinningPolicy(), horizon=8.0)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            expected = np.nanmin(values.reshape(7, 18, 10), axis=2)
    assert np.array_equal(known, ~np.isnan(expected))
    assert np.allclose(r[known], np.minimum(expected[known], 8.0))
    assert (r[~known] == 0).all()


def _wall_scan(gap: float, range_max: float = 10.0) -> ScanBatch:
    """A wall 2 m ahead (x = 2) with a gap ``gap`` m wide about y = 0; beams every 0.25 deg over
    180 deg; through the gap (and past the wall's reach) no return (+inf)."""
    angles = np.radians(-90 + 0.25 * np.arange(720))
    with np.errstate(divide="ignore"):
        r = 2.0 / np.cos(angles)
    r[(np.abs(2.0 * np.tan(angles)) < gap / 2) | (r > range_max) | (r < 0)] = np.inf
    return ScanBatch(
        "/scan", "laser", -math.pi / 2, math.radians(0.25), 0.05, range_max, 0.0,
        r[None, :].astype(np.float32), np.zeros(1, np.int64), np.zeros(1, np.int64), np.zeros(1, np.int64),
    )  # fmt: skip


def test_the_corridor_reduction_closes_a_gap_narrower_than_the_robot() -> None:
    grid = SectorGrid.from_degrees(180, 2)  # sectors 44..45 ([-2, 2) deg) look through the gap
    narrow = _wall_scan(gap=0.3)
    by_min = narrow.sector_ranges([grid], BinningPolicy()).ranges[0][0]
    assert by_min[44] == by_min[45] == 10.0  # min: the gap's sectors are free to the horizon
    assert by_min[40] == pytest.approx(2.0 / math.cos(math.radians(8.25)), rel=1e-6)  # [-10, -8) deg
    policy = BinningPolicy(reduction=Reduction.CORRIDOR, corridor_width=0.33)
    binned = narrow.sector_ranges([grid], policy)
    corridor = binned.ranges[0][0]
    assert corridor[44] == corridor[45] == pytest.approx(2.0, abs=0.01)  # a 0.33 m robot hits the wall
    assert (corridor <= 10.0).all() and (corridor[:2] == 10.0).all()  # along the wall: nothing ahead
    assert binned.known[0].all() and binned.readings == 720
    wide = _wall_scan(gap=0.6).sector_ranges([grid], policy).ranges[0][0]
    assert wide[44] == wide[45] == 10.0  # a 0.33 m robot passes a 0.6 m gap
    assert wide[40] == pytest.approx(2.0 / math.cos(math.radians(9)), abs=0.01)  # the wall, at -9 deg
    wider = _wall_scan(gap=0.6).sector_ranges([grid], replace(policy, corridor_width=0.7)).ranges[0][0]
    assert wider[45] == pytest.approx(2.0, abs=0.01)  # ... and a 0.7 m one does not
    capped = narrow.sector_ranges([grid], replace(policy, horizon=1.5)).ranges[0][0]
    assert (capped == 1.5).all()


def test_the_corridor_reduction_is_never_blocked_by_missing_data() -> None:
    """One sonar ahead (30 deg cone, 1 m): the sectors it misses are unknown; min blocks them
    (R = 0), the corridor finds them free to the horizon."""
    cones = ConeBatch(
        "/sonar", ("s0",), np.zeros(1), np.radians([15.0]), np.full(1, 0.2), np.full(1, 5.0),
        np.ones((1, 1)), np.zeros(1, np.int64), np.zeros(1, np.int64), np.zeros(1, np.int64),
        np.ones((1, 1), bool),
    )  # fmt: skip
    grid = SectorGrid.from_degrees(180, 5)
    by_min = cones.sector_ranges([grid], BinningPolicy())
    assert by_min.ranges[0][0, 0] == 0.0 and not by_min.known[0][0, 0]
    binned = cones.sector_ranges([grid], BinningPolicy(reduction=Reduction.CORRIDOR))
    r = binned.ranges[0][0]
    assert r[0] == r[35] == 5.0
    assert 0.98 < r[17] == r[18] < 1.0  # the arc's nearest point in the corridor: cos 7.5 deg
    assert np.array_equal(binned.known[0], by_min.known[0])


def test_corridor_width_is_checked_and_the_plain_reduction_refuses_corridor() -> None:
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ConfigError, match="corridor width"):
            BinningPolicy(corridor_width=bad)
    grid = SectorGrid.from_degrees(180, 5)
    layout = layout_beams(beam_angles(-math.pi / 2, math.pi / 36, 36), grid)
    with pytest.raises(ValueError, match="every beam"):
        sector_ranges(np.ones((1, 36)), layout, BinningPolicy(reduction=Reduction.CORRIDOR), 10.0)


def test_a_too_close_reading_blocks_only_its_corridors_under_the_corridor_reduction() -> None:
    """-inf ("too close") is an echo at range_min along its beam, not at the robot's centre:
    one such reading at +90 deg must not zero every corridor (review of issue 13)."""
    import math

    from pcavoid.core.records import ScanBatch
    from pcavoid.core.sectors import BinningPolicy, Reduction, SectorGrid

    n = 361
    ranges = np.full((1, n), np.inf, dtype=np.float32)
    ranges[0, 270] = -np.inf  # +90 deg
    batch = ScanBatch(
        "/scan",
        "laser",
        -math.pi,
        math.pi / 180,
        0.2,
        10.0,
        0.0,
        ranges,
        np.zeros(1, np.int64),
        np.zeros(1, np.int64),
        np.zeros(1, np.int64),
    )
    grid = SectorGrid.from_degrees(180.0, 5.0)
    r = batch.sector_ranges([grid], BinningPolicy(reduction=Reduction.CORRIDOR, corridor_width=0.33)).ranges[
        0
    ]
    # the echo at (0, 0.2) lies in the 0.33 m corridors heading 34.4-90 deg (0.2 cos(h) <= 0.165):
    # those are blocked at once, every other one stays free (before: all 36 were 0)
    centers = np.degrees(grid.centers)
    blocked = centers > 34.4
    assert (r[0][~blocked] == 10.0).all()
    assert (r[0][blocked] < 0.25).all() and (r[0][blocked] > 0).all()
