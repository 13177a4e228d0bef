"""Closed-loop studies: every world x configuration x seed, driven by the avoider.

A world is the unit of work (a task): its runs (configurations x seeds) step in lockstep in
one process (:func:`pcavoid.sim.loop.simulate_world`), and worlds go to ``jobs`` worker
processes or to a Dask cluster (:mod:`pcavoid.runs.tasks`), each finished world saved for
``--resume``. Runs are deterministic per (world, seed), so a study's results do not depend on
where or in which order its worlds run.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING

from pcavoid.core.engine import DEFAULT_MAX_CONFIGS
from pcavoid.errors import ConfigError
from pcavoid.frames.spec import GridOptions, RunSpec
from pcavoid.outputs.files import sim_log_name
from pcavoid.runs.processes import run_parallel
from pcavoid.sim.loop import Outcome, RunResult, SimSettings, simulate_world
from pcavoid.sim.world import World
from pcavoid.studies.world_runs import WorldRuns as WorldRuns  # re-exported: a study's task result
from pcavoid.studies.world_runs import world_codec

if TYPE_CHECKING:
    from pcavoid.runs.tasks import Execution, Progress, TaskFailed, TaskStore

#: ``--keep-logs failed`` keeps at most this many failed runs' logs per configuration.
MAX_FAILED_LOGS = 10


class KeepLogs(str, Enum):
    """Which runs keep their MCAP log: none, the failed ones and a few others, or all."""

    NONE = "none"
    FAILED = "failed"
    ALL = "all"


@dataclass(frozen=True)
class SimPlan:
    """A study: the configurations and their settings, the simulation, the seeds.

    Seeds are ``seed, seed + 1, ..., seed + trials - 1`` for every world. Where the worlds run
    (the :class:`~pcavoid.runs.task.Execution` given beside the plan) and which runs keep a log
    (:class:`KeepLogs`, written from the results) are not the plan's: the plan alone is what
    makes the results what they are (:func:`plan_fingerprint`).
    """

    run: RunSpec
    sim: SimSettings
    trials: int = 3
    seed: int = 0

    def __post_init__(self) -> None:
        if self.trials < 1:
            raise ConfigError(f"--trials must be at least 1, got {self.trials}")
        if self.seed < 0:
            raise ConfigError(f"--seed must be >= 0, got {self.seed}")
        if self.run.settings.reference_deg != 0:
            raise ConfigError("--reference is not for simulate: the goal gives the direction")

    @property
    def seeds(self) -> list[int]:
        return list(range(self.seed, self.seed + self.trials))

    @classmethod
    def from_options(
        cls,
        grid: GridOptions,
        sim: SimSettings,
        *,
        trials: int = 3,
        seed: int = 0,
        max_configs: int = DEFAULT_MAX_CONFIGS,
    ) -> SimPlan:
        """A plan from grid options and the simulation: a corridor reduction is as wide as the
        robot driven (``sim.robot``'s outline) unless ``grid.robot_width`` says otherwise."""
        if grid.robot_width is None:
            grid = dataclasses.replace(grid, robot_width=2 * sim.robot.footprint.half_width)
        return cls(grid.run(max_configs), sim, trials=trials, seed=seed)


def simulate_one(world: World, plan: SimPlan) -> WorldRuns:
    """Every configuration x seed of one world (a worker's task)."""
    t0 = time.perf_counter()
    results = simulate_world(world, plan.run.configs, plan.seeds, plan.run.settings, plan.sim)
    steps = sum(r.steps for r in results)
    return WorldRuns(world.name, results, time.perf_counter() - t0, steps)


@dataclass
class SimOutcome:
    """A finished study: every run, world by world in the order given."""

    plan: SimPlan
    worlds: list[World]
    per_world: list[WorldRuns]
    failed: list[tuple[str, str]] = field(default_factory=list)  # (world, why) of worlds not run

    @property
    def lost(self) -> bool:
        """A world could not be simulated (the CLI exits 3)."""
        return bool(self.failed)

    @property
    def results(self) -> list[RunResult]:
        return [r for w in self.per_world for r in w.results]

    @property
    def steps(self) -> int:
        return sum(w.steps for w in self.per_world)

    def kept(self, mode: KeepLogs | str, few: int = 1, failed: int = MAX_FAILED_LOGS) -> list[RunResult]:
        """The runs whose logs are kept, per ``mode``: "failed" keeps the first ``failed``
        collisions and timeouts of each configuration (in the worlds' order) and its first
        ``few`` successes; "all" keeps every run; "none" none."""
        mode = KeepLogs(mode)
        if mode is KeepLogs.NONE:
            return []
        if mode is KeepLogs.ALL:
            return self.results
        n = len(self.plan.run.configs)
        out, shown, lost = [], [0] * n, [0] * n
        for r in self.results:
            if r.outcome is not Outcome.SUCCESS and lost[r.config] < failed:
                lost[r.config] += 1
                out.append(r)
            elif r.outcome is Outcome.SUCCESS and shown[r.config] < few:
                shown[r.config] += 1
                out.append(r)
        return out

    def failed_without_log(self, kept: Sequence[RunResult]) -> int:
        """Failed runs whose logs were not kept (beyond the cap of "failed")."""
        have = {(r.world, r.config, r.seed) for r in kept}
        return sum(
            1
            for r in self.results
            if r.outcome is not Outcome.SUCCESS and (r.world, r.config, r.seed) not in have
        )


def _record_world(item: tuple[World, list[tuple[int, int]]], plan: SimPlan, folder: Path) -> list[Path]:
    from pcavoid.studies.run_log import record_runs  # the MCAP writer: loaded by the workers that write

    world, pairs = item
    return record_runs(world, plan.run.configs, pairs, plan.run.settings, plan.sim, folder)


def record_kept(outcome: SimOutcome, folder: Path, kept: Sequence[RunResult], jobs: int = 1) -> list[Path]:
    """Write the logs of the ``kept`` runs into ``folder`` (runs again, alone, with a recorder:
    runs are deterministic, so each log is the run the study made), ``jobs`` worlds at a time
    in separate processes."""
    by_world: dict[str, list[tuple[int, int]]] = {}
    for r in kept:
        by_world.setdefault(r.world, []).append((r.config, r.seed))
    items = [(w, by_world[w.name]) for w in outcome.worlds if w.name in by_world]
    work = functools.partial(_record_world, plan=outcome.plan, folder=folder)
    return [p for paths in run_parallel(work, items, jobs) for p in paths]


def run_simulation(
    worlds: Sequence[World],
    plan: SimPlan,
    on_done: Callable[[WorldRuns], None] | None = None,
    *,
    execution: Execution | None = None,
    store: TaskStore | None = None,
    progress: Callable[[Progress], None] | None = None,
) -> SimOutcome:
    """Simulate every world of ``worlds`` under ``plan``: as ``execution`` says (default here,
    one world at a time), each world retried; with a ``store``, each finished world is saved
    and those of an interrupted study are taken back (:mod:`pcavoid.runs.tasks`). A world that fails
    every time is recorded in :attr:`SimOutcome.failed`."""
    from pcavoid.runs.tasks import Execution, TaskFailed, run_tasks

    if not worlds:
        raise ConfigError("no world to simulate")
    names = [w.name for w in worlds]
    if len(set(names)) != len(names):
        twice = sorted({n for n in names if names.count(n) > 1})
        raise ConfigError(f"world {twice[0]} is given twice")
    files: dict[str, str] = {}
    for name in names:  # the kept logs are named by the world: two names must not make one file
        other = files.setdefault(sim_log_name(name, 0, 0), name)
        if other != name:
            raise ConfigError(f"worlds {other!r} and {name!r} would name their run logs alike: rename one")
    execution = execution or Execution()
    per_world: list[WorldRuns | None] = [None] * len(worlds)
    failed: dict[int, str] = {}

    def taken(i: int, result: WorldRuns | TaskFailed) -> None:
        if isinstance(result, TaskFailed):
            failed[i] = result.message
            return
        per_world[i] = result
        if on_done is not None:
            on_done(result)

    keys = [world_key(w) for w in worlds] if store is not None else None
    work = functools.partial(simulate_one, plan=plan)
    codec = world_codec(configs=len(plan.run.configs), runs=len(plan.run.configs) * plan.trials)
    run_tasks(work, list(worlds), execution, taken, store=store, keys=keys, progress=progress, codec=codec)
    done = [(w, r) for w, r in zip(worlds, per_world, strict=True) if r is not None]
    lost = [(worlds[i].name, why) for i, why in sorted(failed.items())]
    return SimOutcome(plan, [w for w, _ in done], [r for _, r in done], lost)


def world_key(world: World) -> str:
    """A world's task key: its name, index and contents (obstacles, start, goal)."""
    from pcavoid.runs.tasks import TaskStore

    return TaskStore.key(world.name, world.index, world_digest(world))


def world_digest(world: World) -> str:
    ob = world.obstacles
    h = hashlib.sha256()
    for a in (ob.centers, ob.radii, ob.segments, world.reference_path):
        h.update(a.tobytes())
    h.update(repr((world.start, world.goal, world.goal_tolerance)).encode())
    return h.hexdigest()


def plan_fingerprint(plan: SimPlan, worlds: Sequence[World]) -> str:
    """What makes a study's results what they are: the plan and the worlds (and pcavoid's version)."""
    from pcavoid._version import __version__
    from pcavoid.runs.task import fingerprint

    return fingerprint("simulate", __version__, plan, [world_key(w) for w in worlds])
