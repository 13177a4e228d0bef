"""The occupancy grid: fidelity on a known room, unknown behind walls, the exact traversal,
the map_server image and its limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pcavoid.errors import ConfigError
from pcavoid.mapping import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    Beams,
    OccupancyGrid,
    beams_from_points,
    beams_from_ranges,
    build_grid,
    empty_grid,
    integrate,
    map_fidelity,
    map_metadata,
    occupancy_image,
)
from tests.mapping.rooms import loop_path, scan, to_world

RES = 0.05


@pytest.fixture(scope="module")
def room_map() -> tuple[OccupancyGrid, np.ndarray, np.ndarray]:
    poses = loop_path(120)
    ranges, angles = scan(poses)
    beams = beams_from_ranges(ranges, angles, 12.0)
    hits = to_world(np.asarray(beams.ends), poses)[beams.hit]
    return build_grid(beams, poses, RES), poses, hits


def _cell(grid: OccupancyGrid, x: float, y: float) -> int:
    """The image value at the point (x, y) of the map frame."""
    image = occupancy_image(grid)
    ox, oy = grid.origin
    col, row = math.floor((x - ox) / RES), math.floor((y - oy) / RES)
    return int(image[image.shape[0] - 1 - row, col])


def test_a_known_room_with_true_poses_is_mapped_faithfully(
    room_map: tuple[OccupancyGrid, np.ndarray, np.ndarray],
) -> None:
    grid, _, hits = room_map
    fid = map_fidelity(grid, hits)
    assert fid.precision >= 0.95
    assert fid.recall >= 0.95
    assert fid.chamfer < RES
    assert fid.hit_twice > 1000  # walls of 36 m and the block: a real count, not a vacuous pass


def test_cells_behind_walls_stay_unknown_and_the_room_is_free(
    room_map: tuple[OccupancyGrid, np.ndarray, np.ndarray],
) -> None:
    grid = room_map[0]
    assert _cell(grid, -0.5, 4.0) == UNKNOWN  # outside the room: behind the wall
    assert _cell(grid, 10.5, 4.0) == UNKNOWN
    assert _cell(grid, 5.0, 4.0) == UNKNOWN  # inside the solid block
    assert _cell(grid, 1.0, 1.0) == FREE
    assert _cell(grid, 7.0, 6.5) == FREE
    assert _cell(grid, 0.01, 4.0) == OCCUPIED  # the west wall at x = 0
    assert _cell(grid, 4.01, 4.0) == OCCUPIED  # the block's west face


def test_the_image_is_top_down_and_the_origin_is_the_lower_left_corner() -> None:
    # one beam from (0.02, 0.02) straight up (+y) to a return at y = 1.02
    beams = beams_from_points([np.array([[1.0, 0.0]])])
    grid = build_grid(beams, [[0.02, 0.02, math.pi / 2]], 0.1)
    image = occupancy_image(grid)
    ox, oy = grid.origin
    assert (ox / 0.1) == pytest.approx(round(ox / 0.1)) and (oy / 0.1) == pytest.approx(round(oy / 0.1))
    occ = np.argwhere(image == OCCUPIED)
    assert len(occ) == 1
    row, col = occ[0]
    # the hit cell's lower-left corner, from the bottom-up row index
    assert ox + col * 0.1 == pytest.approx(0.0)
    assert oy + (image.shape[0] - 1 - row) * 0.1 == pytest.approx(1.0)
    meta = map_metadata(grid).as_dict("map.pgm")
    assert meta["origin"] == [ox, oy, 0.0]
    assert meta["occupied_thresh"] == 0.65 and meta["free_thresh"] == 0.196 and meta["negate"] == 0


def test_the_traversal_marks_exactly_the_cells_a_beam_crosses() -> None:
    rng = np.random.default_rng(7)
    for _ in range(40):
        start = rng.uniform(-1, 1, 2)
        yaw, length = rng.uniform(-math.pi, math.pi), rng.uniform(0.05, 3.0)
        # a beam with no return: every cell it crosses is observed free, none occupied
        beams = beams_from_ranges([[math.inf]], [0.0], range_max=length)
        grid = build_grid(beams, [[start[0], start[1], yaw]], 0.1)
        rows, cols = np.nonzero(grid.observed)
        seen = {(c + grid.offset[0], r + grid.offset[1]) for r, c in zip(rows, cols, strict=True)}
        t = np.linspace(0.0, 1.0, 200_001)
        pts = start + t[:, None] * length * np.array([math.cos(yaw), math.sin(yaw)])
        dense = {tuple(c) for c in np.unique(np.floor(pts / 0.1).astype(int), axis=0)}
        assert dense <= seen
        assert len(seen - dense) <= 1  # at most a corner the dense samples stepped over


def test_returns_win_over_misses_within_a_scan_and_nan_says_nothing() -> None:
    # beam 0 hits (1.02, 0.02); beam 1 grazes through that cell to a return further on
    ends = np.array([[[1.02, 0.02], [2.0, 0.03]], [[math.nan, math.nan], [math.nan, math.nan]]])
    grid = build_grid(Beams(ends, np.array([[True, True], [True, True]])), [[0, 0, 0], [0, 0, 0]], 0.1)
    col, row = 10 - grid.offset[0], 0 - grid.offset[1]
    assert grid.log_odds[row, col] == pytest.approx(grid.model.l_hit)
    beams = beams_from_ranges([[math.nan, -math.inf, 0.01, 5.0]], [0.0, 0.5, 1.0, 1.5], 4.0, range_min=0.05)
    assert not beams.hit.any()
    assert np.isnan(beams.ends[0, :3]).all()
    assert np.hypot(*beams.ends[0, 3]) == pytest.approx(4.0)  # at range_max: free up to it


def test_batches_grow_the_grid_on_one_lattice() -> None:
    poses = loop_path(40)
    ranges, angles = scan(poses)
    beams = beams_from_ranges(ranges, angles, 12.0)
    whole = build_grid(beams, poses, RES)
    first = Beams(beams.ends[:3], beams.hit[:3])
    rest = Beams(beams.ends[3:], beams.hit[3:])
    parts = integrate(build_grid(first, poses[:3], RES), rest, poses[3:])

    # the same cells occupied, on one lattice (the clamp is applied per batch, so a few may differ)
    def occupied(grid: OccupancyGrid) -> set[tuple[int, int]]:
        rows, cols = np.nonzero(occupancy_image(grid)[::-1] == OCCUPIED)
        return {(c + grid.offset[0], r + grid.offset[1]) for r, c in zip(rows, cols, strict=True)}

    a, b = occupied(parts), occupied(whole)
    assert len(a ^ b) <= 0.01 * len(b)
    assert len(b) > 500


def test_the_map_size_is_bounded_with_a_clear_error() -> None:
    beams = beams_from_points([np.array([[100.0, 100.0]])])
    with pytest.raises(ConfigError, match="max_cells"):
        integrate(empty_grid(0.05, max_cells=10_000), beams, [[0.0, 0.0, 0.0]])
    with pytest.raises(ConfigError, match="resolution"):
        empty_grid(0.0)
    with pytest.raises(ConfigError, match="poses"):
        build_grid(beams, np.zeros((2, 3)), 0.05)
