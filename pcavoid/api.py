"""The Python API, for notebooks and scripts: a replay as a table, a sweep as a table, a
closed-loop study as its summary.

::

    import pcavoid

    d = pcavoid.replay("sample_logs/corridor.mcap", kernels=["greedy", "gaussian"], alpha=[1, 2])
    d.to_pandas()            # one row per frame per configuration: the CSV's columns, typed
    d.frame(120, config=1)   # R, P and Q of frame 120 under configuration 1, and its decision
    d.arrays(config=1).q     # Q of every frame, shape (frames, sectors)

    s = pcavoid.sweep(["sample_logs/corridor.mcap"], kernels=["greedy", "gaussian"])
    s.to_pandas()            # results.csv's rows: per log and pooled, with the rank

    t = pcavoid.simulate("barn:1-3", kernels=["greedy", "erosion"], trials=2)
    t.configs[1].success     # the success rate of configuration 1, with its 95 % interval

The command line is a client of these functions: ``pcavoid replay`` is :func:`replay` with
an ``output`` and ``keep=False``, ``pcavoid sweep`` is :func:`sweep` and then its folder,
``pcavoid simulate`` is :func:`simulate` with an ``output``.

A replay kept in memory (:class:`~pcavoid.jobs.decisions.Decisions`) holds its decisions and
each frame's R, never the scans. For a log too large to keep, give ``output=`` (``.parquet``,
``.csv``, ``.mcap``...) with ``keep=False``: it streams.
"""

from __future__ import annotations

import contextlib
import functools
import os
import warnings
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import IO, TYPE_CHECKING

from pcavoid.core.engine import DEFAULT_MAX_CONFIGS, BatchResult
from pcavoid.core.kernels import Kernel, parse_kernel
from pcavoid.errors import ConfigError
from pcavoid.frames.spec import DEFAULT_SOURCE, GridOptions, Source
from pcavoid.io.loglists import DEFAULT_MAX_LOGS
from pcavoid.jobs.decisions import Decisions, FrameArrays, Keeper, LogArrays
from pcavoid.text import listing

if TYPE_CHECKING:
    from pcavoid.core.robot import Controller, Robot
    from pcavoid.jobs.sweep import LogResult, SweepOutcome, SweepPlan
    from pcavoid.runs.store import TaskStore
    from pcavoid.runs.task import Execution, Progress
    from pcavoid.sim.loop import SimSettings
    from pcavoid.sim.world import World
    from pcavoid.studies.simulate import SimPlan
    from pcavoid.studies.study import Study
    from pcavoid.studies.world_runs import WorldRuns

__all__ = ["Decisions", "FrameArrays", "LogArrays", "PcavoidWarning", "replay", "simulate", "sweep"]

PathLike = str | os.PathLike[str]
#: What a grid list may be given as: one value or several.
Values = float | Sequence[float]


class PcavoidWarning(UserWarning):
    """Data a replay or a sweep lost (unreadable messages, chunks, skipped logs), or an oddity
    of the log: the lines the command line prints as ``warning:``."""


def _kernels(kernels: Sequence[str | Kernel] | str | Kernel | None) -> tuple[Kernel, ...] | None:
    if kernels is None:
        return None
    if isinstance(kernels, (str, Kernel)):
        kernels = [kernels]
    return tuple(parse_kernel(k) if isinstance(k, str) else k for k in kernels)


def _floats(name: str, values: Values | None) -> tuple[float, ...] | None:
    if values is None:
        return None
    if isinstance(values, (int, float)):
        values = [values]
    out = []
    for v in values:
        try:
            out.append(float(v))
        except (TypeError, ValueError):
            raise ConfigError(f"{name}: {v!r} is not a number") from None
    return tuple(out)


def _grid(
    grid: GridOptions | None,
    kernels: Sequence[str | Kernel] | str | Kernel | None,
    alpha: Values | None,
    beta: Values | None,
    sector_width: Values | None,
) -> GridOptions:
    given = GridOptions(
        kernels=_kernels(kernels),
        alpha=_floats("alpha", alpha),
        beta=_floats("beta", beta),
        sector_width=_floats("sector_width", sector_width),
    )
    return given.over(grid) if grid is not None else given


def _source(source: Source | None, topic: str | Sequence[str] | None) -> Source:
    source = source or DEFAULT_SOURCE
    if topic is not None:
        source = source.with_topics([topic] if isinstance(topic, str) else list(topic))
    return source


#: Warnings a sweep of many bad logs gives before one that counts the rest.
WARNED = 20


def _execution(
    execution: Execution | None, jobs: int, scheduler: str | None, retries: int, what: str
) -> Execution:
    """``execution``, or one of ``jobs`` processes or the Dask ``scheduler``, each task retried."""
    if execution is None:
        from pcavoid.runs.task import Execution

        return Execution(jobs=jobs, scheduler=scheduler, retries=retries)
    if jobs != 1 or scheduler is not None:
        raise ConfigError(f"{what}: give either an execution or jobs and scheduler, not both")
    return execution


def _warn(lines: Iterable[str]) -> None:
    for line in lines:
        warnings.warn(line, PcavoidWarning, stacklevel=3)


def replay(
    path: PathLike,
    *,
    kernels: Sequence[str | Kernel] | str | Kernel | None = None,
    alpha: Values | None = None,
    beta: Values | None = None,
    sector_width: Values | None = None,
    topic: str | Sequence[str] | None = None,
    grid: GridOptions | None = None,
    source: Source | None = None,
    output: PathLike | IO[str] | None = None,
    keep: bool = True,
    with_source: bool = False,
    max_configs: int = DEFAULT_MAX_CONFIGS,
    on_batch: Callable[[BatchResult], None] | None = None,
) -> Decisions:
    """Replay the log at ``path`` under every combination of the kernels, alphas, betas and
    sector widths; the decisions as a :class:`Decisions`.

    Args:
        path: an MCAP file, a ROS 1 bag or a ROS 2 bag folder.
        kernels: kernel specs as the command line takes them (``"gaussian:sigma=2"``,
            ``"greedy"``...) or :class:`~pcavoid.core.kernels.Kernel` records; default greedy
            and Gaussian.
        alpha, beta, sector_width: eq. 1's exponents and the sector widths (degrees), one value
            or a list each; default 1, 1, 5.
        topic: the scan topic(s), where the log has several.
        grid: the rest of the run's settings (field of view, horizon, edge, reduction, safety
            distance...) as a :class:`~pcavoid.frames.spec.GridOptions`; the keywords above override it.
        source: how the log is read (window, mounts, fusion, goal topic...):
            :class:`~pcavoid.frames.spec.Source`; ``topic`` overrides its topics.
        output: also write the decisions there as they are computed, the format by suffix
            (``.csv``, ``.jsonl``, ``.parquet``, ``.mcap``), atomically; a text stream gets CSV.
        keep: keep the rows and R in memory (``False`` with ``output``: a log of any length).
        with_source: with an ``.mcap`` output, copy the log's other topics into it too.
        max_configs: a larger grid is refused before anything runs.
        on_batch: called with each evaluated batch (progress, custom sinks).

    Raises:
        pcavoid.ConfigError: a bad option; pcavoid.LogError: the log cannot be read (or, with
        ``source.strict``, lost data). Losses otherwise are :class:`PcavoidWarning` warnings
        and ``Decisions.outcome.problems``.
    """
    from pcavoid.jobs.replay import BatchCallback
    from pcavoid.jobs.replay import replay as run_replay

    run = _grid(grid, kernels, alpha, beta, sector_width).run(max_configs)
    log = Path(path)
    src = _source(source, topic)
    keeper = Keeper(run.configs) if keep else None
    sinks: list[BatchCallback] = [s for s in (keeper, on_batch) if s is not None]
    written = copied = 0
    if with_source and not isinstance(output, (str, os.PathLike)):
        raise ConfigError("with_source copies the log into an .mcap output: give output='FILE.mcap'")
    if output is None:
        outcome = run_replay(log, run, src, sinks=sinks)
    elif isinstance(output, (str, os.PathLike)):
        from pcavoid.outputs.contract import SinkContext, observers_of
        from pcavoid.outputs.registry import open_sink

        target = Path(output)
        if not target.parent.exists():
            raise ConfigError(f"{target}: the folder {target.parent} does not exist")
        with open_sink(target, SinkContext(run, log, with_source, src.strict)) as sink:
            outcome = run_replay(log, run, src, sinks=[sink.write, *sinks], observers=observers_of(sink))
        written = sink.rows
        copied = int(getattr(sink, "copied", 0))
        lost = getattr(sink, "source_problems", None)  # --with-source: the other topics' losses
        if lost is not None:
            outcome.add_problems(lost)
    else:
        from pcavoid.outputs.decision_table import DecisionWriter

        writer = DecisionWriter(output, "csv", run.configs)
        outcome = run_replay(log, run, src, sinks=[writer.write, *sinks])
        written = writer.rows
    if keeper is None:
        return Decisions(log, run, outcome, written, copied, _kept_rows=False)
    _warn(outcome.warnings())
    return Decisions(log, run, outcome, written, copied, keeper.kept, keeper.batches)


def sweep(
    logs: PathLike | Sequence[PathLike],
    *,
    kernels: Sequence[str | Kernel] | str | Kernel | None = None,
    alpha: Values | None = None,
    beta: Values | None = None,
    sector_width: Values | None = None,
    topic: str | None = None,
    grid: GridOptions | None = None,
    source: Source | None = None,
    seed: int | None = None,
    rank_by: str | None = None,
    robot: Robot | None = None,
    controller: Controller | None = None,
    jobs: int = 1,
    max_configs: int = DEFAULT_MAX_CONFIGS,
    plan: SweepPlan | None = None,
    scheduler: str | None = None,
    retries: int = 2,
    execution: Execution | None = None,
    store: TaskStore | None = None,
    on_done: Callable[[LogResult], None] | None = None,
    progress: Callable[[Progress], None] | None = None,
    warn: bool = True,
    max_logs: int = DEFAULT_MAX_LOGS,
) -> SweepOutcome:
    """Evaluate every configuration of the grid on every frame of ``logs`` and rank them.

    ``logs`` are files, globs or folders (searched for .mcap, .bag and ROS 2 bag folders). The
    grid is given as for :func:`replay`; ``seed`` is the spike injection's, ``rank_by`` a metric
    (docs/metrics.md; default ``path_contact_rate``), ``robot`` and ``controller`` the robot measured
    with (:class:`pcavoid.core.robot.Robot`, ``Controller``; default BARN's Jackal, whose
    outline is the clearance corridor's width; a grid's robot keys override their fields),
    ``jobs`` the logs swept at once in separate processes. A whole
    :class:`~pcavoid.jobs.sweep.SweepPlan` may be given as ``plan`` instead (the grid keywords are
    then not taken); ``on_done`` is called with each log's result as it finishes. ``scheduler``
    sends the logs to Dask (``tcp://host:8786``, ``local:N``), each log retried ``retries``
    times (or give a whole :class:`~pcavoid.runs.tasks.Execution`); a
    :class:`~pcavoid.runs.tasks.TaskStore` keeps each log's result as it completes, for resuming. The
    result's :meth:`~pcavoid.jobs.sweep.SweepOutcome.to_arrow` and ``to_pandas`` give
    ``results.csv``'s rows; a log that could not be swept is a :class:`PcavoidWarning` (and
    ``outcome.failed``; the first 20 warned, then one warning counts the rest). ``max_logs``
    bounds the logs (and the distinct entries of ``@LIST`` files) before any work
    (:mod:`pcavoid.io.loglists`).

    Raises:
        pcavoid.ConfigError: a bad option, or no log found; pcavoid.LogError: no log could be
        swept (or, with ``source.strict``, one failed or lost data).
    """
    from pcavoid.io.loglists import find_logs
    from pcavoid.jobs.sweep import SweepPlan, run_sweep

    if isinstance(logs, (str, os.PathLike)):
        logs = [logs]
    names = [os.fspath(p) for p in logs]
    execution = _execution(execution, jobs, scheduler, retries, "sweep")
    if plan is None:
        given = _grid(grid, kernels, alpha, beta, sector_width)
        given = GridOptions(seed=seed, rank_by=rank_by, topic=topic).over(given)
        plan = SweepPlan.from_options(
            given, _source(source, None), max_configs=max_configs, robot=robot, controller=controller
        )
    else:
        named = (kernels, alpha, beta, sector_width, topic, grid, source, seed, rank_by, robot, controller)
        if any(v is not None for v in named):
            raise ConfigError("sweep: give either a plan or the grid's keywords, not both")
    paths = find_logs(names, max_logs=max_logs)
    if not paths:
        raise ConfigError("no logs found in " + listing(names, 3))
    outcome = run_sweep(paths, plan, on_done, execution=execution, store=store, progress=progress)
    if warn:
        lines = [*(f"{r.error}; skipped" for r in outcome.failed if r.error), *outcome.problems()]
        more = len(lines) - WARNED
        if more > 0:
            lines[WARNED:] = [f"{more:,} more warnings like these (outcome.failed lists the logs)"]
        _warn(lines)
    return outcome


def simulate(
    worlds: str | World | Sequence[str | World],
    *,
    kernels: Sequence[str | Kernel] | str | Kernel | None = None,
    alpha: Values | None = None,
    beta: Values | None = None,
    sector_width: Values | None = None,
    grid: GridOptions | None = None,
    sim: SimSettings | None = None,
    trials: int = 3,
    seed: int = 0,
    plan: SimPlan | None = None,
    jobs: int = 1,
    scheduler: str | None = None,
    retries: int = 2,
    execution: Execution | None = None,
    output: PathLike | None = None,
    keep_logs: str = "failed",
    fmt: str = "png",
    resume: bool = False,
    store: TaskStore | None = None,
    on_done: Callable[[WorldRuns], None] | None = None,
    progress: Callable[[Progress], None] | None = None,
    warn: bool = True,
    max_configs: int = DEFAULT_MAX_CONFIGS,
    start: tuple[float, float, float] | None = None,
    goal: tuple[float, float] | None = None,
    max_obstacles: int | None = None,
    max_worlds: int | None = None,
) -> Study:
    """Drive the avoider through ``worlds`` under every configuration of the grid, ``trials``
    seeds each, and count successes, collisions and timeouts.

    ``worlds`` are worlds files in BARN's form (``"worlds.json:1-20"``), ``"barn"`` /
    ``"barn:1-20"`` (the BARN set shipped with pcavoid), ROS map_server maps (``"map.yaml"``,
    with ``start`` x, y, yaw and ``goal`` x, y) or :class:`~pcavoid.sim.world.World` records; at
    most ``max_worlds`` worlds of at most ``max_obstacles`` obstacles each (the command line's
    defaults). The grid is given as for :func:`replay` (``grid`` for the rest of the settings);
    ``sim`` is the sensor, its errors, the robot and its controller and the time limit
    (:class:`~pcavoid.sim.loop.SimSettings`; default BARN's laser and Jackal: a corridor
    reduction is as wide as its robot unless ``grid.robot_width`` says otherwise); seeds are
    ``seed .. seed + trials - 1``. A whole :class:`~pcavoid.studies.simulate.SimPlan` may be
    given as ``plan`` instead. ``jobs`` worlds run at once in separate processes, or on Dask
    (``scheduler``), each retried ``retries`` times (or give a whole ``execution``).

    With ``output``, the study's folder is written there as ``pcavoid simulate -o`` writes it
    (``runs.csv``, ``summary.json``, ``comparisons.csv``, plots as ``fmt``, ``index.html``,
    and the MCAP logs of the runs ``keep_logs`` keeps: ``"failed"`` up to 10 failed runs and
    one success per configuration, ``"all"``, ``"none"``), atomically; each finished world is
    kept in it for ``resume`` (or in ``store``, a :class:`~pcavoid.runs.store.TaskStore` of
    the caller's). A world that could not be simulated is a :class:`PcavoidWarning` (and
    ``study.failed``).

    Raises:
        pcavoid.ConfigError: a bad option or world; pcavoid.LogError: no world could be simulated.
    """
    from pcavoid.outputs.files import SIMULATE_MARKER, WORK_FOLDER, atomic_report_dir
    from pcavoid.reports.study_folder import write_study
    from pcavoid.runs.store import TaskStore
    from pcavoid.sim.loop import SimSettings
    from pcavoid.studies.simulate import KeepLogs, SimPlan, plan_fingerprint
    from pcavoid.studies.study import load_study_worlds, run_study

    try:
        mode = KeepLogs(keep_logs)
    except ValueError:
        known = ", ".join(m.value for m in KeepLogs)
        raise ConfigError(f"keep_logs must be one of {known}, got {keep_logs!r}") from None
    loaded = load_study_worlds(
        worlds, start=start, goal=goal, max_obstacles=max_obstacles, max_worlds=max_worlds
    )
    execution = _execution(execution, jobs, scheduler, retries, "simulate")
    if plan is None:
        given = _grid(grid, kernels, alpha, beta, sector_width)
        plan = SimPlan.from_options(
            given, sim or SimSettings(), trials=trials, seed=seed, max_configs=max_configs
        )
    elif any(v is not None for v in (kernels, alpha, beta, sector_width, grid, sim)):
        raise ConfigError("simulate: give either a plan or the grid's keywords and sim, not both")
    run = functools.partial(run_study, loaded, plan, execution=execution, progress=progress, on_done=on_done)
    if output is None:
        study = run(store=store, keep_logs=mode)
    else:
        folder = Path(output)
        own = store is None
        if store is None:
            store = TaskStore(
                folder / WORK_FOLDER, plan_fingerprint(plan, loaded), resume=resume, what="study", lock=True
            )
        with (
            store.until_done() if own else contextlib.nullcontext(store),  # the caller's: its to remove
            atomic_report_dir(folder, marker=SIMULATE_MARKER, fmt=fmt) as tmp,
        ):
            study = run(store=store, keep_logs=mode, logs_folder=tmp)
            logs = [p.relative_to(tmp) for p in study.logs]
            files = write_study(tmp, study.outcome, study.summary, fmt, logs)  # a full disk: runs kept
        study.folder = folder
        study.logs = [folder / p for p in logs]
        study.files = [folder / p.relative_to(tmp) if p.is_relative_to(tmp) else p for p in files]
    if warn:
        _warn(f"world {world} was not simulated: {why}" for world, why in study.failed)
    return study
