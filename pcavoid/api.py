"""The Python API, for notebooks and scripts: a replay as a table, a sweep as a table.

::

    import pcavoid

    d = pcavoid.replay("sample_logs/corridor.mcap", kernels=["greedy", "gaussian"], alpha=[1, 2])
    d.to_pandas()            # one row per frame per configuration: the CSV's columns, typed
    d.frame(120, config=1)   # R, P and Q of frame 120 under configuration 1, and its decision
    d.arrays(config=1).q     # Q of every frame, shape (frames, sectors)

    s = pcavoid.sweep(["sample_logs/corridor.mcap"], kernels=["greedy", "gaussian"])
    s.to_pandas()            # results.csv's rows: per log and pooled, with the rank

The command line is a client of these two functions: ``pcavoid replay`` is :func:`replay` with
an ``output`` and ``keep=False``, ``pcavoid sweep`` is :func:`sweep` and then its folder.

A replay kept in memory holds its decisions (about 100 bytes per frame and configuration) and
each frame's sector ranges R (8 bytes per sector and frame, per sector width), never the scans;
P and Q are computed again when asked for, batch by batch, by the very operations the replay
decided with, so they are the arrays it decided on, bit for bit. For a log too large to keep,
give ``output=`` (``.parquet``, ``.csv``, ``.mcap``...) with ``keep=False``: it streams.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.engine import DEFAULT_MAX_CONFIGS, BatchResult, Config, Evaluator
from pcavoid.core.kernels import Kernel, parse_kernel
from pcavoid.core.sectors import SectorGrid
from pcavoid.errors import ConfigError
from pcavoid.frames.spec import DEFAULT_SOURCE, GridOptions, RunSpec, Source
from pcavoid.io.loglists import DEFAULT_MAX_LOGS
from pcavoid.text import listing

if TYPE_CHECKING:
    from pcavoid.core.robot import Controller, Robot
    from pcavoid.jobs.replay import ReplayOutcome
    from pcavoid.jobs.sweep import LogResult, SweepOutcome, SweepPlan
    from pcavoid.runs.tasks import Execution, Progress, TaskStore

__all__ = ["Decisions", "FrameArrays", "LogArrays", "PcavoidWarning", "replay", "sweep"]

FloatArray = NDArray[np.float64]
PathLike = str | os.PathLike[str]
#: What a grid list may be given as: one value or several.
Values = float | Sequence[float]


class PcavoidWarning(UserWarning):
    """Data a replay or a sweep lost (unreadable messages, chunks, skipped logs), or an oddity
    of the log: the lines the command line prints as ``warning:``."""


@dataclass(frozen=True)
class FrameArrays:
    """One frame under one configuration: the arrays its decision was made on.

    ``r`` is R in metres after the unknown-sector rule, ``known`` where a valid reading touched
    the sector, ``p`` eq. 1's P, ``q`` the smoothed and normalised Q (each shape (n,), sectors
    in ``centers_deg`` order: right to left). ``sector`` is ``None`` where no sector has any
    clearance (``heading_deg``, ``q_max``, ``margin`` are then NaN).
    """

    index: int  # the frame's place in the replay (0 = first frame of any topic)
    topic: str
    frame: int  # the topic's frame count from 0 (the table's ``frame``)
    time_ns: int
    stamp_ns: int
    config: Config
    centers_deg: FloatArray
    r: FloatArray
    known: NDArray[np.bool_]
    p: FloatArray
    q: FloatArray
    sector: int | None
    heading_deg: float
    q_max: float
    margin: float
    blocked: bool


@dataclass(frozen=True)
class LogArrays:
    """R, P and Q of every frame under one configuration, shape (frames, n) each, in replay order,
    with each frame's ``time_ns``, ``topic`` and chosen ``sector`` (-1: none)."""

    config: Config
    centers_deg: FloatArray
    time_ns: NDArray[np.int64]
    topic: list[str]
    r: FloatArray
    known: NDArray[np.bool_]
    p: FloatArray
    q: FloatArray
    sector: NDArray[np.intp]


@dataclass(frozen=True)
class _Kept:
    """What a kept replay holds of one batch: no scans, only what P and Q are made from."""

    start: int  # index of the batch's first frame in the replay
    topic: str
    frame: NDArray[np.int64]
    time_ns: NDArray[np.int64]
    stamp_ns: NDArray[np.int64]
    ranges: list[FloatArray]  # per width group, (F, n)
    known: list[NDArray[np.bool_]]
    goal: FloatArray | None
    sector: NDArray[np.intp]  # (C, F)
    heading: FloatArray
    q_max: FloatArray
    margin: FloatArray
    blocked: NDArray[np.bool_]

    def __len__(self) -> int:
        return len(self.time_ns)


@dataclass
class Decisions:
    """A replay's decisions: a table of one row per frame per configuration, and each frame's
    R, P and Q (:meth:`frame`, :meth:`arrays`).

    Attributes:
        path: the log replayed.
        run: the configurations and the settings they share.
        outcome: the replay's summary: per-topic figures, readings, losses (``outcome.problems``).
        rows_written: rows written to ``output``, when one was given.
        copied: messages of the log copied into an ``.mcap`` output (``with_source``).
    """

    path: Path
    run: RunSpec
    outcome: ReplayOutcome
    rows_written: int = 0
    copied: int = 0
    _kept: list[_Kept] = field(default_factory=list, repr=False)
    _batches: list[Any] = field(default_factory=list, repr=False)  # pyarrow RecordBatches
    _kept_rows: bool = field(default=True, repr=False)
    _evaluator: Evaluator | None = field(default=None, repr=False)
    _cache: tuple[int, int, FloatArray, FloatArray] | None = field(default=None, repr=False)

    @property
    def configs(self) -> tuple[Config, ...]:
        return tuple(self.run.configs)

    @property
    def labels(self) -> list[str]:
        """Each configuration's label (kernel, alpha, beta, sector width), by index."""
        return [c.label for c in self.run.configs]

    @property
    def frames(self) -> int:
        return self.outcome.frames

    @property
    def topics(self) -> list[str]:
        return list(self.outcome.topics)

    def __len__(self) -> int:
        """Rows of the table: frames x configurations."""
        return self.frames * len(self.run.configs) if self._kept_rows else 0

    def __repr__(self) -> str:
        return (
            f"Decisions({self.path.name}: {self.frames} frames x {len(self.run.configs)} configurations,"
            f" topics {', '.join(self.topics)})"
        )

    def to_arrow(self) -> Any:
        """The table as a ``pyarrow.Table``: the columns, types and rows of ``-o decisions.parquet``
        (null where the CSV leaves a cell empty; values at full precision)."""
        from pcavoid.outputs.parquet import DecisionColumns

        self._need_rows("to_arrow")
        return DecisionColumns(self.run.configs).table(self._batches)

    def to_pandas(self) -> Any:
        """The table as a ``pandas.DataFrame`` (pandas is optional: ``pip install pandas``);
        ``topic``, ``kernel`` and ``status`` are categoricals, nulls are NaN or ``<NA>``."""
        try:
            import pandas  # type: ignore[import-untyped, unused-ignore]  # noqa: F401
        except ImportError:
            raise ImportError("Decisions.to_pandas needs pandas: pip install pandas") from None
        return self.to_arrow().to_pandas()

    def frame(self, index: int, config: int = 0) -> FrameArrays:
        """Frame ``index`` of the replay (0 .. frames-1, every topic's frames in replay order;
        table row ``r`` is frame ``r // C`` under configuration ``r % C``) under configuration
        ``config``: R, P, Q and the decision."""
        self._need_rows("frame")
        cfg = self._config(config)
        if not -self.frames <= index < self.frames:
            raise IndexError(f"frame {index} is out of range: the replay has {self.frames} frames")
        index %= self.frames
        b = self._batch_of(index)
        kept = self._kept[b]
        row = index - kept.start
        gi, ai, ki = self._slots[config]
        p, q = self._group(b, gi)
        grid = self._grids[gi]
        sector = int(kept.sector[config, row])
        return FrameArrays(
            index=index,
            topic=kept.topic,
            frame=int(kept.frame[row]),
            time_ns=int(kept.time_ns[row]),
            stamp_ns=int(kept.stamp_ns[row]),
            config=cfg,
            centers_deg=np.degrees(grid.centers),
            r=kept.ranges[gi][row].copy(),
            known=kept.known[gi][row].copy(),
            p=p[ai, row].copy(),
            q=q[ki, ai, row].copy(),
            sector=None if sector < 0 else sector,
            heading_deg=float(np.degrees(kept.heading[config, row])),
            q_max=float(kept.q_max[config, row]),
            margin=float(kept.margin[config, row]),
            blocked=bool(kept.blocked[config, row]),
        )

    def arrays(self, config: int = 0) -> LogArrays:
        """R, P and Q of every frame under configuration ``config`` (frames x sectors each)."""
        self._need_rows("arrays")
        cfg = self._config(config)
        gi, ai, ki = self._slots[config]
        ps, qs = [], []
        for b in range(len(self._kept)):
            p, q = self._group(b, gi)
            ps.append(p[ai])
            qs.append(q[ki, ai])
        n = self._grids[gi].n
        kept = self._kept

        def joined(parts: Iterable[NDArray[Any]], shape: tuple[int, ...], dtype: Any) -> NDArray[Any]:
            parts = list(parts)
            return np.concatenate(parts) if parts else np.empty(shape, dtype=dtype)

        return LogArrays(
            config=cfg,
            centers_deg=np.degrees(self._grids[gi].centers),
            time_ns=joined((k.time_ns for k in kept), (0,), np.int64),
            topic=[k.topic for k in kept for _ in range(len(k))],
            r=joined((k.ranges[gi] for k in kept), (0, n), np.float64),
            known=joined((k.known[gi] for k in kept), (0, n), np.bool_),
            p=joined(ps, (0, n), np.float64),
            q=joined(qs, (0, n), np.float64),
            sector=joined((k.sector[config] for k in kept), (0,), np.intp),
        )

    # -- internals ---------------------------------------------------------------------------

    @property
    def _slots(self) -> list[tuple[int, int, int]]:
        return self._engine.slots

    @property
    def _grids(self) -> list[SectorGrid]:
        return self._engine.grids()

    @property
    def _engine(self) -> Evaluator:
        if self._evaluator is None:
            self._evaluator = Evaluator(self.run.configs, self.run.settings)
        return self._evaluator

    def _config(self, config: int) -> Config:
        if not 0 <= config < len(self.run.configs):
            raise IndexError(f"configuration {config} is out of range: the run has {len(self.run.configs)}")
        return self.run.configs[config]

    def _need_rows(self, what: str) -> None:
        if not self._kept_rows:
            raise ConfigError(f"{what}: this replay kept no rows (keep=False); replay with keep=True")

    def _batch_of(self, index: int) -> int:
        starts = [k.start for k in self._kept]
        return int(np.searchsorted(starts, index, side="right")) - 1

    def _group(self, b: int, gi: int) -> tuple[FloatArray, FloatArray]:
        """P and Q of width group ``gi`` on kept batch ``b`` (the last one asked for is cached)."""
        if self._cache is not None and self._cache[:2] == (b, gi):
            return self._cache[2], self._cache[3]
        kept = self._kept[b]
        p, q = self._engine.group_arrays(gi, kept.ranges[gi], kept.goal)
        self._cache = (b, gi, p, q)
        return p, q


class _Keeper:
    """The sink of a kept replay: each batch's rows, and what its P and Q are made from."""

    def __init__(self, configs: Sequence[Config]) -> None:
        from pcavoid.outputs.parquet import DecisionColumns

        self.columns = DecisionColumns(configs)
        self.kept: list[_Kept] = []
        self.batches: list[Any] = []
        self.frames = 0

    def __call__(self, result: BatchResult) -> None:
        b = result.batch
        self.kept.append(
            _Kept(
                start=self.frames,
                topic=b.topic,
                frame=np.asarray(b.frame, dtype=np.int64),
                time_ns=np.asarray(b.time_ns, dtype=np.int64),
                stamp_ns=np.asarray(b.stamp_ns, dtype=np.int64),
                ranges=list(result.ranges),
                known=list(result.known),
                goal=result.goal,
                sector=result.sector,
                heading=result.heading,
                q_max=result.q_max,
                margin=result.margin,
                blocked=result.blocked,
            )
        )
        self.batches.append(self.columns.record_batch(result))
        self.frames += len(b)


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
    from pcavoid.jobs.replay import Sink
    from pcavoid.jobs.replay import replay as run_replay

    run = _grid(grid, kernels, alpha, beta, sector_width).run(max_configs)
    log = Path(path)
    src = _source(source, topic)
    keeper = _Keeper(run.configs) if keep else None
    sinks: list[Sink] = [s for s in (keeper, on_batch) if s is not None]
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
    if execution is None:
        from pcavoid.runs.tasks import Execution

        execution = Execution(jobs=jobs, scheduler=scheduler, retries=retries)
    elif jobs != 1 or scheduler is not None:
        raise ConfigError("sweep: give either an execution or jobs and scheduler, not both")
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
