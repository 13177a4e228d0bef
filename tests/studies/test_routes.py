"""Route choice along a recorded trajectory (pcavoid.studies.routes) and the files it reads
(a trajectory CSV or TUM file, a map whose unknown cells are walls)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pcavoid.core.robot import Footprint
from pcavoid.errors import ConfigError, LogError
from pcavoid.io.maps import OccupancyMap, read_map
from pcavoid.io.tracks import Track, read_track
from pcavoid.sim.obstacles import Obstacles
from pcavoid.studies.routes import (
    GOAL_BLOCKED,
    LOOPS,
    OUTSIDE,
    START_BLOCKED,
    RouteOptions,
    candidate_routes,
    choose_routes,
    load_routes,
    path_length,
    route_map,
)

ROBOT = Footprint()


def _line(length: float = 30.0, step: float = 0.1, y: float = 0.0) -> Track:
    x = np.arange(0.0, length + step / 2, step)
    n = x.size
    return Track(
        "line", np.arange(n, dtype=np.int64) * 100_000_000, np.column_stack([x, np.full(n, y)]), np.zeros(n)
    )


def _distance_to_path(point: tuple[float, ...], xy: np.ndarray) -> float:
    a, b = xy[:-1], xy[1:]
    e = b - a
    u = np.clip(((np.asarray(point[:2]) - a) * e).sum(1) / np.maximum((e**2).sum(1), 1e-300), 0, 1)
    q = a + u[:, None] * e
    return float(np.hypot(*(q - np.asarray(point[:2])).T).min())


def test_starts_are_spaced_along_the_path_and_goals_lie_ahead_on_it() -> None:
    track = _line(30.0)
    routes = candidate_routes(track.xy, track.time_ns, RouteOptions(5.0, 10.0, 5.0))
    assert [r.number for r in routes] == [1, 2, 3, 4, 5, 6]  # starts at 0, 5, ... 25 m: 5 m left at 25
    assert [r.start[0] for r in routes] == pytest.approx([0, 5, 10, 15, 20, 25])
    assert [r.goal[0] for r in routes] == pytest.approx([10, 15, 20, 25, 30, 30])  # the log's end
    assert [r.length for r in routes] == pytest.approx([10, 10, 10, 10, 10, 5])
    assert all(r.start[2] == pytest.approx(0.0) for r in routes)  # heading along the path
    assert routes[2].start_ns == 10 * 10**9 and routes[2].goal_ns == 20 * 10**9  # 0.1 m every 0.1 s
    assert routes[2].name == "route-003"
    assert np.all((routes[2].path[:, 0] > 10) & (routes[2].path[:, 0] < 20))  # the path between


def test_the_heading_follows_the_path_and_standing_still_adds_no_length() -> None:
    # an L: 6 m up +y, a pause (the same pose ten times), then 6 m along +x
    up = np.column_stack([np.zeros(61), np.linspace(0, 6, 61)])
    pause = np.repeat(up[-1:], 10, axis=0)
    right = np.column_stack([np.linspace(0.1, 6, 60), np.full(60, 6.0)])
    xy = np.vstack([up, pause, right])
    assert path_length(xy)[-1] == pytest.approx(12.0)
    routes = candidate_routes(xy, np.arange(len(xy), dtype=np.int64), RouteOptions(5.0, 8.0, 6.0))
    assert len(routes) == 2  # starts at 0 and 6 m; 12 m is not 5 m from the end
    assert routes[0].start[2] == pytest.approx(math.pi / 2)
    assert routes[1].start[2] == pytest.approx(0.0, abs=1e-9)  # at the corner, heading where it went next
    assert routes[0].goal == pytest.approx((2.0, 6.0))
    for r in routes:
        assert _distance_to_path(r.start, xy) < 1e-9 and _distance_to_path(r.goal, xy) < 1e-9


def test_routes_in_walls_or_looping_back_are_dropped_and_counted() -> None:
    wall = Obstacles(segments=np.array([[[10.0, -1.0], [10.0, 1.0]]]))  # across the path at x = 10
    choice = choose_routes(_line(30.0), wall, ROBOT, RouteOptions(5.0, 10.0, 5.0))
    assert [r.number for r in choice.routes] == [2, 4, 5, 6]
    assert choice.dropped[GOAL_BLOCKED] == 1  # route 1 ends at x = 10
    assert choice.dropped[START_BLOCKED] == 1  # route 3 starts there
    assert choice.candidates == 6
    assert "4 route(s) of 6" in choice.describe() and "1 start not free" in choice.describe()
    # a circle of 1 m radius: 5 m of path ahead comes back near the start
    t = np.linspace(0, 4 * math.pi, 400)
    xy = np.column_stack([np.cos(t), np.sin(t)])
    loop = Track("loop", np.arange(400, dtype=np.int64), xy, t + math.pi / 2)
    looped = choose_routes(loop, Obstacles(), Footprint(radius=0.1), RouteOptions(5.0, 6.0, 5.0))
    assert not looped.routes and looped.dropped[LOOPS] == looped.candidates == 2
    field = OccupancyMap(np.zeros((20, 130), dtype=bool), 0.1, (-1.0, -1.0, 0.0))  # x -1..12, y -1..1
    outside = choose_routes(_line(30.0), Obstacles(), ROBOT, RouteOptions(), field)
    assert [r.number for r in outside.routes] == [1] and outside.dropped[OUTSIDE] == 5


def test_at_most_max_routes_spread_along_the_log_and_the_choice_is_deterministic() -> None:
    opts = RouteOptions(5.0, 10.0, 5.0, max_routes=3)
    choice = choose_routes(_line(30.0), Obstacles(), ROBOT, opts)
    assert [r.number for r in choice.routes] == [1, 3, 6]  # first, middle, last
    assert choice.beyond_max == 3
    again = choose_routes(_line(30.0), Obstacles(), ROBOT, opts)
    assert [(r.start, r.goal) for r in again.routes] == [(r.start, r.goal) for r in choice.routes]


def test_a_short_trajectory_has_no_route_and_bad_options_are_refused() -> None:
    assert candidate_routes(_line(3.0).xy, _line(3.0).time_ns, RouteOptions()) == []
    with pytest.raises(ConfigError, match="longer than the longest"):
        RouteOptions(min_length=8.0, max_length=5.0)
    with pytest.raises(ConfigError, match="spacing"):
        RouteOptions(spacing=0.0)


def _corridor_map(tmp: Path) -> Path:
    """A 20 m x 2 m corridor (0.1 m cells) along +x from the origin: free inside, occupied on
    its sides, and its last 5 m unknown (205, never seen)."""
    image = np.full((20, 200), 254, dtype=np.uint8)
    image[[0, -1], :] = 0
    image[:, 150:] = 205
    (tmp / "corridor.pgm").write_bytes(b"P5\n200 20\n255\n" + image[::-1].tobytes())
    (tmp / "corridor.yaml").write_text(
        "image: corridor.pgm\nresolution: 0.1\norigin: [0.0, -1.0, 0.0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    return tmp / "corridor.yaml"


def test_a_route_map_reads_unknown_cells_as_walls(tmp_path: Path) -> None:
    path = _corridor_map(tmp_path)
    plain, walled = read_map(path), read_map(path, unknown_occupied=True)
    assert not plain.is_occupied(18.0, 0.0) and walled.is_occupied(18.0, 0.0)
    assert not walled.is_occupied(10.0, 0.0) and walled.is_occupied(10.0, -0.95)


def test_load_routes_makes_worlds_that_share_the_maps_obstacles(tmp_path: Path) -> None:
    track = tmp_path / "trajectory.csv"
    rows = [f"{i * 100_000_000},{0.5 + 0.1 * i:.1f},0.0,0.0" for i in range(190)]  # x from 0.5 to 19.4
    track.write_text("time_ns,x,y,yaw\n" + "\n".join(rows) + "\n")
    study = load_routes(_corridor_map(tmp_path), track, ROBOT, RouteOptions(2.0, 5.0, 5.0))
    # starts at x = 0.5, 5.5, 10.5, 15.5, goals 5 m ahead (the last at 19.4): x >= 15 is unknown, a wall
    assert [w.name for w in study.worlds] == ["route-001", "route-002"]
    assert study.choice.dropped == {OUTSIDE: 0, START_BLOCKED: 1, GOAL_BLOCKED: 1, LOOPS: 0}
    assert study.worlds[0].obstacles is study.worlds[1].obstacles
    assert [w.index for w in study.worlds] == [1, 2]
    assert study.worlds[0].reference_length == pytest.approx(5.0)
    with pytest.raises(ConfigError, match="no route"):
        load_routes(_corridor_map(tmp_path), track, ROBOT, RouteOptions(50.0, 60.0))


def test_trajectory_files_are_read_and_bad_ones_refused_in_one_line(tmp_path: Path) -> None:
    csv = tmp_path / "t.csv"
    csv.write_text("x,y,yaw,time_ns,extra\n1,2,0.5,30,9\n0,0,0,10,9\n")
    got = read_track(csv)
    assert got.time_ns.tolist() == [10, 30] and got.xy.tolist() == [[0, 0], [1, 2]]  # time order
    tum = tmp_path / "t.tum"
    tum.write_text("# evo\n1.5 1 2 0 0 0 0.7071067811865476 0.7071067811865476\n")
    got = read_track(tum)
    assert got.time_ns.tolist() == [1_500_000_000] and got.yaw[0] == pytest.approx(math.pi / 2)
    for text, words in [
        ("time_ns,x,y\n1,2,3\n", ["t.csv", "yaw"]),
        ("time_ns,x,y,yaw\n1,2,3,oops\n", ["t.csv", "line 2"]),
        ("time_ns,x,y,yaw\n1,2,nan,0\n", ["t.csv", "line 2", "finite"]),
        ("time_ns,x,y,yaw\n", ["t.csv", "no poses"]),
    ]:
        csv.write_text(text)
        with pytest.raises(LogError) as err:
            read_track(csv)
        assert all(w in str(err.value) for w in words), str(err.value)
        assert "\n" not in str(err.value)
    with pytest.raises(LogError, match=r"(?i)missing\.csv: no such file"):
        read_track(tmp_path / "missing.csv")


def test_beam_gaps_are_free_but_unseen_space_stays_walled() -> None:
    occupied = np.zeros((40, 40), dtype=bool)
    unknown = np.zeros((40, 40), dtype=bool)
    unknown[:, 30:] = True  # never seen: the right quarter
    unknown[10, 5:20] = True  # a thin line of beam gaps, one cell wide
    unknown[20:23, 8:11] = True  # a 3 x 3 hole between beams
    occupied[:, 25] = True  # a wall, with unknown space behind it from 26 on
    unknown[:, 26:30] = True
    grid = OccupancyMap(occupied | unknown, 0.05, (0.0, 0.0, 0.0), unknown)
    walls = route_map(grid).occupied
    assert not walls[10, 5:20].any() and not walls[20:23, 8:11].any()
    assert walls[:, 25:].all()  # the wall and everything behind it
    assert walls[0, :].sum() == 15 and not walls[:, :25].any()  # nothing else
    assert route_map(OccupancyMap(occupied, 0.05, (0.0, 0.0, 0.0))).occupied is occupied  # a plain map
