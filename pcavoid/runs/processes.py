"""Work items in parallel worker processes, stopped at once on Ctrl-C, SIGTERM or an error."""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import TYPE_CHECKING, TypeVar

from pcavoid.signals import deferred, starting_workers, worker_init

if TYPE_CHECKING:
    from pcavoid.runs.task import Progress

T = TypeVar("T")
R = TypeVar("R")
#: Tasks in flight per worker process (the rest wait here, not in the pool's queue).
IN_FLIGHT_PER_JOB = 2
#: Worker processes per CPU at most: the tasks are CPU-bound, so more only cost memory (each
#: worker imports numpy and the readers: about 70 MB) and start-up time.
JOBS_PER_CPU = 4


def cpu_count() -> int:
    """The CPUs this process may run on (its affinity mask; ``os.cpu_count()`` elsewhere)."""
    affinity = getattr(os, "sched_getaffinity", None)
    if affinity is not None:
        with contextlib.suppress(OSError):
            return max(1, len(affinity(0)))
    return max(1, os.cpu_count() or 1)


def max_useful_workers() -> int:
    """:data:`JOBS_PER_CPU` x the CPU count: the most workers pcavoid starts on this machine."""
    return JOBS_PER_CPU * cpu_count()


def useful_workers(requested: int, tasks: int) -> int:
    """The workers worth starting for ``tasks`` tasks when ``requested`` are asked for: no more
    than the tasks, nor than :func:`max_useful_workers`; at least 1."""
    return max(1, min(requested, tasks, max_useful_workers()))


def lowered(requested: int, tasks: int, what: str) -> tuple[int, str | None]:
    """The workers to start for ``tasks`` ``what`` (``"logs"``, ``"worlds"``) when ``requested``
    are asked for (:func:`useful_workers`) and, when that is fewer, why, for the one note that
    says so: ``2 logs`` or ``at most 4 workers per CPU: 8 on this machine``."""
    used = useful_workers(requested, tasks)
    if used >= requested:
        return used, None
    if used == max(1, tasks):
        return used, f"{tasks:,} {what if tasks != 1 else what.rstrip('s')}"
    return used, f"at most {JOBS_PER_CPU} workers per CPU: {used} on this machine"


def run_parallel(
    work: Callable[[T], R], items: Sequence[T], jobs: int, on_done: Callable[[R], None] | None = None
) -> list[R]:
    """``work`` of every item, ``jobs`` at a time in separate processes (in this process when
    ``jobs`` is 1 or there is one item); results in the items' order, ``on_done`` called on
    each as it is taken, in that order. ``work`` must be picklable (a module-level function or
    a :func:`functools.partial` of one)."""
    results: list[R] = []
    jobs = useful_workers(jobs, len(items))
    if jobs <= 1 or len(items) <= 1:
        for item in items:
            results.append(work(item))
            if on_done:
                on_done(results[-1])
        return results
    pool = ProcessPoolExecutor(max_workers=jobs, initializer=worker_init)
    try:
        with starting_workers():  # the workers start here: signals wait for worker_init
            ordered = pool.map(work, items)
        for r in ordered:
            if on_done:
                on_done(r)
            results.append(r)
    except BaseException:
        # Ctrl-C, SIGTERM, an error: stop the workers now, not after the items they are on.
        with deferred():
            _stop_workers(pool)
        raise
    pool.shutdown()
    return results


def iter_parallel(
    work: Callable[[T], R], items: Sequence[tuple[int, T]], jobs: int, progress: Progress | None = None
) -> Iterator[tuple[int, R]]:
    """``(index, work(item))`` for every ``(index, item)``, ``jobs`` at a time in separate
    processes, as each completes; at most :data:`IN_FLIGHT_PER_JOB` x ``jobs`` submitted at a
    time (memory stays flat over any number of items). ``progress.running`` follows. Ctrl-C,
    SIGTERM or an error stops the workers at once. No more workers start than there are items,
    nor than :func:`max_useful_workers`."""
    jobs = useful_workers(jobs, len(items))
    pool = ProcessPoolExecutor(max_workers=jobs, initializer=worker_init)
    pending: dict[Future[R], int] = {}
    queue = iter(items)
    try:
        with starting_workers():  # the workers start here: signals wait for worker_init
            for index, item in queue:
                pending[pool.submit(work, item)] = index
                if len(pending) >= IN_FLIGHT_PER_JOB * jobs:
                    break
        while pending:
            if progress is not None:
                progress.running = min(len(pending), jobs)
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                index = pending.pop(future)
                for next_index, item in queue:
                    pending[pool.submit(work, item)] = next_index
                    break
                yield index, future.result()
    except BaseException:
        with deferred():
            _stop_workers(pool)
        raise
    if progress is not None:
        progress.running = 0
    pool.shutdown()


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """Terminate the pool's worker processes and wait for them (a second or less)."""
    terminate = getattr(pool, "terminate_workers", None)  # Python 3.14
    if terminate is not None:
        terminate()
        return
    processes = list((getattr(pool, "_processes", None) or {}).values())
    manager = getattr(pool, "_executor_manager_thread", None)
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        with contextlib.suppress(Exception):
            proc.terminate()
    end = time.monotonic() + 2
    for proc in processes:
        proc.join(timeout=max(0.0, end - time.monotonic()))
        if proc.is_alive():
            proc.kill()  # SIGTERM ends a worker at once; this is the last resort
            proc.join(timeout=2)
    if manager is not None:
        # It sees the workers gone and closes its pipes; waiting for it here keeps Python's
        # exit from writing to a pipe it is closing (a traceback on stderr, in Python 3.11).
        manager.join(timeout=2)
