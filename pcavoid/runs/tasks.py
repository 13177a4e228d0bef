"""Tasks of a sweep or a study: run here, in worker processes or on a Dask cluster; retried;
each finished one saved, so that an interrupted command resumes (``--resume``).

A command hands :func:`run_tasks` a picklable ``work`` function, its items, and a key per item
(what the item is: a log's path, size and modification time; a world's name and index). Each
result is passed to ``on_result`` as it completes (in completion order; the callers reduce in
the items' order, so the figures are the serial ones) and saved in the :class:`TaskStore`, a
hidden folder of the command's output folder (``.pcavoid-work``) tied to the run's plan by a
fingerprint, as data only (:mod:`pcavoid.runs.codec`; nothing in a results folder can run code).
``--resume`` takes the saved results and runs only the rest; a finished command removes the
store. One run at a time writes into an output folder (:mod:`pcavoid.runs.lock`).

Retries happen where the task runs (:class:`Retrying`): a task that raises, or whose result
says it failed (a log that could not be read: shared storage has hiccups), is run again up to
``retries`` times. A worker that dies is Dask's to reschedule; one that keeps dying, or a task
that fails every time, ends as a :class:`TaskFailed`, which the callers record as they record
any failure.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Final, Generic, TypeVar

from pcavoid.errors import ConfigError
from pcavoid.runs.store import STORE_FILE as STORE_FILE
from pcavoid.runs.store import TaskStore as TaskStore

if TYPE_CHECKING:
    from pcavoid.runs.codec import Expect

T = TypeVar("T")
R = TypeVar("R")

DEFAULT_RETRIES: Final = 2


#: A failed task's message is cut to this many characters.
MAX_MESSAGE: Final = 300


def one_line(err: BaseException) -> str:
    """``Type: message`` of an exception in one line, however many the message has (cut to
    :data:`MAX_MESSAGE` characters)."""
    text = " ".join(str(err).split())
    if len(text) > MAX_MESSAGE:
        text = text[: MAX_MESSAGE - 3] + "..."
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


@dataclass(frozen=True)
class TaskFailed:
    """A task that failed after its retries (or whose workers kept dying): why, in one line.
    ``refused``: the task found its input bad (a :class:`ConfigError`, e.g. a world whose start
    touches an obstacle): the command stops with that error, as it would run serially."""

    message: str
    refused: bool = False


@dataclass(frozen=True)
class Retrying(Generic[T, R]):
    """``work(item)``, run again up to ``retries`` times while it raises or ``failed(result)``
    names a failure; the last failing result (or a :class:`TaskFailed` for an exception) is
    returned. Picklable when ``work`` and ``failed`` are (module-level functions, partials)."""

    work: Callable[[T], R]
    retries: int = DEFAULT_RETRIES
    failed: Callable[[R], str | None] | None = None

    def __call__(self, item: T) -> R | TaskFailed:
        outcome: R | TaskFailed = TaskFailed("not run")
        for _attempt in range(self.retries + 1):
            try:
                outcome = self.work(item)
            except ConfigError as err:  # bad input: not retried, the command's own error
                return TaskFailed(str(err), refused=True)
            except Exception as err:  # a task's failure: recorded, not the command's
                outcome = TaskFailed(one_line(err))
                continue
            if self.failed is None or self.failed(outcome) is None:
                return outcome
        return outcome


@dataclass(frozen=True)
class Execution:
    """Where tasks run: ``jobs`` processes of this machine (1: in this process), or the Dask
    scheduler at ``scheduler`` (``tcp://host:8786``, ``local:N``, with its dashboard when
    ``dashboard``); each retried ``retries`` times."""

    jobs: int = 1
    scheduler: str | None = None
    retries: int = DEFAULT_RETRIES
    #: ``local:N``: serve Dask's dashboard (about 0.9 s more to start)
    dashboard: bool = True

    def __post_init__(self) -> None:
        if self.jobs < 1:
            raise ConfigError(f"jobs must be at least 1, got {self.jobs}")
        if self.retries < 0:
            raise ConfigError(f"--retries must be 0 or more, got {self.retries}")
        if self.scheduler is not None and self.jobs != 1:
            raise ConfigError("give --jobs or --scheduler, not both (the scheduler's workers are the jobs)")


@dataclass
class Progress:
    """What the tasks are doing, for a progress bar: counts so far."""

    total: int
    done: int = 0
    failed: int = 0
    resumed: int = 0
    running: int = 0
    started: float = field(default_factory=time.monotonic)
    dashboard: str | None = None

    @property
    def finished(self) -> int:
        return self.done + self.failed

    def eta_s(self) -> float | None:
        """Seconds left at the rate of the tasks run so far (resumed ones are not counted)."""
        ran = self.finished - self.resumed
        if ran <= 0:
            return None
        rate = (time.monotonic() - self.started) / ran
        return rate * (self.total - self.finished)

    def line(self) -> str:
        eta = self.eta_s()
        left = "" if eta is None else f", about {_duration(eta)} left"
        failed = f", {self.failed} failed" if self.failed else ""
        resumed = f" ({self.resumed} resumed)" if self.resumed else ""
        return f"{self.done} done{resumed}{failed}, {self.running} running{left}"


def _duration(seconds: float) -> str:
    s = round(seconds)
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


def fingerprint(*parts: object) -> str:
    """The identity of a run's plan: what makes its results what they are (not where they run)."""
    return hashlib.sha256(repr(parts).encode()).hexdigest()


def run_tasks(
    work: Callable[[T], R],
    items: Sequence[T],
    execution: Execution,
    on_result: Callable[[int, R | TaskFailed], None],
    *,
    failed: Callable[[R], str | None] | None = None,
    store: TaskStore | None = None,
    keys: Sequence[str] | None = None,
    progress: Callable[[Progress], None] | None = None,
    expect: Expect | None = None,
) -> Progress:
    """Run ``work`` on every item as ``execution`` says, each retried; ``on_result(index, result)``
    as each completes (a :class:`TaskFailed` for one that failed every time).

    With a ``store`` (and a key per item), results saved by an earlier run are passed on first
    (each checked to be what ``expect`` says: :class:`pcavoid.runs.codec.Expect`; one that is
    not runs again), and each new one that did not fail is saved as it completes. ``progress`` is called after
    each change. Returns the final counts.
    """
    if store is not None and (keys is None or len(keys) != len(items)):
        raise ValueError("a task store needs one key per item")
    state = Progress(total=len(items))
    todo: list[tuple[int, T]] = []
    saved = store.keys_on_disk() if store is not None else set()
    for i, item in enumerate(items):
        result = (
            store.load(keys[i], expect)
            if store is not None and keys is not None and keys[i] in saved
            else None
        )
        if result is None:
            todo.append((i, item))
            continue
        state.done += 1
        state.resumed += 1
        on_result(i, result)
    if progress is not None:
        progress(state)
    task = Retrying(work, execution.retries, failed)

    def finished(i: int, result: R | TaskFailed) -> None:
        if isinstance(result, TaskFailed) and result.refused:
            raise ConfigError(result.message)
        bad = isinstance(result, TaskFailed) or (failed is not None and failed(result) is not None)
        if bad:
            state.failed += 1
        else:
            state.done += 1
            if store is not None and keys is not None:
                store.save(keys[i], result)
        on_result(i, result)

    if execution.scheduler is not None:
        from pcavoid.runs.dask_pool import DaskPool

        pool = DaskPool(execution.scheduler, retries=0, dashboard=execution.dashboard)  # retried in the task
        with pool:
            state.dashboard = pool.dashboard
            for i, result in pool.map_unordered(task, todo):
                state.running = pool.running()
                finished(i, result)
                if progress is not None:
                    progress(state)
        return state
    for i, result in _local(task, todo, execution.jobs, state):
        finished(i, result)
        if progress is not None:
            progress(state)
    return state


def _local(
    task: Callable[[T], R | TaskFailed], todo: Sequence[tuple[int, T]], jobs: int, state: Progress
) -> Iterator[tuple[int, R | TaskFailed]]:
    """Here (``jobs`` 1, or one task), or in a pool of ``jobs`` processes, in completion order."""
    if jobs <= 1 or len(todo) <= 1:
        for i, item in todo:
            state.running = 1
            yield i, task(item)
        state.running = 0
        return
    from pcavoid.runs.processes import iter_parallel

    for i, result in iter_parallel(task, todo, jobs, state):
        yield i, result
