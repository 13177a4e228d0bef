"""Simulated worlds: obstacles, a start and a goal (BARN's form), and a small generator."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pcavoid.errors import ConfigError
from pcavoid.sim.geometry import FloatArray
from pcavoid.sim.obstacles import Obstacles

#: World coordinates (and obstacle sizes) are at most this, metres: a 2,000 km world is a typo.
MAX_COORDINATE = 1e6
#: BARN's reference speed for the optimal time OT (m/s).
BARN_SPEED = 2.0
#: The largest world index: runs.parquet stores it as int32.
MAX_WORLD_INDEX = 2**31 - 1
#: The most obstacles (circles, and the wall segments of a map) a world may have unless told
#: (``--max-obstacles``); BARN's worlds have up to 365 cylinders, its maps under 2,000 segments.
MAX_OBSTACLES = 200_000
#: The most worlds a study may have unless told (``--max-worlds``): BARN has 300.
MAX_WORLDS = 10_000


@dataclass(frozen=True)
class World:
    """One world to drive through.

    ``reference_path`` (P, 2) is the challenge's A* path; the reference length for BARN's
    score runs start -> path -> goal (the straight line when there is no path).
    """

    name: str
    index: int
    obstacles: Obstacles
    start: tuple[float, float, float]  # x, y, yaw (radians)
    goal: tuple[float, float]
    goal_tolerance: float = 1.0
    reference_path: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))

    def __post_init__(self) -> None:
        if not (isinstance(self.index, (int, np.integer)) and 0 <= self.index <= MAX_WORLD_INDEX):
            raise ConfigError(f"world {self.name}: the index must be from 0 to {MAX_WORLD_INDEX:,}")
        if not (math.isfinite(self.goal_tolerance) and self.goal_tolerance > 0):
            raise ConfigError(
                f"world {self.name}: the goal tolerance must be positive, got {self.goal_tolerance}"
            )
        if not all(math.isfinite(v) and abs(v) <= MAX_COORDINATE for v in (*self.start, *self.goal)):
            raise ConfigError(
                f"world {self.name}: the start and goal must be finite, within {MAX_COORDINATE:g} m"
            )
        ob = self.obstacles
        extent = max(
            float(np.abs(ob.centers).max(initial=0.0)) + float(ob.radii.max(initial=0.0)),
            float(np.abs(ob.segments).max(initial=0.0)),
        )
        if extent > MAX_COORDINATE:
            raise ConfigError(
                f"world {self.name}: obstacles reach {extent:g} m: at most {MAX_COORDINATE:g} m"
            )

    @property
    def reference_length(self) -> float:
        pts = np.vstack(
            [
                np.array(self.start[:2])[None],
                np.asarray(self.reference_path).reshape(-1, 2),
                np.array(self.goal)[None],
            ]
        )
        return float(np.hypot(*np.diff(pts, axis=0).T).sum())

    @property
    def optimal_time(self) -> float:
        """BARN's OT: the reference length at 2 m/s."""
        return self.reference_length / BARN_SPEED

    def bounds(self, margin: float = 1.0) -> tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax) of the obstacles, start and goal."""
        ob = self.obstacles
        pts = [np.array([self.start[:2], self.goal])]
        if ob.radii.size:
            pts.append(ob.centers - ob.radii[:, None])
            pts.append(ob.centers + ob.radii[:, None])
        if ob.segments.shape[0]:
            pts.append(ob.segments.reshape(-1, 2))
        allp = np.vstack(pts)
        lo, hi = allp.min(axis=0) - margin, allp.max(axis=0) + margin
        return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


def barn_score(success: bool, time_s: float, optimal_time: float) -> float:
    """BARN's score of one run: ``success * OT / clip(T, 2 OT, 8 OT)`` (at most 0.5)."""
    if not success or optimal_time <= 0:
        return 0.0
    return optimal_time / min(max(time_s, 2 * optimal_time), 8 * optimal_time)


def generate_world(index: int, fill: float = 0.12, *, seed: int = 0, lane: float = 0.9) -> World:
    """A BARN-like world: cylinders (r = 0.075 m) on a 0.15 m lattice filling ``fill`` of a
    4.2 m x 4.5 m field, walls on both sides and behind, an empty start corridor, the goal
    10 m ahead of the start. A lane ``lane`` metres wide winds through the field (a random
    sine), kept free, so that every world can be crossed (its centre line is the reference
    path). Deterministic in (index, fill, seed)."""
    if not (0.0 <= fill < 1.0):
        raise ConfigError(f"fill must be in [0, 1), got {fill}")
    rng = np.random.default_rng([seed, index])
    spacing, radius = 0.15, 0.075
    xs = -4.425 + spacing * np.arange(30)  # 4.5 m across
    walls = [
        np.column_stack([np.full(64, xs[0]), 0.075 + spacing * np.arange(64)]),
        np.column_stack([np.full(64, xs[-1]), 0.075 + spacing * np.arange(64)]),
        np.column_stack([xs, np.full(30, 0.075)]),
    ]
    field_y = 5.0 + spacing * np.arange(28)  # 4.2 m deep, from y = 5 m
    gx, gy = np.meshgrid(xs[1:-1], field_y)
    cells = np.column_stack([gx.ravel(), gy.ravel()])
    cells = cells[rng.random(len(cells)) < fill]
    amplitude, phase = rng.uniform(0.3, 1.2), rng.uniform(0, 2 * math.pi)
    ys = np.linspace(3.0, 13.0, 101)
    xs_path = -2.25 + amplitude * np.sin(2 * math.pi * (ys - 3.0) / 10.0 * 1.5 + phase) * (
        (ys > 4.0) & (ys < 10.0)
    )
    path = np.column_stack([xs_path, ys])
    gap = np.hypot(cells[:, None, 0] - path[None, :, 0], cells[:, None, 1] - path[None, :, 1]).min(axis=1)
    cells = cells[gap > lane / 2 + radius]
    centers = np.vstack([*walls, cells])
    return World(
        name=f"generated_{index}",
        index=index,
        obstacles=Obstacles(centers, np.full(len(centers), radius)),
        start=(-2.25, 3.0, math.pi / 2),
        goal=(-2.25, 13.0),
        reference_path=path[1:-1],
    )


def barn_record(world: World) -> dict[str, object]:
    """A circles-only world as an entry of a BARN worlds file (``worlds.json``'s form)."""
    ob = world.obstacles
    if ob.segments.shape[0] or (ob.radii.size and not np.all(ob.radii == ob.radii[0])):
        raise ConfigError(f"world {world.name}: only cylinders of one radius fit BARN's form")
    return {
        "index": world.index,
        "radius": float(ob.radii[0]) if ob.radii.size else 0.075,
        "cylinders": [[round(float(x), 6), round(float(y), 6)] for x, y in ob.centers],
        "start": [float(v) for v in world.start],
        "goal": [float(v) for v in world.goal],
        "goal_tolerance": world.goal_tolerance,
        "astar_path": [[float(x), float(y)] for x, y in np.asarray(world.reference_path).reshape(-1, 2)],
    }


def empty_world(length: float = 10.0) -> World:
    """No obstacles: the start at the origin facing +x, the goal ``length`` metres ahead."""
    return World("empty", 0, Obstacles(), (0.0, 0.0, 0.0), (length, 0.0))
