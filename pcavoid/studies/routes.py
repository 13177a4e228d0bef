"""The routes a robot drove, as closed-loop tasks: start and goal pairs taken along a recorded
trajectory, each a world in the map that the trajectory lies in (issue 25).

``pcavoid simulate MAP.yaml --routes TRACK`` asks "on the routes my robot drives, in my building,
which configuration collides least?". Each route starts on the recorded path, heading along it,
and its goal lies ``min_length`` to ``max_length`` metres of path ahead (:class:`RouteOptions`):

1. **Starts** every ``spacing`` metres of path from the trajectory's first pose, as long as
   ``min_length`` of path is left; the goal at ``max_length`` ahead, or at the trajectory's end
   when less is left. Path length is the sum of the steps between poses (a robot standing still
   adds nothing). Heading: along the path over its next :data:`HEADING_AHEAD` metres.
2. **Dropped**, and counted by reason (:attr:`RouteChoice.dropped`): a start or goal outside the
   map, a start or goal where the robot's footprint (heading along the path) touches a wall (the
   simulator's exact test, :func:`pcavoid.sim.geometry.touches`), and a route whose goal lies
   within twice the goal tolerance of its start (the path loops back: no task).
3. **At most** ``max_routes`` of those left, spread evenly over them (the first and the last
   kept), so that a long log is covered end to end rather than its first minutes.

The choice is deterministic (no randomness), and a route's number (``route-007``) is its start's
place along the trajectory, so the same log names the same routes whatever is dropped. Every
route is a :class:`~pcavoid.sim.world.World` that shares the map's one
:class:`~pcavoid.sim.obstacles.Obstacles` (its grid index is built once per process, not per
route); its reference path (BARN's score) is the recorded path between start and goal.

Walls: the map's unknown cells are walls (:func:`pcavoid.io.maps.read_map`'s ``unknown_occupied``),
but for the gaps between beams: an unknown cell that a closing of the free cells by
:data:`GAP_CELLS` covers is free (:func:`route_map`). Far from the robot, beams are further
apart than cells, and the speckle of unseen cells between them made 99,100 wall segments of a
simulated BARN log's map (9,414 closed), each in the laser's range: 28 robot-steps a second
instead of 295 (docs/decisions.md, "Unknown cells in a route study"). The walls run through the
boundary cells' centres (:data:`CENTRES`, :func:`pcavoid.io.maps.centre_segments`), not their
outer edges, which stood up to a cell in front of what was seen: greedy's success in built BARN
maps was 15.2 points under the true world's, 6.5 with centres (docs/metrics.md).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Final

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.robot import Footprint
from pcavoid.errors import ConfigError, TopicError
from pcavoid.io.maps import DEFAULT_GOAL_TOLERANCE, OccupancyMap, map_obstacles, read_map
from pcavoid.io.tracks import Track, read_track
from pcavoid.sim.geometry import touches
from pcavoid.sim.obstacles import Obstacles
from pcavoid.sim.world import MAX_OBSTACLES, MAX_WORLD_INDEX, World

if TYPE_CHECKING:
    from pcavoid.jobs.map import MapSettings

FloatArray = NDArray[np.float64]

#: A start's heading is the path's direction over this much path ahead of it (metres).
HEADING_AHEAD: Final = 0.3
#: Unknown cells in gaps of up to twice this many cells between free cells are free (beam gaps).
GAP_CELLS: Final = 2
#: A route map's walls run through its boundary cells' centres (docs/decisions.md).
CENTRES: Final = True
#: A route's reference path keeps at most this many recorded points (evenly spaced).
MAX_PATH_POINTS: Final = 200
#: The reasons a route is dropped, in the order they are tested and reported.
OUTSIDE: Final = "outside the map"
START_BLOCKED: Final = "start not free"
GOAL_BLOCKED: Final = "goal not free"
LOOPS: Final = "goal within twice the goal tolerance of the start"
REASONS: Final = (OUTSIDE, START_BLOCKED, GOAL_BLOCKED, LOOPS)


@dataclass(frozen=True)
class RouteOptions:
    """How routes are taken along a trajectory: a goal ``min_length`` to ``max_length`` metres
    of path ahead of each start, starts ``spacing`` metres of path apart, at most ``max_routes``
    routes, each arrived at within ``goal_tolerance`` metres."""

    min_length: float = 5.0
    max_length: float = 10.0
    spacing: float = 5.0
    max_routes: int = 50
    goal_tolerance: float = DEFAULT_GOAL_TOLERANCE

    def __post_init__(self) -> None:
        for name in ("min_length", "max_length", "spacing", "goal_tolerance"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 < value <= 1e6):
                raise ConfigError(f"routes: {name} must be a positive number of metres, got {value}")
        if self.min_length > self.max_length:
            raise ConfigError(
                f"routes: the shortest route ({self.min_length:g} m) is longer than the longest"
                f" ({self.max_length:g} m)"
            )
        if not 1 <= self.max_routes <= MAX_WORLD_INDEX:
            raise ConfigError(f"routes: at most 1 to {MAX_WORLD_INDEX:,} routes, got {self.max_routes}")


@dataclass(frozen=True)
class Route:
    """One route: ``number`` (its start's place along the trajectory, from 1), the start pose
    (x, y, yaw) and the goal (x, y) in the map's frame, when the robot was at each (log time,
    ns), the recorded path between them (P, 2) and its length (metres)."""

    number: int
    start: tuple[float, float, float]
    goal: tuple[float, float]
    start_ns: int
    goal_ns: int
    path: FloatArray
    length: float

    @property
    def name(self) -> str:
        return f"route-{self.number:03d}"


@dataclass(frozen=True)
class RouteChoice:
    """The routes kept, how many candidates there were, and how many were dropped for each
    reason of :data:`REASONS` (and how many beyond ``max_routes``)."""

    routes: list[Route]
    candidates: int
    dropped: dict[str, int] = field(default_factory=dict)
    beyond_max: int = 0

    def describe(self) -> str:
        """One line: how many routes, of how many candidates, and why the others went."""
        why = [f"{n} {reason}" for reason, n in self.dropped.items() if n]
        if self.beyond_max:
            why.append(f"{self.beyond_max} beyond --routes-max")
        tail = f" (dropped: {', '.join(why)})" if why else ""
        return f"{len(self.routes)} route(s) of {self.candidates} along the trajectory{tail}"


@dataclass(frozen=True)
class RouteStudy:
    """The worlds of a route study (one per route, sharing the map's obstacles), the choice
    they come from, the map read and the trajectory."""

    worlds: list[World]
    choice: RouteChoice
    grid: OccupancyMap
    track: Track


def path_length(xy: FloatArray) -> FloatArray:
    """The path length (N,) at each pose of ``xy`` (N, 2), from 0 at the first."""
    steps = np.hypot(*np.diff(np.asarray(xy, dtype=np.float64).reshape(-1, 2), axis=0).T)
    out: FloatArray = np.concatenate([[0.0], np.cumsum(steps)])
    return out


def candidate_routes(xy: FloatArray, time_ns: NDArray[np.int64], options: RouteOptions) -> list[Route]:
    """Every route of the spacing along the trajectory ``xy`` (N, 2) recorded at ``time_ns``
    (N,), before any is dropped (see the module's docstring)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    s = path_length(xy)
    moved = np.concatenate([[True], np.diff(s) > 0])  # np.interp needs increasing lengths
    t_all = np.asarray(time_ns, dtype=np.int64)
    t_first = int(t_all[0])
    s, xy, t = s[moved], xy[moved], (t_all[moved] - t_first).astype(np.float64)  # exact near t_first
    total = float(s[-1])
    if total < options.min_length:
        return []
    starts = np.arange(0.0, total - options.min_length + 1e-9, options.spacing)
    ends = np.minimum(starts + options.max_length, total)

    def at(where: FloatArray) -> FloatArray:
        out: FloatArray = np.column_stack([np.interp(where, s, xy[:, 0]), np.interp(where, s, xy[:, 1])])
        return out

    a, b = at(starts), at(ends)
    ahead = at(np.minimum(starts + HEADING_AHEAD, total)) - a
    yaw = np.arctan2(ahead[:, 1], ahead[:, 0])
    t0, t1 = np.interp(starts, s, t), np.interp(ends, s, t)
    first = np.searchsorted(s, starts, side="right")
    last = np.searchsorted(s, ends, side="left")
    routes = []
    for k in range(starts.size):
        inner = xy[first[k] : last[k]]
        if inner.shape[0] > MAX_PATH_POINTS:
            inner = inner[np.linspace(0, inner.shape[0] - 1, MAX_PATH_POINTS).round().astype(np.intp)]
        routes.append(
            Route(
                number=k + 1,
                start=(float(a[k, 0]), float(a[k, 1]), float(yaw[k])),
                goal=(float(b[k, 0]), float(b[k, 1])),
                start_ns=t_first + round(float(t0[k])),
                goal_ns=t_first + round(float(t1[k])),
                path=np.ascontiguousarray(inner),
                length=float(ends[k] - starts[k]),
            )
        )
    return routes


def _goal_headings(routes: list[Route]) -> FloatArray:
    """The path's direction arriving at each goal (from the last recorded point before it)."""
    out = np.empty(len(routes))
    for k, r in enumerate(routes):
        before = r.path[-1] if r.path.shape[0] else np.array(r.start[:2])
        out[k] = math.atan2(r.goal[1] - before[1], r.goal[0] - before[0])
    return out


def choose_routes(
    track: Track,
    obstacles: Obstacles,
    footprint: Footprint,
    options: RouteOptions,
    grid: OccupancyMap | None = None,
) -> RouteChoice:
    """The routes along ``track`` that the robot (``footprint``) can start and end on among
    ``obstacles`` (the walls of ``grid``, when given: then a start or goal must lie in its cells,
    and in a free one); see the module's docstring for the rules."""
    routes = candidate_routes(track.xy, track.time_ns, options)
    if not routes:
        return RouteChoice([], 0, dict.fromkeys(REASONS, 0))
    starts = np.array([r.start for r in routes])
    goals = np.column_stack([np.array([r.goal for r in routes]), _goal_headings(routes)])
    outside = np.zeros(len(routes), dtype=bool)
    walled = [np.zeros(len(routes), dtype=bool), np.zeros(len(routes), dtype=bool)]
    if grid is not None:
        for k, p in enumerate((starts, goals)):
            out, wall = _cells(grid, p[:, :2])
            outside |= out
            walled[k] = wall
    tests = [  # a footprint in free cells touches no wall; one inside a wall touches none either
        outside,
        walled[0] | touches(obstacles, starts, footprint),
        walled[1] | touches(obstacles, goals, footprint),
        np.hypot(*(goals[:, :2] - starts[:, :2]).T) < 2 * options.goal_tolerance,
    ]
    first = np.select(tests, np.arange(len(REASONS)), default=-1)  # the first test failed
    reason = [REASONS[i] if i >= 0 else None for i in first.tolist()]
    count = Counter(r for r in reason if r is not None)
    kept = [r for r, why in zip(routes, reason, strict=True) if why is None]
    beyond = max(0, len(kept) - options.max_routes)
    if beyond:
        pick = np.linspace(0, len(kept) - 1, options.max_routes).round().astype(np.intp)
        kept = [kept[int(i)] for i in pick]
    return RouteChoice(kept, len(routes), {why: count.get(why, 0) for why in REASONS}, beyond)


def _grow(mask: NDArray[np.bool_], cells: int) -> NDArray[np.bool_]:
    """``mask`` dilated by ``cells`` steps of its 4 neighbours (a diamond), the outside empty."""
    out: NDArray[np.bool_] = mask.copy()
    for _ in range(cells):
        step = out.copy()
        step[1:] |= out[:-1]
        step[:-1] |= out[1:]
        step[:, 1:] |= out[:, :-1]
        step[:, :-1] |= out[:, 1:]
        out = step
    return out


def route_map(grid: OccupancyMap, gap_cells: int = GAP_CELLS, *, centres: bool = CENTRES) -> OccupancyMap:
    """The walls of a route study: occupied and unknown cells (``grid`` read with
    ``unknown_occupied``), but for the unknown cells that a morphological closing of the free
    cells by ``gap_cells`` covers (gaps between beams). Occupied cells stay walls, and the
    closing does not reach past an occupied wall into unknown space beyond it. With
    ``centres``, the walls run through the boundary cells' centres
    (:func:`pcavoid.io.maps.centre_segments`) rather than along their outer edges."""
    if grid.unknown is None:
        return grid
    if gap_cells <= 0:
        return OccupancyMap(grid.occupied, grid.resolution, grid.origin, centres=centres)
    free = np.pad(~grid.occupied, gap_cells)  # the outside is not free: the map's edge stays closed
    inner = (slice(gap_cells, -gap_cells), slice(gap_cells, -gap_cells))
    closed = ~_grow(~_grow(free, gap_cells), gap_cells)[inner]
    walls = grid.occupied & ~(grid.unknown & closed)
    walls.setflags(write=False)
    return OccupancyMap(walls, grid.resolution, grid.origin, centres=centres)


def _cells(grid: OccupancyMap, points: FloatArray) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Whether each point lies outside the map's cells, and whether in an occupied one."""
    g = np.floor(grid.to_grid(points)).astype(np.int64)
    h, w = grid.occupied.shape
    outside = (g[:, 0] < 0) | (g[:, 0] >= w) | (g[:, 1] < 0) | (g[:, 1] >= h)
    i, j = np.clip(g[:, 0], 0, w - 1), np.clip(g[:, 1], 0, h - 1)
    wall: NDArray[np.bool_] = ~outside & grid.occupied[j, i]
    return outside, wall


def route_worlds(routes: list[Route], obstacles: Obstacles, goal_tolerance: float) -> list[World]:
    """One world per route, all sharing ``obstacles`` (one object: one grid index)."""
    return [
        World(
            name=r.name,
            index=r.number,
            obstacles=obstacles,
            start=r.start,
            goal=r.goal,
            goal_tolerance=goal_tolerance,
            reference_path=r.path,
        )
        for r in routes
    ]


def load_routes(
    map_path: str | Path,
    track_path: str | Path,
    footprint: Footprint,
    options: RouteOptions | None = None,
    *,
    max_obstacles: int = MAX_OBSTACLES,
) -> RouteStudy:
    """The route study of a map_server map (unknown cells as walls: :func:`route_map`) and a
    trajectory in its frame (:func:`pcavoid.io.tracks.read_track`: ``trajectory.csv``, a TUM
    file or a log).

    Raises:
        LogError: the map or the trajectory cannot be read, or the map makes too many walls.
        ConfigError: no route is left (the message says how many were dropped and why).
    """
    mp, tp = Path(map_path), Path(track_path)
    grid = route_map(read_map(mp, unknown_occupied=True))
    where = (mp, f"{tp}: no route in {mp}", max_obstacles)
    return _study(grid, read_track(tp), footprint, options or RouteOptions(), where)


def log_routes(
    log: str | Path,
    footprint: Footprint,
    options: RouteOptions | None = None,
    *,
    max_obstacles: int = MAX_OBSTACLES,
    settings: MapSettings | None = None,
) -> RouteStudy:
    """The route study of a log's own routes: its map built first (:func:`pcavoid.jobs.map.build_map`
    with ``settings``: poses from the log, or by registration), its unknown cells walls
    (:func:`route_map`), and the routes taken along the trajectory the map was built with.

    Raises:
        LogError: the log cannot be mapped (:func:`~pcavoid.jobs.map.build_map`), or its map
            makes too many walls; TopicError: several scan topics (``pcavoid map --topic``).
        ConfigError: no route is left.
    """
    from pcavoid.jobs.map import build_map
    from pcavoid.mapping.grid import FREE, OCCUPIED, map_metadata, occupancy_image

    path = Path(log)
    try:
        built = build_map(path, settings=settings)
    except TopicError as err:
        raise TopicError(
            f"{err}; simulate maps with the defaults: `pcavoid map {path} --topic ... -o DIR`, then"
            " `pcavoid simulate DIR/map.yaml --routes DIR/trajectory.csv`"
        ) from None
    image = occupancy_image(built.grid)[::-1]  # row 0 at the bottom
    meta = map_metadata(built.grid)
    unknown = (image != FREE) & (image != OCCUPIED)
    grid = route_map(OccupancyMap(image != FREE, meta.resolution, meta.origin, unknown))
    del image, unknown
    poses = built.poses
    track = Track(f"{path} ({built.pose_source})", built.time_ns, poses[:, :2].copy(), poses[:, 2].copy())
    where = (path, f"{path}: no route in its map", max_obstacles)
    return _study(grid, track, footprint, options or RouteOptions(), where)


def _study(
    grid: OccupancyMap,
    track: Track,
    footprint: Footprint,
    options: RouteOptions,
    where: tuple[Path, str, int],
) -> RouteStudy:
    """The routes along ``track`` in ``grid`` as worlds; ``where``: the map's file (or log), what
    to say when there is no route, and ``max_obstacles``."""
    source, no_route, max_obstacles = where
    obstacles = map_obstacles(grid, source, max_obstacles)
    choice = choose_routes(track, obstacles, footprint, options, grid)
    if not choice.routes:
        length = float(path_length(track.xy)[-1])
        raise ConfigError(
            f"{no_route}: {choice.describe()}; the trajectory is {length:.1f} m long"
            f" (--route-min {options.min_length:g} m)"
        )
    return RouteStudy(route_worlds(choice.routes, obstacles, options.goal_tolerance), choice, grid, track)
