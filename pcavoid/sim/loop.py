"""The closed loop: many runs of one world stepped in lockstep (ALGORITHM.md section 7).

Every run of a world (configurations x seeds) senses, decides and moves in the same step, so
that one numpy call casts the rays of all of them, one call bins their scans, and one call per
configuration decides. A run that ends (success, collision, timeout) leaves the active set.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.decision import decide
from pcavoid.core.engine import Config, Settings
from pcavoid.core.goal import goal_clearance, goal_tie_key
from pcavoid.core.records import Batch, ConeBatch, ScanBatch
from pcavoid.core.robot import Controller, Robot, arc, limit, substeps
from pcavoid.core.sectors import SectorGrid
from pcavoid.core.smoothing import KernelBank, kernel_bank
from pcavoid.errors import ConfigError
from pcavoid.sim.geometry import BoolArray, FloatArray, first_contact, touches
from pcavoid.sim.sensors import Laser, Noise, Sensor, SonarRing, reading_keys, run_key
from pcavoid.sim.world import World, barn_score

#: Collision checks per control period at most (the robot's reach over a period / resolution).
MAX_CHECKS = 1000
#: The longest run, simulated seconds and control periods (``--time-limit``; BARN's is 100 s):
#: a robot that never arrives is a timeout then, whatever it does (docs/bad-inputs.md).
MAX_TIME_LIMIT = 1000.0
MAX_STEPS = 10_000


class Outcome(str, Enum):
    SUCCESS = "success"
    COLLISION = "collision"
    TIMEOUT = "timeout"


@dataclass(frozen=True)
class SimSettings:
    """Everything of a closed-loop run but the world and the configuration.

    ``resolution``: the most any point of the footprint moves between two collision checks
    along a period's motion (metres). ``trace_every``: keep every k-th pose of the trajectory.
    """

    sensor: Sensor = field(default_factory=Laser)
    noise: Noise = field(default_factory=Noise)
    robot: Robot = field(default_factory=Robot)
    controller: Controller = field(default_factory=Controller)
    time_limit: float = 100.0
    resolution: float = 0.02
    trace_every: int = 5

    def __post_init__(self) -> None:
        if not (0 < self.time_limit <= MAX_TIME_LIMIT):
            raise ConfigError(
                f"the time limit must be a positive number of seconds, at most {MAX_TIME_LIMIT:g}"
                f" (simulated), got {self.time_limit:g}"
            )
        if self.time_limit / self.controller.period > MAX_STEPS + 1e-6:
            raise ConfigError(
                f"a time limit of {self.time_limit:g} s is more than {MAX_STEPS:,} control periods of"
                f" {self.controller.period:g} s"
            )
        if not (self.resolution > 0):
            raise ConfigError(f"the collision-check resolution must be positive, got {self.resolution}")
        if self.trace_every < 1:
            raise ConfigError(f"trace_every must be at least 1, got {self.trace_every}")
        checks = substeps(self.robot, self.controller.period, self.resolution)
        if checks > MAX_CHECKS:
            raise ConfigError(
                f"the footprint would move up to {checks * self.resolution:g} m per control period: more"
                f" than {MAX_CHECKS} collision checks of {self.resolution:g} m (a smaller robot or speed)"
            )


@dataclass
class RunResult:
    """One run: a world, a configuration (index into the run's list), a seed, and how it went."""

    world: str
    world_index: int
    config: int
    seed: int
    outcome: Outcome
    time_s: float
    path_m: float
    score: float
    steps: int
    blocked_steps: int
    contact: tuple[float, float] | None  # where the collision happened
    trace: NDArray[np.float32]  # (T, 3): x, y, yaw every trace_every steps, and the last pose


@dataclass(frozen=True)
class StepRecord:
    """What a recorder sees of one step: the active runs (indices into the world's runs),
    their poses before the step, the readings and the decisions."""

    step: int
    time_s: float
    runs: NDArray[np.intp]
    poses: FloatArray
    goal_bearing: FloatArray
    readings: NDArray[np.float32]
    sector: NDArray[np.intp]
    heading: FloatArray
    blocked: BoolArray
    v: FloatArray
    w: FloatArray


Recorder = Callable[[StepRecord], None]


@dataclass(frozen=True)
class _Avoider:
    """One configuration, ready to decide: its grid and its kernel."""

    config: Config
    grid: SectorGrid
    group: int  # index into the run's width grids
    bank: KernelBank


def _avoiders(configs: Sequence[Config], settings: Settings) -> tuple[list[_Avoider], list[SectorGrid]]:
    grids: list[SectorGrid] = []
    widths: list[float] = []
    out = []
    for cfg in configs:
        if cfg.sector_width_deg not in widths:
            widths.append(cfg.sector_width_deg)
            grids.append(settings.grid(cfg.sector_width_deg))
        gi = widths.index(cfg.sector_width_deg)
        grid = grids[gi]
        bank = kernel_bank([cfg.kernel], grid.n, settings.edge, full_circle=grid.is_full_circle)
        out.append(_Avoider(cfg, grid, gi, bank))
    return out, grids


def sensor_batch(sensor: Sensor, readings: NDArray[np.float32], frame: NDArray[np.int64]) -> Batch:
    """The readings (R, N) of R runs as one batch of R frames (the replay's own binning)."""
    zeros = np.zeros(len(frame), dtype=np.int64)
    if isinstance(sensor, SonarRing):
        s = sensor.count
        return ConeBatch(
            topic="/sonar",
            sensors=tuple(f"sonar_{i}" for i in range(s)),
            center=sensor.axes,
            half_width=np.full(s, sensor.half_width),
            range_min=np.full(s, sensor.range_min),
            range_max=np.full(s, sensor.range_max),
            values=readings.astype(np.float64),
            time_ns=zeros,
            stamp_ns=zeros,
            frame=frame,
            reported=np.ones(readings.shape, dtype=bool),
        )
    return ScanBatch(
        topic="/scan",
        frame_id="base_link",
        angle_min=sensor.angle_min,
        angle_increment=sensor.increment,
        range_min=sensor.range_min,
        range_max=sensor.range_max,
        yaw=0.0,
        ranges=readings,
        time_ns=zeros,
        stamp_ns=zeros,
        frame=frame,
    )


def check_start(world: World, sim: SimSettings) -> None:
    """Refuse a world whose start is not a start: the footprint on an obstacle, or the goal
    already reached."""
    start = np.array([world.start], dtype=np.float64)
    if touches(world.obstacles, start, sim.robot.footprint)[0]:
        raise ConfigError(f"world {world.name}: the robot's footprint at the start touches an obstacle")
    gx, gy = world.goal
    if math.hypot(gx - world.start[0], gy - world.start[1]) <= world.goal_tolerance:
        raise ConfigError(f"world {world.name}: the start is already within the goal tolerance")


def goal_bearings(poses: FloatArray, goal: tuple[float, float]) -> FloatArray:
    """The goal's bearing in each robot's frame, radians in [-pi, pi)."""
    g = np.arctan2(goal[1] - poses[:, 1], goal[0] - poses[:, 0]) - poses[:, 2]
    out: FloatArray = np.mod(g + math.pi, 2 * math.pi) - math.pi
    return out


def simulate_world(
    world: World,
    configs: Sequence[Config],
    seeds: Sequence[int],
    settings: Settings,
    sim: SimSettings,
    *,
    recorder: Recorder | None = None,
) -> list[RunResult]:
    """Every (configuration, seed) run of ``world``, stepped together; results in that order."""
    if not configs or not seeds:
        raise ConfigError("a simulation needs at least one configuration and one seed")
    avoiders, grids = _avoiders(configs, settings)
    # a chosen sector nearer than d_stop, where the controller stops, is blocked: the robot turns
    # in place towards more clearance instead of freezing (docs/decisions.md, "The closed loop")
    safety = max(settings.safety_distance, sim.controller.d_stop)
    check_start(world, sim)
    alignment = settings.eq1_alignment(goal=True)  # about the goal: forward unless told abs
    n_runs = len(configs) * len(seeds)
    cfg_of = np.repeat(np.arange(len(configs)), len(seeds))
    seed_of = np.tile(np.asarray(seeds, dtype=np.int64), len(configs))
    keys = np.array([run_key(int(s), world.index) for s in seed_of], dtype=np.uint64)
    poses = np.tile(np.array(world.start, dtype=np.float64), (n_runs, 1))
    v = np.zeros(n_runs)
    w = np.zeros(n_runs)
    done = np.zeros(n_runs, dtype=bool)
    outcome = np.full(n_runs, "", dtype=object)
    end_time = np.zeros(n_runs)
    path = np.zeros(n_runs)
    steps = np.zeros(n_runs, dtype=np.int64)
    blocked_steps = np.zeros(n_runs, dtype=np.int64)
    contact: list[tuple[float, float] | None] = [None] * n_runs
    traces: list[list[FloatArray]] = [[] for _ in range(n_runs)]
    dt = sim.controller.period
    goal = np.array(world.goal)
    tol2 = world.goal_tolerance**2
    max_steps = math.ceil(sim.time_limit / dt - 1e-9)
    n_sub = substeps(sim.robot, dt, sim.resolution)
    fractions = np.arange(1, n_sub + 1) / n_sub
    for step in range(max_steps):
        active = np.flatnonzero(~done)
        if active.size == 0:
            break
        p = poses[active]
        if step % sim.trace_every == 0:
            for i, run in enumerate(active.tolist()):
                traces[run].append(p[i].copy())
        readings = sim.sensor.sense(
            world.obstacles, p, sim.noise, reading_keys(keys[active], step, sim.sensor.readings)
        )
        binned = sensor_batch(sim.sensor, readings, active.astype(np.int64)).sector_ranges(
            grids, settings.binning
        )
        g = goal_bearings(p, world.goal)
        heading = np.zeros(active.size)
        r_h = np.zeros(active.size)
        blocked = np.zeros(active.size, dtype=bool)
        sector = np.full(active.size, -1, dtype=np.intp)
        left = np.zeros(active.size, dtype=bool)
        for c, av in enumerate(avoiders):
            rows = np.flatnonzero(cfg_of[active] == c)
            if rows.size == 0:
                continue
            r = binned.ranges[av.group][rows]
            centers = av.grid.centers + av.grid.reference  # robot frame
            prob = goal_clearance(r, centers, g[rows], av.config.alpha, av.config.beta, alignment)
            q = av.bank.smooth(prob, normalize=False)[0]
            dec = decide(
                q,
                centers,
                0.0,
                r,
                safety,
                with_margin=False,
                tie_key=goal_tie_key(centers, g[rows]),
            )
            sector[rows] = dec.sector
            heading[rows] = dec.heading
            blocked[rows] = dec.blocked
            padded = np.concatenate([r, np.zeros((rows.size, 1))], axis=1)
            r_h[rows] = padded[np.arange(rows.size), dec.sector]
            left[rows] = r[:, centers > 0].sum(axis=1) >= r[:, centers < 0].sum(axis=1)
        v_cmd, w_cmd = sim.controller.command(sim.robot, heading, r_h, blocked, left)
        va, wa = limit(sim.robot, v[active], w[active], v_cmd, w_cmd, dt)
        v[active], w[active] = va, wa
        if recorder is not None:
            recorder(StepRecord(step, step * dt, active, p, g, readings, sector, heading, blocked, va, wa))
        blocked_steps[active] += blocked
        steps[active] += 1
        along = arc(p[:, None, :], va[:, None], wa[:, None], dt * fractions[None, :])  # (A, n_sub, 3)
        hit_at, where = first_contact(world.obstacles, p, along, sim.robot.footprint)
        reached = ((along[..., :2] - goal) ** 2).sum(axis=-1) <= tol2  # (A, n_sub)
        goal_at = np.where(reached.any(axis=1), reached.argmax(axis=1), n_sub)
        hit_at = np.where(hit_at < 0, n_sub, hit_at)
        end_at = np.minimum(hit_at, goal_at)  # a contact at the same instant counts
        ends = end_at < n_sub
        last = np.where(ends, end_at, n_sub - 1)
        poses[active] = along[np.arange(active.size), last]
        moved = np.abs(va) * dt * fractions[last]
        path[active] += moved
        t_end = step * dt + dt * fractions[last]
        for i in np.flatnonzero(ends).tolist():
            run = int(active[i])
            done[run] = True
            end_time[run] = t_end[i]
            if hit_at[i] <= goal_at[i]:
                outcome[run] = Outcome.COLLISION
                contact[run] = (float(where[i, 0]), float(where[i, 1]))
            else:
                outcome[run] = Outcome.SUCCESS
    outcome[~done] = Outcome.TIMEOUT
    end_time[~done] = max_steps * dt
    results = []
    for run in range(n_runs):
        traces[run].append(poses[run].copy())
        ok = outcome[run] is Outcome.SUCCESS
        results.append(
            RunResult(
                world=world.name,
                world_index=world.index,
                config=int(cfg_of[run]),
                seed=int(seed_of[run]),
                outcome=Outcome(outcome[run]),
                time_s=float(end_time[run]),
                path_m=float(path[run]),
                score=barn_score(ok, float(end_time[run]), world.optimal_time),
                steps=int(steps[run]),
                blocked_steps=int(blocked_steps[run]),
                contact=contact[run],
                trace=np.array(traces[run], dtype=np.float32),
            )
        )
    return results
