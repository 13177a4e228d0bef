"""Tasks on a Dask cluster: a running scheduler (``tcp://host:8786``) or a ``LocalCluster``.

Dask is an optional extra (``pip install "pcavoid[dask]"``): this module imports ``dask`` and
``distributed`` inside its functions only, so ``import pcavoid`` and the command line never load
them unless a scheduler is asked for.

:class:`DaskPool` connects (or starts a ``LocalCluster`` of single-threaded worker processes),
refuses workers whose pcavoid is not the client's, and runs one picklable work function over
many items, a bounded number in flight, yielding each result as it completes. A task that raises
is retried by the scheduler, then yields :class:`TaskFailed`; so does a task whose workers keep
dying (``KilledWorker``). Workers read logs from paths, so only the items and the fixed-size
results travel.

A process-based ``LocalCluster`` starts its workers with ``spawn``: a script that uses
``local:N`` needs the ``if __name__ == "__main__":`` guard (the ``pcavoid`` command has it).
"""

from __future__ import annotations

import functools
import itertools
import logging
import math
import re
import time
import types
import uuid
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Final, TypeVar

from pcavoid.errors import ConfigError
from pcavoid.runs.dask_connect import (
    CONNECT_TIMEOUT_S,
    ClusterError,
    check_scheduler,
    quiet_dask_logs,
    read_scheduler_file,
)
from pcavoid.runs.processes import max_useful_workers
from pcavoid.runs.task import TaskFailed, task_error
from pcavoid.signals import starting_workers, worker_init
from pcavoid.text import clip

if TYPE_CHECKING:
    from distributed import Client, Future, LocalCluster

T = TypeVar("T")
R = TypeVar("R")

#: Tasks kept in flight per worker thread (more are submitted as these finish).
IN_FLIGHT_PER_WORKER: Final = 3
#: In flight at least this many, even with no worker yet (tasks wait at the scheduler for one).
MIN_IN_FLIGHT: Final = 4
#: Seconds between two questions to the scheduler of what runs (for the progress line).
RUNNING_EVERY_S: Final = 0.5
#: Seconds to wait for the client and a started cluster to close.
CLOSE_TIMEOUT_S: Final = 5.0
#: Dask's settings for the workers of ``local:N``. Dask sets ``MALLOC_TRIM_THRESHOLD_`` for every
#: worker it spawns, which turns off glibc's adaptive mmap threshold: every large numpy temporary
#: is then mapped and unmapped again, and a sweep's workers spent a third of their time in the
#: kernel (sys 5.2 to 6.1 s against 1.9 to 2.3 s for 200 logs; docs/decisions.md). A nanny
#: copies the environment it spawns with when it is made, so this one is set around the start.
LOCAL_SPAWN_CONFIG: Final[dict[str, Any]] = {
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,  # None: not set
}
#: Settings each nanny hands to its worker, restarts too (the statistical profiler samples each
#: worker's stack every 10 ms). Given per nanny: a nanny's copy of the global settings is
#: shallow, so a setting of a ``dask.config.set`` block is undone for workers started later.
LOCAL_WORKER_CONFIG: Final[dict[str, Any]] = {"distributed.worker.profile.enabled": False}
#: The packages whose versions must agree between the client and the workers: pcavoid runs the
#: tasks; the others carry them (a task pickled by one cloudpickle or Python is read by another).
CHECKED: Final = ("pcavoid", "python", "dask", "distributed", "cloudpickle")
INSTALL_HINT: Final = (
    "install the same pcavoid on every worker (Dask's documentation: workers need the packages the tasks use)"
)

_LOCAL: Final = re.compile(r"local:(.*)", re.DOTALL)


@dataclass(frozen=True)
class _Local:
    workers: int  # to start: ``requested``, lowered to what this machine can use
    requested: int = 0  # N of ``local:N`` (10**18 for any larger)


def parse_address(address: str) -> _Local | str:
    """``local:N`` as the number of workers to start (N, but at most
    :func:`pcavoid.runs.processes.max_useful_workers`, 4 per CPU); any other address as given (stripped).

    Raises:
        ConfigError: an empty address, or ``local:`` not followed by a positive integer.
    """
    text = address.strip()
    if not text:
        raise ConfigError("--scheduler: give an address (tcp://host:8786) or local:N")
    m = _LOCAL.fullmatch(text)
    if m is None:
        return text
    n = m.group(1).strip()
    digits = n.lstrip("0")
    if not (n.isascii() and n.isdigit() and digits):
        raise ConfigError(f"--scheduler {clip(text, 60)}: N must be a positive integer")
    requested = int(digits) if len(digits) <= 18 else 10**18  # never a 10^20-worker cluster
    return _Local(min(requested, max_useful_workers()), requested)


def _probe() -> dict[str, str]:
    """A worker's versions of :data:`CHECKED` ("missing: why" for pcavoid when it cannot be
    imported). Sent by value (see :data:`_PROBE`), so that it runs on a worker without pcavoid."""
    import importlib
    import importlib.metadata
    import sys

    out = {"python": "%d.%d" % sys.version_info[:2]}  # noqa: UP031
    try:
        out["pcavoid"] = str(importlib.import_module("pcavoid").__version__)
    except Exception as err:
        out["pcavoid"] = f"missing ({type(err).__name__}: {err})"
    for name in ("dask", "distributed", "cloudpickle"):
        try:
            out[name] = importlib.metadata.version(name)
        except Exception:
            out[name] = "missing"
    return out


#: :func:`_probe` as a function of no module: cloudpickle sends such a function by value.
_PROBE: Final = types.FunctionType(_probe.__code__, {"__builtins__": __builtins__}, "_probe")


def _serves_dashboard() -> bool:
    """On the scheduler: whether it serves the dashboard's pages. Its HTTP server runs either way
    (``/health``); the pages are connected, importing this module, only with the dashboard on
    (``dask scheduler --no-dashboard``, or no bokeh, leaves them out). Sent by value."""
    import sys

    return "distributed.dashboard.scheduler" in sys.modules


_SERVES_DASHBOARD: Final = types.FunctionType(
    _serves_dashboard.__code__, {"__builtins__": __builtins__}, "_serves_dashboard"
)


def check_versions(mine: dict[str, str], workers: dict[str, Any], scheduler: Any = None) -> None:
    """Refuse the scheduler or the first worker whose :data:`CHECKED` versions differ from ``mine``.

    ``workers`` maps each worker's address to its :func:`_probe` (or the exception it raised);
    ``scheduler`` is the scheduler's (it unpickles the tasks, so it imports pcavoid too), or None.
    """
    found = {f"worker {addr}": workers[addr] for addr in sorted(workers)}
    if scheduler is not None:
        found = {"the scheduler": scheduler, **found}
    for who, theirs in found.items():
        if isinstance(theirs, BaseException):
            raise ClusterError(f"{who} could not report its pcavoid version ({_task_error(theirs)})")
        for name in CHECKED:
            if theirs.get(name) != mine[name]:
                hint = INSTALL_HINT if name == "pcavoid" else f"install the same {name} on every worker"
                if who == "the scheduler":
                    hint = hint.replace("every worker", "the scheduler and every worker")
                have = f"{who} has {name} {theirs.get(name, 'missing')}"
                raise ClusterError(f"{have}, this machine has {name} {mine[name]}: {hint}")


def dask_setup(worker: object) -> None:
    """A ``LocalCluster`` worker's preload: Ctrl-C and a hang-up reach the whole process group,
    and this process alone handles them (it closes the cluster); SIGTERM ends a worker at once
    (:func:`pcavoid.signals.worker_init`). Without it, every worker prints a traceback on Ctrl-C."""
    worker_init()


def _task_error(err: BaseException) -> str:
    """:func:`pcavoid.runs.task.task_error`, and what a ``KilledWorker`` means."""
    from distributed.scheduler import KilledWorker

    if isinstance(err, KilledWorker):
        last = getattr(err.last_worker, "address", err.last_worker)
        return (
            f"KilledWorker: the worker running it died {err.allowed_failures + 1} times (last {last});"
            " see the worker logs"
        )
    return task_error(err)


def _name_of(work: Callable[..., Any]) -> str:
    """The task's name in the dashboard: the function's, through partials."""
    while isinstance(work, functools.partial):
        work = work.func
    name = getattr(work, "__name__", "task")
    return re.sub(r"[^A-Za-z0-9_]", "_", name) or "task"


class DaskPool:
    """Context manager: connect to a scheduler or start a ``LocalCluster``; check versions; run tasks.

    Args:
        address: ``tcp://host:port`` (or any address ``distributed.Client`` takes: ``tls://...``,
            a bare ``host:port``), a scheduler file (``*.json``, as ``dask scheduler
            --scheduler-file`` writes; :func:`read_scheduler_file`), or ``local:N`` for a
            ``LocalCluster`` of N
            single-threaded worker processes (its dashboard on a free port when bokeh is
            installed).
        retries: times a task that raises is run again before it yields :class:`TaskFailed`.
        connect_timeout: seconds to wait for the scheduler.
        dashboard: for ``local:N``, serve Dask's dashboard (importing bokeh and starting it took
            about 0.9 s here); a running scheduler serves its own, or none.

    Raises (on entering):
        ConfigError: the address is not usable (``local:x``, an unknown scheme, a scheduler file
            that is not one).
        ClusterError: the scheduler does not answer within ``connect_timeout`` (to accept the
            connection, then to answer: :func:`check_scheduler`), the server there is not a Dask
            scheduler, or a worker's pcavoid (or Python, dask, distributed, cloudpickle) is not
            this machine's.
    """

    def __init__(
        self,
        address: str,
        *,
        retries: int = 2,
        connect_timeout: float = CONNECT_TIMEOUT_S,
        dashboard: bool = True,
    ) -> None:
        if retries < 0:
            raise ConfigError(f"--retries must be >= 0, got {retries}")
        self.address = address.strip()
        self.dashboard_wanted = dashboard
        self.retries = retries
        self.connect_timeout = connect_timeout
        self._target = parse_address(address)
        self._client: Client | None = None
        self._cluster: LocalCluster | None = None
        self._pending: dict[str, Future] = {}  # key -> future: submitted, not yet yielded
        self._workers = 0
        self._threads: dict[str, int] = {}
        self._workers_at = 0.0
        self._dashboard: str | None = None
        self._running, self._running_at = 0, -math.inf

    # -- connecting -------------------------------------------------------------------------
    def __enter__(self) -> DaskPool:
        try:
            self._connect()
            self.check_versions()
            self._dashboard = self._find_dashboard()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, kind: type[BaseException] | None, *exc: object) -> None:
        if kind is not None:  # Ctrl-C or an error: what Dask logs of its cut connections is noise
            quiet_dask_logs()
        self.close()

    def _connect(self) -> None:
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise ConfigError(f"--scheduler {self.address} needs Dask: pip install 'pcavoid[dask]'") from None
        if isinstance(self._target, _Local):
            try:
                # Signals wait while the workers start; the cluster's event-loop thread, started
                # here, keeps them blocked, so they reach the main thread alone, and the worker
                # processes it spawns (restarts too) unblock them in dask_setup.
                import dask

                with starting_workers(), dask.config.set(LOCAL_SPAWN_CONFIG):
                    self._cluster = LocalCluster(
                        n_workers=self._target.workers,
                        threads_per_worker=1,
                        processes=True,
                        # a free port (its HTTP server starts even without bokeh), or none
                        dashboard_address=":0" if self.dashboard_wanted else None,
                        silence_logs=logging.ERROR,
                        preload=[__name__],  # dask_setup: Ctrl-C is for this process, not the workers
                        config=LOCAL_WORKER_CONFIG,
                    )
            except Exception as err:
                raise ClusterError(
                    f"--scheduler {self.address}: the local cluster did not start ({_task_error(err)});"
                    ' a script needs the `if __name__ == "__main__":` guard'
                ) from None
            self._client = Client(self._cluster, timeout=self.connect_timeout)
            return
        from distributed.security import Security

        address, where = self._target, f"--scheduler {self.address}"
        if address.endswith(".json"):  # a scheduler file: its address
            address = read_scheduler_file(address)
            where = f"{where} (address {address})"
        # Dask's connect waits for a server's first answer without a timeout: ask first, bounded.
        check_scheduler(address, where, self.connect_timeout, Security().get_connection_args("client"))
        try:
            self._client = Client(address, timeout=self.connect_timeout)
        except OSError as err:
            raise ClusterError(
                f"{where}: no scheduler answered within {self.connect_timeout:g} s ({_task_error(err)})"
            ) from None
        except Exception as err:  # it answered check_scheduler, then not the client
            raise ClusterError(f"{where}: the scheduler refused the client ({_task_error(err)})") from None

    @property
    def client(self) -> Client:
        """The connected ``distributed.Client`` (inside the ``with`` block)."""
        if self._client is None:
            raise RuntimeError("DaskPool is not connected: use it in a `with` block")
        return self._client

    def check_versions(self) -> None:
        """Refuse a worker whose pcavoid (or Python, dask, distributed, cloudpickle) is not this
        machine's, nor the scheduler's, which unpickles the tasks (:func:`check_versions`).
        Workers that join later are not checked."""
        client = self.client
        try:
            scheduler = client.run_on_scheduler(_PROBE)
        except Exception as err:
            scheduler = err
        check_versions(_probe(), client.run(_PROBE, on_error="return"), scheduler)

    def close(self) -> None:
        """Cancel the tasks still in flight; close the client and any cluster started here."""
        client, cluster, self._client, self._cluster = self._client, self._cluster, None, None
        pending, self._pending = list(self._pending.values()), {}
        try:
            if client is not None:
                if pending:
                    client.cancel(pending, force=True)
                client.close(timeout=CLOSE_TIMEOUT_S)
        finally:
            if cluster is not None:
                cluster.close(timeout=CLOSE_TIMEOUT_S)

    # -- state ------------------------------------------------------------------------------
    @property
    def dashboard(self) -> str | None:
        """The dashboard's address, when the scheduler serves one (it has bokeh installed)."""
        return self._dashboard

    def _find_dashboard(self) -> str | None:
        if self._cluster is not None and not self.dashboard_wanted:
            return None  # started here without one (its scheduler, in this process, can't tell)
        client = self.client
        if "dashboard" not in client.scheduler_info(n_workers=0).get("services", {}):
            return None
        if not client.run_on_scheduler(_SERVES_DASHBOARD):
            return None  # the scheduler's HTTP server, without the dashboard's pages
        link = client.dashboard_link
        return str(link) if link else None

    @property
    def workers(self) -> int:
        """Worker threads in the cluster now (a single-threaded worker counts 1)."""
        self._threads = self.client.nthreads()
        self._workers = sum(self._threads.values())
        self._workers_at = time.monotonic()
        return self._workers

    def in_flight(self) -> int:
        """Tasks submitted and not yet yielded (running, or waiting at the scheduler)."""
        return len(self._pending)

    def running(self) -> int:
        """Tasks of this pool that the scheduler has on a worker now (asked at most every
        :data:`RUNNING_EVERY_S`: the question is a round trip to the scheduler)."""
        if not self._pending:
            return 0
        now = time.monotonic()
        if now - self._running_at >= RUNNING_EVERY_S:
            processing = self.client.processing()  # a worker holds up to ~1.1 tasks per thread
            self._running = sum(
                min(len(keys), self._threads.get(w, 1), sum(k in self._pending for k in keys))
                for w, keys in processing.items()
            )
            self._running_at = now
        return min(self._running, len(self._pending))

    def _limit(self) -> int:
        if time.monotonic() - self._workers_at > 1.0:  # workers come and go: look again each second
            _ = self.workers
        return max(MIN_IN_FLIGHT, IN_FLIGHT_PER_WORKER * self._workers)

    # -- running ----------------------------------------------------------------------------
    def map_unordered(
        self, work: Callable[[T], R], items: Iterable[tuple[int, T]]
    ) -> Iterator[tuple[int, R | TaskFailed]]:
        """``work(item)`` of every ``(index, item)``, yielded as ``(index, result)`` in the order
        they complete; a task that still raises after :attr:`retries` retries yields
        :class:`TaskFailed`, and so does one whose workers kept dying. ``work`` must be
        picklable (a module-level function or a :func:`functools.partial` of one); indices must
        be distinct. At most about :data:`IN_FLIGHT_PER_WORKER` tasks per worker are in flight;
        ``items`` is read as they are submitted, and each result is released as it is yielded.

        Raises:
            ClusterError: the scheduler lost the tasks (the connection to it was lost).
        """
        from distributed import as_completed

        client = self.client
        name, token = _name_of(work), uuid.uuid4().hex[:8]
        source = iter(items)
        done = as_completed(with_results=True, raise_errors=False)  # results fetched as they finish
        index_of: dict[str, int] = {}
        mine: set[str] = set()

        def submit_more() -> None:
            limit = self._limit()
            room = limit - len(self._pending)
            if mine and room < limit // 2:
                return  # topped up in batches: one message to the scheduler for several tasks
            room = max(room, 0 if mine else 1)  # another call's tasks fill the window: one of ours
            batch = list(itertools.islice(source, room))
            if not batch:
                return
            keys = [f"{name}-{index}-{token}" for index, _ in batch]
            for (index, _), key in zip(batch, keys, strict=True):
                if key in index_of:
                    raise ValueError(f"index {index} is given twice")
                index_of[key] = index
            futures = client.map(work, [item for _, item in batch], key=keys, retries=self.retries)
            for key, future in zip(keys, futures, strict=True):
                self._pending[key] = future
                mine.add(key)
                done.add(future)

        try:
            submit_more()
            for future, value in done:
                key = str(future.key)
                index = index_of.pop(key)
                result: R | TaskFailed
                if future.status == "finished":
                    result = value
                elif future.status == "error":
                    result = TaskFailed(_task_error(value[1] if isinstance(value, tuple) else value))
                else:
                    raise ClusterError(f"--scheduler {self.address}: the scheduler lost task {key}")
                future.release()
                del self._pending[key]
                mine.discard(key)
                submit_more()
                yield index, result
        finally:
            left = [self._pending.pop(k) for k in mine if k in self._pending]
            if left and self._client is not None:
                self._client.cancel(left, force=True)
