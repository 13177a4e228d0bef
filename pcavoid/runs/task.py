"""The records a sweep's or study's tasks are run with, below every back end that runs them
(:mod:`pcavoid.runs.tasks` here or in processes, :mod:`pcavoid.runs.dask_pool` on a cluster):
where they run (:class:`Execution`), a task that failed (:class:`TaskFailed`), the retry
wrapper that runs where the task runs (:class:`Retrying`), the counts a progress bar shows
(:class:`Progress`), and a plan's :func:`fingerprint`. They import nothing of pcavoid but its
base (errors, text), so that the back ends and the orchestrator need not import each other.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Final, Generic, TypeVar

from pcavoid.errors import ConfigError
from pcavoid.text import one_line

T = TypeVar("T")
R = TypeVar("R")

DEFAULT_RETRIES: Final = 2


#: A failed task's message is cut to this many characters.
MAX_MESSAGE: Final = 300


def task_error(err: BaseException) -> str:
    """``Type: message`` of an exception in one line, however many the message has (cut to
    :data:`MAX_MESSAGE` characters): :func:`pcavoid.text.one_line`, every line, typed."""
    return one_line(err, None, MAX_MESSAGE, typed=True)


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
                outcome = TaskFailed(task_error(err))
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
