"""Parameter sweeps: every configuration of a grid on every frame of every log, measured.

Each log is read and decoded once; all configurations are evaluated together on each batch
(:class:`pcavoid.core.Evaluator`), and :mod:`pcavoid.core.metrics` accumulates their figures.
Logs may run in parallel processes; a log that fails is reported and skipped.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

from pcavoid.core.engine import DEFAULT_MAX_CONFIGS, Config, Evaluator
from pcavoid.core.metrics import METRICS, MetricAccumulator, MetricOptions, MetricSums, ranking
from pcavoid.core.robot import Controller, Robot
from pcavoid.errors import ConfigError, LogError, PcavoidError
from pcavoid.frames.pipeline import open_frames
from pcavoid.frames.spec import DEFAULT_SOURCE, GridOptions, RobotOptions, RunSpec, Source
from pcavoid.jobs.log_result import LogResult as LogResult  # re-exported: a sweep's result
from pcavoid.jobs.log_result import log_codec
from pcavoid.text import clip

if TYPE_CHECKING:
    from pcavoid.runs.tasks import Execution, Progress, TaskStore

#: The default ranking: the share of frames whose commanded path, driven at the robot's top
#: speed, touches an obstacle before the robot could stop (lower is better); ties go to the
#: lower spike rate, then the lower mean regret, then the lower mean jitter. Chosen on the
#: design half of bench/bench_agreement.py for its agreement with closed-loop success
#: (docs/metrics.md, "Agreement with the closed loop").
DEFAULT_RANK = "path_contact_rate"


#: The note of a log whose frames hold echoes inside the robot's outline (the robot's own body,
#: or an unfused scanner's points measured from the scanner, not the robot's centre).
INSIDE_NOTE = (
    "frames with echoes inside the robot's --footprint: the rollout metrics count each as a contact"
    " for every configuration (drop the robot's own returns with --body or --min-range; --fuse"
    " measures from the robot's centre)"
)


@dataclass(frozen=True)
class SweepPlan:
    """A sweep: the run's configurations, how each log is read, what is measured and ranked.

    Args:
        run: the configurations and settings.
        source: how each log is read (a sweep reads one scan topic, or one ring, per log).
        options: the metrics' choices (the robot and its controller, the corridor width, the
            spike seed).
        rank_by: the metric to rank by (:data:`pcavoid.core.metrics.METRICS`).

    Where the logs are swept (processes, a Dask scheduler) is not the plan's: it is the
    :class:`~pcavoid.runs.task.Execution` given beside it, so the plan alone is what makes the
    figures what they are (:func:`plan_fingerprint`).
    """

    run: RunSpec
    source: Source = field(default_factory=Source)
    options: MetricOptions = field(default_factory=MetricOptions)
    rank_by: str = DEFAULT_RANK

    def __post_init__(self) -> None:
        _check_metric(self.rank_by)
        if len(self.source.topics) > 1:
            raise ConfigError("a sweep reads one scan topic per log: give --topic once")
        Evaluator(self.run.configs, self.run.settings)  # refuse a bad grid before starting anything

    @classmethod
    def from_options(
        cls,
        grid: GridOptions,
        source: Source = DEFAULT_SOURCE,
        *,
        max_configs: int = DEFAULT_MAX_CONFIGS,
        where: Path | None = None,
        robot: Robot | None = None,
        controller: Controller | None = None,
    ) -> SweepPlan:
        """A plan from merged grid options (the command line over a grid file named ``where``):
        the robot is ``grid.robot`` over ``robot`` and ``controller`` (default the Jackal), and
        the corridors are as wide as its outline unless ``grid.robot_width`` says otherwise."""
        topics = [t for t in source.topics if t]  # an empty --topic is none, as in a grid file
        source = source.with_topics(topics or ([grid.topic] if grid.topic else []))
        given = grid.robot or RobotOptions()
        options = MetricOptions(
            robot=given.robot(robot),
            controller=given.controller(controller),
            robot_width=grid.robot_width,
            seed=grid.seed or 0,
        )
        rank_by = _check_metric(grid.rank_by or DEFAULT_RANK)  # before the grid is made: a typo costs nothing
        grid = dataclasses.replace(grid, robot_width=options.corridor_width)  # the reduction's too
        return cls(grid.run(max_configs, where), source, options, rank_by)


def _check_metric(name: str) -> str:
    if name not in METRICS:
        raise ConfigError(f"--rank-by {name!r} is not a metric; metrics: {', '.join(METRICS)}")
    return name


#: The kernel matrices a process keeps between logs (:func:`_evaluator`); a larger grid's are
#: made again for each log, as their cost is small beside sweeping the log.
KEPT_KERNEL_BYTES: Final = 64 << 20
_kept: list[tuple[RunSpec, Evaluator]] = []


def _evaluator(run: RunSpec) -> Evaluator:
    """The evaluator of ``run``'s configurations, made once per process for a run of logs: a
    sweep of many small (or missing, or empty) logs does not build its kernel matrices per log
    and per retry. Evaluators hold no state between batches."""
    if _kept and (_kept[0][0] is run or _kept[0][0] == run):
        return _kept[0][1]
    evaluator = Evaluator(run.configs, run.settings)
    _kept[:] = [(run, evaluator)] if evaluator.kernel_bytes() <= KEPT_KERNEL_BYTES else []
    return evaluator


def sweep_log(path: str | Path, plan: SweepPlan) -> LogResult:
    """Sweep one log; errors become :attr:`LogResult.error` (one line naming the log)."""
    t0 = time.perf_counter()
    result = LogResult(str(path))
    try:
        evaluator = _evaluator(plan.run)

        def chosen(streams: Sequence[str]) -> None:  # named in the result even if the log then fails
            if len(streams) > 1:
                raise LogError(f"{path}: a sweep reads one scan topic per log; pass --topic")
            result.topic = streams[0] if streams else ""

        with open_frames(
            path, plan.source, batch_frames=evaluator.batch_frames(), on_select=chosen
        ) as frames:
            measure = MetricAccumulator(evaluator, plan.options)
            for batch in frames:
                measure.add(batch, frames.goal_bearings(batch))
            measure.time_configs()
            result.sums = measure.sums
            result.problems = dict(frames.problems.counts)
            result.notes = dict(frames.problems.notes)
            if measure.inside_frames:
                result.notes[INSIDE_NOTE] = measure.inside_frames
            result.readings, result.dropped_nan = measure.readings, measure.dropped_nan
            result.dropped_out_of_range = measure.dropped_out_of_range
    except PcavoidError as err:
        result.error = _named(path, str(err))
    except OSError as err:
        result.error = _named(path, f"{path}: {err.strerror or err}")
    result.seconds = time.perf_counter() - t0
    return result


def _named(path: str | Path, message: str) -> str:
    """``message`` with the log's name at its start clipped to 200 characters (a list may name a
    path of 4,096): the warning line keeps the reason (sweep-logs.json has the whole path)."""
    name = str(path)
    return clip(name, 200) + message[len(name) :] if len(name) > 200 and message.startswith(name) else message


@dataclass
class SweepOutcome:
    """A finished sweep: every log's result, the pooled figures and the ranking (best first)."""

    plan: SweepPlan
    results: list[LogResult]
    total: MetricSums
    order: list[int]

    @property
    def swept(self) -> list[LogResult]:
        return [r for r in self.results if r.ok]

    @property
    def failed(self) -> list[LogResult]:
        return [r for r in self.results if not r.ok]

    @property
    def frames(self) -> int:
        return int(self.total.frames[0])

    def problems(self) -> list[str]:
        """One line per kind of loss in a swept log (they make exit 3)."""
        return [_line(r.log, kind, n) for r in self.results for kind, n in r.problems.items()]

    def notes(self) -> list[str]:
        """One line per oddity that loses nothing."""
        return [_line(r.log, kind, n) for r in self.results for kind, n in r.notes.items()]

    @property
    def lost(self) -> bool:
        """A log was skipped or lost data (the CLI exits 3)."""
        return bool(self.failed or any(r.problems for r in self.results))

    def rows(self) -> list[dict[str, object]]:
        return result_rows(self.results, self.plan.run.configs, self.order, self.total, self.plan.rank_by)

    def to_arrow(self) -> Any:
        """``results.csv``'s rows (per log, then pooled) as a ``pyarrow.Table``, typed as
        ``results.parquet`` is (:data:`RESULT_TYPES`)."""
        from pcavoid.outputs.parquet import rows_table

        return rows_table(RESULT_TYPES, self.rows())

    def to_pandas(self) -> Any:
        """The rows as a ``pandas.DataFrame`` (pandas is optional: ``pip install pandas``)."""
        try:
            import pandas  # type: ignore[import-untyped, unused-ignore]  # noqa: F401
        except ImportError:
            raise ImportError("SweepOutcome.to_pandas needs pandas: pip install pandas") from None
        return self.to_arrow().to_pandas()


def _line(log: str, kind: str, n: int) -> str:
    return f"{log}: {n} {kind}" if n > 1 else f"{log}: {kind}"


def run_sweep(
    logs: Sequence[Path],
    plan: SweepPlan,
    on_done: Callable[[LogResult], None] | None = None,
    *,
    execution: Execution | None = None,
    store: TaskStore | None = None,
    progress: Callable[[Progress], None] | None = None,
) -> SweepOutcome:
    """Sweep ``logs``, pool the figures and rank the configurations.

    The logs run as ``execution`` says (default: here, one at a time), each retried; a
    ``store`` keeps each log's result as it completes and gives back those of an interrupted
    sweep (:mod:`pcavoid.runs.tasks`). Results are pooled in the logs' order whatever order they
    complete in, so the figures are the serial ones, bit for bit.

    Raises:
        LogError: no log could be swept; or, with ``plan.source.strict``, a log failed or lost
            data.
    """
    from pcavoid.runs.tasks import Execution, TaskFailed, run_tasks

    execution = execution or Execution()
    pool = _OrderedPool(len(logs))

    def taken(i: int, result: LogResult | TaskFailed) -> None:
        if isinstance(result, TaskFailed):
            result = LogResult(str(logs[i]), error=f"{logs[i]}: {result.message}")
        if on_done is not None:
            on_done(result)
        pool.add(i, result)

    keys = [log_key(p) for p in logs] if store is not None else None
    work = functools.partial(sweep_log, plan=plan)
    codec = log_codec(configs=len(plan.run.configs))  # how a result is saved, and what it must be
    try:
        run_tasks(
            work,
            list(logs),
            execution,
            taken,
            failed=_error,
            store=store,
            keys=keys,
            progress=progress,
            codec=codec,
        )
    finally:
        _kept.clear()  # this process's evaluator goes with the sweep
    results = pool.results()
    if plan.source.strict:
        bad = [r for r in results if r.error or r.problems]
        if bad:
            first = bad[0]
            why = first.error or f"{first.log}: {next(iter(first.problems))}"
            raise LogError(f"{why} (refused: --strict)")
    if pool.total is None:
        raise LogError(no_log_swept(results))
    return SweepOutcome(plan, results, pool.total, ranking(pool.total, plan.rank_by))


#: Failed logs that the error of a sweep where every log failed names (sweep-logs.json: all).
NAMED_FAILURES: Final = 3


def no_log_swept(results: Sequence[LogResult]) -> str:
    """Why a sweep where every log failed has no figures, in one bounded line: the first
    :data:`NAMED_FAILURES` errors (each clipped to 300 characters) and how many more."""
    named = "; ".join(clip(r.error or r.log, 300) for r in results[:NAMED_FAILURES])
    more = len(results) - NAMED_FAILURES
    return f"no log could be swept: {named}" + (f"; and {more:,} more logs failed" if more > 0 else "")


def _error(result: LogResult) -> str | None:
    return result.error


def log_key(path: str | Path) -> str:
    """A log's task key: its absolute path, size and modification time (a changed log is swept
    again on ``--resume``)."""
    from pcavoid.runs.tasks import TaskStore

    try:
        st = os.stat(path)
        size, mtime = st.st_size, st.st_mtime_ns
    except OSError:
        size, mtime = -1, -1
    return TaskStore.key(os.path.abspath(path), size, mtime)


def plan_fingerprint(plan: SweepPlan) -> str:
    """What makes a sweep's results what they are: the plan (and pcavoid's version)."""
    from pcavoid._version import __version__
    from pcavoid.runs.task import fingerprint

    return fingerprint("sweep", __version__, plan)


class _OrderedPool:
    """Each log's sums added into the total in the logs' order, as results come in any order;
    a log's result keeps only its figures once added (:meth:`LogResult.compact`)."""

    def __init__(self, n: int) -> None:
        self._results: list[LogResult | None] = [None] * n
        self._next = 0
        self.total: MetricSums | None = None

    def add(self, i: int, result: LogResult) -> None:
        self._results[i] = result
        while self._next < len(self._results):
            r = self._results[self._next]
            if r is None:
                return
            if r.sums is not None and r.error is None:
                self.total = r.sums if self.total is None else self.total + r.sums
            self._results[self._next] = r.compact()
            self._next += 1

    def results(self) -> list[LogResult]:
        missing = [i for i, r in enumerate(self._results) if r is None]
        if missing:
            raise RuntimeError(f"{len(missing)} logs have no result")
        return [r for r in self._results if r is not None]


def pooled(results: Sequence[LogResult]) -> MetricSums | None:
    """The figures of all logs that succeeded, added up (every accumulator is a sum)."""
    sums = [r.sums for r in results if r.sums is not None]
    if not sums:
        return None
    total = sums[0]
    for more in sums[1:]:
        total = total + more
    return total


POOLED = "(pooled)"
ID_COLUMNS = ("log", "topic", "config", "kernel", "alpha", "beta", "sector_width_deg", "rank", "rank_by")
VALUE_COLUMNS = ("frames", *METRICS)

#: The column types of ``results.parquet`` (kinds of :func:`pcavoid.outputs.parquet.schema`).
RESULT_TYPES = (
    ("log", "string"),
    ("topic", "string"),
    ("config", "int32"),
    ("kernel", "dictionary"),
    ("alpha", "float64"),
    ("beta", "float64"),
    ("sector_width_deg", "float64"),
    ("rank", "int32"),
    ("rank_by", "dictionary"),
    ("frames", "int64"),
    *((m, "float64") for m in METRICS),
)


def result_rows(
    results: Sequence[LogResult],
    configs: Sequence[Config],
    order: Sequence[int],
    total: MetricSums | None = None,
    rank_by: str = DEFAULT_RANK,
) -> list[dict[str, object]]:
    """One row per configuration per swept log, then one pooled row per configuration.

    ``rank`` is the configuration's place in the pooled ranking ``order`` (1 = best) by the
    metric ``rank_by`` (named in every row); ``total`` the pooled sums (added up from
    ``results`` when not given).
    """
    rank = {c: i + 1 for i, c in enumerate(order)}
    rows: list[dict[str, object]] = []
    if total is None:
        total = pooled(results)
    blocks: list[tuple[str, str, Callable[[int], dict[str, float]]]] = [
        (r.log, r.topic, r.metric_values) for r in results if r.ok
    ]
    if total is not None:
        topics = ",".join(sorted({r.topic for r in results if r.ok}))
        blocks.append((POOLED, topics, total.values))
    for log, topic, values in blocks:
        for c, cfg in enumerate(configs):
            row: dict[str, object] = {
                "log": log,
                "topic": topic,
                "config": c,
                "kernel": cfg.kernel.label,
                "alpha": cfg.alpha,
                "beta": cfg.beta,
                "sector_width_deg": cfg.sector_width_deg,
                "rank": rank.get(c),
                "rank_by": rank_by,
            }
            row.update(values(c))
            row["frames"] = int(row["frames"])  # type: ignore[call-overload]
            rows.append(row)
    return rows
