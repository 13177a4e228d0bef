"""A route map's walls through its boundary cells' centres (pcavoid.io.maps.centre_segments):
the cells' outline inset by half a cell, so that a mapped obstacle is not a cell fatter than
what was seen; plain maps keep their cells' outer edges."""

from __future__ import annotations

import numpy as np
import pytest

from pcavoid.io.maps import OccupancyMap, TooManySegmentsError, centre_segments, occupancy_segments
from pcavoid.sim.geometry import cast_rays
from pcavoid.sim.obstacles import Obstacles
from pcavoid.studies.routes import route_map


def _cells(rows: list[str]) -> np.ndarray:
    """A map drawn top row first ('#' occupied), stored with row 0 at the bottom."""
    return np.array([[c == "#" for c in r] for r in rows[::-1]], dtype=bool)


def _as_set(seg: np.ndarray) -> set[tuple[float, ...]]:
    return {tuple(s.ravel().tolist()) for s in seg}


def test_shapes_become_their_centre_lines() -> None:
    assert _as_set(centre_segments(_cells(["###"]))) == {(0.5, 0.5, 2.5, 0.5)}  # a thin wall
    assert _as_set(centre_segments(_cells(["##", "##"]))) == {  # a block: the square of its centres
        (0.5, 0.5, 1.5, 0.5),
        (0.5, 1.5, 1.5, 1.5),
        (0.5, 0.5, 0.5, 1.5),
        (1.5, 0.5, 1.5, 1.5),
    }
    assert _as_set(centre_segments(_cells(["#.."]))) == {(0.0, 0.5, 1.0, 0.5), (0.5, 0.0, 0.5, 1.0)}
    # an L: the corner that turns into the wall is lengthened, the free ends shortened
    assert _as_set(centre_segments(_cells(["#..", "#..", "###"]))) == {
        (0.5, 0.5, 2.5, 0.5),
        (0.5, 0.5, 0.5, 2.5),
    }
    # cells touching at corners: one diagonal through their centres, merged along the diagonal
    assert _as_set(centre_segments(_cells(["..#", ".#.", "#.."]))) == {(0.5, 0.5, 2.5, 2.5)}
    assert _as_set(centre_segments(_cells(["#.", ".#"]))) == {(1.5, 0.5, 0.5, 1.5)}
    assert len(centre_segments(np.zeros((3, 4), dtype=bool))) == 0


def test_random_maps_inset_within_the_cells_and_through_every_boundary_centre() -> None:
    """On random maps every segment lies in occupied cells, and the centre of every occupied
    cell with a free 4-neighbour (or at the map's edge) lies on a segment; no segment is a point."""
    rng = np.random.default_rng(7)
    for _ in range(60):
        h, w = rng.integers(1, 14, size=2)
        occ = rng.random((h, w)) < rng.uniform(0.2, 0.8)
        seg = centre_segments(occ)
        assert (np.hypot(*(seg[:, 1] - seg[:, 0]).T) > 0).all()
        pts = seg[:, :1] + np.linspace(0, 1, 9)[None, :, None] * (seg[:, 1:] - seg[:, :1])
        p = pts.reshape(-1, 2)
        inside = np.zeros(p.shape[0], dtype=bool)
        for dx in (-1e-9, 1e-9):
            for dy in (-1e-9, 1e-9):
                i = np.floor(p[:, 0] + dx).astype(int)
                j = np.floor(p[:, 1] + dy).astype(int)
                ok = (i >= 0) & (i < w) & (j >= 0) & (j < h)
                inside[ok] |= occ[j[ok], i[ok]]
        assert inside.all()
        padded = np.pad(occ, 1)
        interior = padded[:-2, 1:-1] & padded[2:, 1:-1] & padded[1:-1, :-2] & padded[1:-1, 2:]
        for j, i in zip(*np.nonzero(occ & ~interior), strict=True):
            c = np.array([i + 0.5, j + 0.5])
            d = seg[:, 1] - seg[:, 0]
            u = np.clip(((c - seg[:, 0]) * d).sum(1) / (d * d).sum(1), 0, 1)
            assert np.hypot(*(seg[:, 0] + u[:, None] * d - c).T).min() < 1e-9


def test_the_limit_counts_before_keeping() -> None:
    occ = _cells(["#.#.#", ".....", "#.#.#"])
    n = len(centre_segments(occ))
    assert len(centre_segments(occ, n)) == n
    with pytest.raises(TooManySegmentsError) as err:
        centre_segments(occ, n - 1)
    assert err.value.count == n


def test_a_beam_reaches_a_route_maps_wall_half_a_cell_later() -> None:
    """A 3 x 3 blob seen from 1 m: the plain map's wall is at its cells' edge, the route map's
    at its boundary cells' centres, half a cell (0.025 m) further; the map's edge likewise."""
    occ = np.zeros((40, 60), dtype=bool)
    occ[19:22, 40:43] = True  # x 2.00-2.15 m at 0.05 m
    unknown = np.zeros_like(occ)
    plain = OccupancyMap(occ, 0.05, (0.0, 0.0, 0.0))
    routes = route_map(OccupancyMap(occ, 0.05, (0.0, 0.0, 0.0), unknown))
    assert routes.centres and not plain.centres
    pose = np.array([[1.0, 1.025, 0.0]])
    edge = cast_rays(Obstacles(segments=plain.segments()), pose, 0.0, 0.01, 1, 10.0)[0]
    centre = cast_rays(Obstacles(segments=routes.segments()), pose, 0.0, 0.01, 1, 10.0)[0]
    assert edge[0, 0] == pytest.approx(1.0)
    assert centre[0, 0] == pytest.approx(1.025)
    np.testing.assert_array_equal(plain.segments(), occupancy_segments(occ) * 0.05)
