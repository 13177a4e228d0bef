"""A whole study as one call: worlds and a plan in, a :class:`Study` out (every run, the
summary with its 95 % intervals and the paired comparisons, the kept runs' logs).

:func:`load_study_worlds` reads the WORLDS a study is given (worlds files, ``barn:1-20``, maps),
bounded as it goes; :func:`run_study` simulates them (:func:`~pcavoid.studies.simulate.run_simulation`),
summarises the runs (:func:`pcavoid.sim.summary.summarize`) and records the kept runs' logs
into a folder. :func:`pcavoid.simulate` is this with the study's folder written around it
(:mod:`pcavoid.reports`), and ``pcavoid simulate`` is that call with its options parsed.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from pcavoid.errors import LogError
from pcavoid.sim.loop import RunResult
from pcavoid.sim.summary import Comparison, SimSummary, StudyConfigSummary, summarize
from pcavoid.sim.world import MAX_OBSTACLES, MAX_WORLDS, World
from pcavoid.studies.simulate import KeepLogs, SimOutcome, SimPlan, record_kept, run_simulation
from pcavoid.studies.world_runs import WorldRuns
from pcavoid.text import listing

if TYPE_CHECKING:
    from pcavoid.runs.store import TaskStore
    from pcavoid.runs.task import Execution, Progress


@dataclass
class Study:
    """A finished study: every run, world by world (:attr:`outcome`), the summary of each
    configuration with its 95 % intervals and the paired comparisons (:attr:`summary`), the
    runs whose logs are kept (:attr:`kept`: per ``keep_logs``) and, when a folder was written,
    the logs and files in it.

    Attributes:
        outcome: the runs of every world simulated, and the worlds that could not be.
        summary: per configuration, success / collision / timeout rates (Wilson intervals) and
            the mean BARN score (bootstrap interval over worlds); configurations compared on the
            same worlds and seeds.
        kept: the runs whose logs are kept (:meth:`SimOutcome.kept`).
        logs: the kept runs' MCAP logs written (in :attr:`folder`).
        files: the folder's other files (``runs.csv``, ``summary.json``, plots, ``index.html``...).
        folder: the study's folder, when one was written.
    """

    outcome: SimOutcome
    summary: SimSummary
    kept: list[RunResult] = field(default_factory=list)
    logs: list[Path] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)
    folder: Path | None = None

    @property
    def plan(self) -> SimPlan:
        return self.outcome.plan

    @property
    def worlds(self) -> list[World]:
        """The worlds simulated, in the order given."""
        return self.outcome.worlds

    @property
    def runs(self) -> list[RunResult]:
        """Every run (world x configuration x seed), world by world."""
        return self.outcome.results

    @property
    def configs(self) -> tuple[StudyConfigSummary, ...]:
        """Each configuration's summary, by index."""
        return self.summary.configs

    @property
    def comparisons(self) -> tuple[Comparison, ...]:
        """The paired comparisons (same worlds and seeds), each with its verdict."""
        return self.summary.comparisons

    @property
    def failed(self) -> list[tuple[str, str]]:
        """(world, why) of each world that could not be simulated."""
        return self.outcome.failed

    @property
    def lost(self) -> bool:
        """A world could not be simulated (the command line exits 3)."""
        return self.outcome.lost

    @property
    def untold(self) -> int:
        """Failed runs whose logs were not kept (beyond the cap of ``keep_logs="failed"``)."""
        return self.outcome.failed_without_log(self.kept)


def load_study_worlds(
    worlds: str | World | Sequence[str | World],
    *,
    start: tuple[float, float, float] | None = None,
    goal: tuple[float, float] | None = None,
    max_obstacles: int | None = None,
    max_worlds: int | None = None,
) -> list[World]:
    """The worlds of a study: each spec read by :func:`pcavoid.io.worlds.load_worlds` (a worlds
    file with its selection, ``barn:1-20``, a map with ``start`` and ``goal``) and each
    :class:`~pcavoid.sim.world.World` as it is; the study is checked against ``max_worlds``
    and ``max_obstacles`` (default :data:`~pcavoid.sim.world.MAX_WORLDS`,
    :data:`~pcavoid.sim.world.MAX_OBSTACLES`) after each spec, so no more is read than the
    limits allow."""
    from pcavoid.io.worlds import check_study, load_worlds

    max_obstacles = MAX_OBSTACLES if max_obstacles is None else max_obstacles
    max_worlds = MAX_WORLDS if max_worlds is None else max_worlds

    given = [worlds] if isinstance(worlds, (str, World)) else list(worlds)
    loaded: list[World] = []
    for spec in given:
        if isinstance(spec, World):
            loaded.append(spec)
        else:
            loaded += load_worlds(
                spec, start=start, goal=goal, max_obstacles=max_obstacles, max_worlds=max_worlds
            )
        check_study(loaded, max_worlds, max_obstacles)
    return loaded


def run_study(
    worlds: Sequence[World],
    plan: SimPlan,
    *,
    execution: Execution | None = None,
    store: TaskStore | None = None,
    progress: Callable[[Progress], None] | None = None,
    on_done: Callable[[WorldRuns], None] | None = None,
    keep_logs: KeepLogs | str = KeepLogs.FAILED,
    logs_folder: Path | None = None,
) -> Study:
    """Simulate ``worlds`` under ``plan`` (:func:`~pcavoid.studies.simulate.run_simulation`:
    as ``execution`` says, with a ``store`` for ``--resume``), summarise the runs, and, with a
    ``logs_folder``, write the logs of the runs ``keep_logs`` keeps into it (with
    ``execution.jobs`` processes).

    Raises:
        LogError: no world could be simulated.
    """
    outcome = run_simulation(
        worlds, plan, on_done=on_done, execution=execution, store=store, progress=progress
    )
    if not outcome.per_world:
        raise LogError(
            "no world could be simulated: " + listing([f"{w}: {why}" for w, why in outcome.failed], 3)
        )
    summary = summarize(outcome.results, plan.run.configs)
    kept = outcome.kept(keep_logs)
    logs: list[Path] = []
    if logs_folder is not None:
        logs = record_kept(outcome, logs_folder, kept, execution.jobs if execution is not None else 1)
    return Study(outcome, summary, kept, logs)
