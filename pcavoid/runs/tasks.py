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
any failure. The records the back ends share (:class:`Execution`, :class:`TaskFailed`,
:class:`Progress`, :class:`Retrying`) live below them, in :mod:`pcavoid.runs.task`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, TypeVar

from pcavoid.errors import ConfigError
from pcavoid.runs.store import STORE_FILE as STORE_FILE
from pcavoid.runs.store import TaskStore as TaskStore
from pcavoid.runs.task import DEFAULT_RETRIES as DEFAULT_RETRIES
from pcavoid.runs.task import Execution as Execution
from pcavoid.runs.task import Progress as Progress
from pcavoid.runs.task import Retrying as Retrying
from pcavoid.runs.task import TaskFailed as TaskFailed
from pcavoid.runs.task import fingerprint as fingerprint

if TYPE_CHECKING:
    from pcavoid.runs.codec import ResultCodec

T = TypeVar("T")
R = TypeVar("R")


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
    codec: ResultCodec[R] | None = None,
) -> Progress:
    """Run ``work`` on every item as ``execution`` says, each retried; ``on_result(index, result)``
    as each completes (a :class:`TaskFailed` for one that failed every time).

    With a ``store`` (and a key per item), results saved by an earlier run are passed on first
    (each read by the job's ``codec``, :class:`pcavoid.runs.codec.ResultCodec`, which checks it
    is one of this plan's; one that is not runs again), and each new one that did not fail is
    saved as it completes. ``progress`` is called after each change. Returns the final counts.
    """
    if store is not None and (keys is None or len(keys) != len(items) or codec is None):
        raise ValueError("a task store needs one key per item and the results' codec")
    state = Progress(total=len(items))
    todo: list[tuple[int, T]] = []
    saved = store.keys_on_disk() if store is not None else set()
    for i, item in enumerate(items):
        kept = (
            store.load(keys[i], codec)
            if store is not None and keys is not None and codec is not None and keys[i] in saved
            else None
        )
        if kept is None:
            todo.append((i, item))
            continue
        state.done += 1
        state.resumed += 1
        on_result(i, kept)
    if progress is not None:
        progress(state)
    task = Retrying(work, execution.retries, failed)

    def finished(i: int, result: R | TaskFailed) -> None:
        if isinstance(result, TaskFailed) and result.refused:
            raise ConfigError(result.message)
        if isinstance(result, TaskFailed) or (failed is not None and failed(result) is not None):
            state.failed += 1
        else:
            state.done += 1
            if store is not None and keys is not None and codec is not None:
                store.save(keys[i], result, codec)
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
