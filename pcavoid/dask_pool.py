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

import asyncio
import contextlib
import functools
import itertools
import json
import logging
import math
import os
import re
import stat
import struct
import threading
import time
import types
import uuid
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final, TypeVar

from pcavoid.errors import ConfigError, PcavoidError
from pcavoid.signals import starting_workers, worker_init
from pcavoid.tasks import TaskFailed, one_line
from pcavoid.text import clip
from pcavoid.workers import max_useful_workers

if TYPE_CHECKING:
    from distributed import Client, Future, LocalCluster

T = TypeVar("T")
R = TypeVar("R")

#: Seconds to wait for a scheduler before giving up on it: to accept the connection, then again
#: for its first answer (:func:`check_scheduler`).
CONNECT_TIMEOUT_S: Final = 10.0
#: A Dask server's first message (its handshake) is about 200 bytes; a first frame declaring more
#: than this is not Dask's protocol (an HTTP server's ``HTTP/1.1`` reads as 3.5e18 bytes).
HANDSHAKE_MAX_BYTES: Final = 1 << 16
#: A scheduler file (``dask scheduler --scheduler-file``) is its identity, about 1 KB.
SCHEDULER_FILE_MAX_BYTES: Final = 1 << 20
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


class ClusterError(PcavoidError):
    """The scheduler cannot be reached, or its workers cannot run pcavoid's tasks."""


@dataclass(frozen=True)
class _Local:
    workers: int  # to start: ``requested``, lowered to what this machine can use
    requested: int = 0  # N of ``local:N`` (10**18 for any larger)


def parse_address(address: str) -> _Local | str:
    """``local:N`` as the number of workers to start (N, but at most
    :func:`pcavoid.workers.max_useful_workers`, 4 per CPU); any other address as given (stripped).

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


def read_scheduler_file(path: str | Path) -> str:
    """The ``address`` that a scheduler file (``dask scheduler --scheduler-file``) holds.

    Raises:
        ConfigError: not a regular file, larger than :data:`SCHEDULER_FILE_MAX_BYTES`, not JSON
            (nested too deeply included), or no ``address`` text in it. The message names the file.
    """
    where = f"--scheduler {path}"
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))  # a FIFO: no wait for a writer
    except OSError as err:
        raise ConfigError(f"{where}: cannot read the scheduler file ({err.strerror or err})") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise ConfigError(f"{where}: not a scheduler file (not a regular file)")
        data = os.read(fd, SCHEDULER_FILE_MAX_BYTES + 1) if info.st_size <= SCHEDULER_FILE_MAX_BYTES else b""
        size = max(info.st_size, len(data))
        if size > SCHEDULER_FILE_MAX_BYTES:
            raise ConfigError(
                f"{where}: not a scheduler file ({size} bytes; one is about 1 KB, at most"
                f" {SCHEDULER_FILE_MAX_BYTES} bytes)"
            )
    finally:
        os.close(fd)
    try:
        doc = json.loads(data)
    except RecursionError:
        raise ConfigError(f"{where}: not a scheduler file (JSON nested too deeply)") from None
    except ValueError as err:  # JSONDecodeError, UnicodeDecodeError
        raise ConfigError(f"{where}: not a scheduler file (not JSON: {one_line(err)})") from None
    address = doc.get("address") if isinstance(doc, dict) else None
    if not isinstance(address, str) or not address.strip():
        what = "no address in it" if address is None else f"its address is {type(address).__name__}, not text"
        raise ConfigError(
            f"{where}: not a scheduler file ({what}; `dask scheduler --scheduler-file` writes one)"
        )
    return address.strip()


def _within(seconds: float, work: Callable[[], T]) -> T:
    """``work()`` in a thread of its own, waited for ``seconds`` at most (:class:`_LateError` then:
    the thread is a daemon; a name lookup that hangs is left behind)."""
    box: list[tuple[bool, Any]] = []

    def run() -> None:
        try:
            box.append((True, work()))
        except BaseException as err:  # re-raised in the caller's thread
            box.append((False, err))

    thread = threading.Thread(target=run, name="pcavoid-scheduler-check", daemon=True)
    thread.start()
    thread.join(seconds)
    if not box:
        raise _LateError(f"{seconds:g} s")
    ok, value = box[0]
    if not ok:
        raise value
    return value  # type: ignore[no-any-return]


#: The end of the messages that say the server is not a scheduler.
_DASK_PORTS: Final = "a scheduler listens on port 8786 by default; 8787 is its dashboard"


class _NotDaskError(Exception):
    """The server answered, and not in Dask's protocol: what it did, for the message."""


class _SilentError(Exception):
    """The server accepted the connection and sent nothing (or too little) in time."""


class _UnreachableError(Exception):
    """Nothing accepted the connection in time: why, in one line."""


class _LateError(Exception):
    """:func:`_within` waited in vain (a name lookup that hangs, beyond the event loop's reach)."""


async def _open(address: str, timeout: float, connection_args: dict[str, Any]) -> Any:
    """A Dask comm to ``address`` without the handshake, tried again until ``timeout`` (as
    Dask's ``connect`` does: a scheduler may be starting)."""
    from distributed.comm.addressing import parse_address as dask_address
    from distributed.comm.registry import get_backend

    scheme, loc = dask_address(address)
    connector = get_backend(scheme).get_connector()
    deadline, delay = time.monotonic() + timeout, 0.05
    while True:
        left = deadline - time.monotonic()
        try:
            return await asyncio.wait_for(
                connector.connect(loc, deserialize=False, **connection_args), max(left, 0.05)
            )
        except (asyncio.TimeoutError, TimeoutError, OSError) as err:  # the same class from 3.11
            if time.monotonic() + delay >= deadline:
                why: BaseException = err
                while why.__cause__ is not None:  # Dask's CommClosedError("in <TCPConnector ...>: ...")
                    why = why.__cause__
                raise _UnreachableError(one_line(why)) from None
            await asyncio.sleep(delay)
            delay = min(2 * delay, 0.5)


async def _first_length(address: str, timeout: float, connection_args: dict[str, Any]) -> None:
    """Connect (:func:`_open`), send Dask's handshake as Dask's client does, and read the eight
    bytes that start the server's first message (Dask's TCP framing: its length), within
    ``timeout`` of the connection; the connection is then dropped.

    Raises:
        _UnreachableError: nothing accepted the connection within ``timeout``.
        _SilentError: it accepted and sent fewer than eight bytes.
        _NotDaskError: it closed the connection, or sent a length that no handshake has.
    """
    from distributed.comm.core import CommClosedError
    from tornado.iostream import StreamClosedError

    comm = await _open(address, timeout, connection_args)
    try:
        await comm.write(comm.handshake_info())  # an HTTP server that answers anything answers this
        got = await asyncio.wait_for(comm.stream.read_bytes(8), timeout)
    except (asyncio.TimeoutError, TimeoutError):
        raise _SilentError() from None
    except (StreamClosedError, CommClosedError) as err:  # on reading; on writing, Dask's
        cause: BaseException = err
        while cause.__cause__ is not None:
            cause = cause.__cause__
        real = getattr(cause, "real_error", None)
        why = f": {one_line(real)}" if isinstance(real, BaseException) else ""
        raise _NotDaskError(f"it closed the connection{why}") from None
    finally:
        comm.abort()
    (length,) = struct.unpack("Q", got)  # native order, as Dask packs it
    if not 8 <= length <= HANDSHAKE_MAX_BYTES:
        raise _NotDaskError(f"it sent {got!r}, not the start of a Dask message")


async def _identity(address: str, timeout: float, connection_args: dict[str, Any]) -> Any:
    """Dask's handshake with ``address``, then its answer to ``identity``, nothing unpickled."""
    from distributed.comm import connect

    comm = await connect(address, timeout=timeout, deserialize=False, **connection_args)
    try:
        await comm.write({"op": "identity", "n_workers": 0, "reply": True})  # a scheduler's question
        reply = await comm.read()
        if not (isinstance(reply, dict) and "type" in reply):  # a worker refuses n_workers
            await comm.write({"op": "identity", "reply": True})
            reply = await comm.read()
        with contextlib.suppress(Exception):
            await comm.write({"op": "close", "reply": False})
        return reply
    finally:
        comm.abort()


async def _ask(address: str, tcp: bool, timeout: float, connection_args: dict[str, Any]) -> Any:
    if tcp:
        await _first_length(address, timeout, connection_args)
        # It answered with a plausible length: Dask's own handshake is now bounded in memory.
        return await asyncio.wait_for(_identity(address, timeout, connection_args), timeout)
    try:  # TLS and other schemes: no look at the bytes, but bounded in time all the same
        return await asyncio.wait_for(_identity(address, 2 * timeout, connection_args), 2 * timeout)
    except (asyncio.TimeoutError, TimeoutError):
        raise _SilentError() from None


def check_scheduler(
    address: str,
    where: str,
    timeout: float = CONNECT_TIMEOUT_S,
    connection_args: dict[str, Any] | None = None,
) -> None:
    """Refuse an ``address`` that is not a Dask scheduler's: in ``timeout`` when nothing accepts
    the connection or nothing answers it, at once when the answer is not Dask's protocol or not a
    scheduler's, and within ``3 * timeout`` (plus a second) in every case.

    Dask's ``connect`` waits for the server's handshake without a timeout, and allocates the
    length that starts it: a server that accepts and never answers hangs the client for good, one
    that answers HTTP makes it allocate exabytes (a ``MemoryError``). So, for ``tcp://``, the
    server has ``timeout`` to accept the connection, then ``timeout`` to start its answer with a
    length that a handshake can have (:func:`_first_length`); then, for every scheme, Dask's
    handshake and ``identity`` must be done in the time given, with nothing unpickled, and the
    server must be a scheduler, not a worker or a nanny. ``where`` starts every message.

    Raises:
        ConfigError: the address does not parse, or its scheme is unknown.
        ClusterError: nothing answers, it answers nothing, not Dask's protocol, or not a scheduler.
    """
    from distributed.comm.addressing import parse_address as dask_address
    from distributed.comm.addressing import parse_host_port
    from distributed.comm.registry import get_backend

    try:
        scheme, loc = dask_address(address)
        get_backend(scheme)
    except ValueError as err:
        raise ConfigError(f"{where}: {one_line(err)}") from None
    if scheme in ("tcp", "tls"):
        try:
            _host, port = parse_host_port(loc)
            ok = 0 < int(port) < 65536
        except ValueError:
            ok = False
        if not ok:
            raise ConfigError(
                f"{where}: not a scheduler address (expected tcp://HOST:PORT with a port from 1 to 65535,"
                " a scheduler file, or local:N)"
            )
    tcp = scheme == "tcp"
    at = loc if tcp else address
    args = connection_args or {}
    not_dask = f"{where}: the scheduler at {at} does not speak Dask's protocol"
    hint = f"give a Dask scheduler's address ({_DASK_PORTS})"
    try:
        reply = _within(3 * timeout + 1.0, lambda: asyncio.run(_ask(address, tcp, timeout, args)))
    except _SilentError:
        raise ClusterError(
            f"{where}: {at} accepted the connection but sent nothing in {timeout:g} s:"
            f" not a Dask scheduler, or one too busy to answer ({_DASK_PORTS})"
        ) from None
    except (asyncio.TimeoutError, TimeoutError):  # its handshake began and did not end
        raise ClusterError(
            f"{where}: {at} did not answer as a Dask scheduler within {timeout:g} s ({_DASK_PORTS})"
        ) from None
    except _LateError as err:  # a name lookup that hangs
        raise ClusterError(f"{where}: no scheduler answered within {err}") from None
    except _NotDaskError as err:
        raise ClusterError(f"{not_dask} ({err}); {hint}") from None
    except _UnreachableError as err:
        raise ClusterError(f"{where}: no scheduler answered within {timeout:g} s ({err})") from None
    except OSError as err:  # for tcp, it accepted and answered: then closed during the handshake
        if not tcp:
            raise ClusterError(
                f"{where}: no scheduler answered within {timeout:g} s ({one_line(err)})"
            ) from None
        raise ClusterError(f"{not_dask} ({one_line(err)}); {hint}") from None
    except MemoryError:  # a length within the limit of the first look, then a larger one
        raise ClusterError(f"{not_dask} (it declares a message larger than memory); {hint}") from None
    except Exception as err:  # msgpack's and struct's errors, ...
        raise ClusterError(f"{not_dask} (its handshake does not decode: {one_line(err)}); {hint}") from None
    kind = reply.get("type") if isinstance(reply, dict) else None
    if kind in ("Worker", "Nanny"):
        raise ClusterError(
            f"{where}: {at} is a Dask {kind.lower()}, not the scheduler: give the scheduler's address"
            " (`dask scheduler` prints it; its scheduler file holds it)"
        )
    if not isinstance(kind, str):
        raise ClusterError(
            f"{not_dask} (it answered {clip(repr(reply), 200)} to Dask's identity question); {hint}"
        )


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
            raise ClusterError(f"{who} could not report its pcavoid version ({_one_line(theirs)})")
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


def _one_line(err: BaseException) -> str:
    """``Type: first line of the message`` of an exception."""
    from distributed.scheduler import KilledWorker

    if isinstance(err, KilledWorker):
        last = getattr(err.last_worker, "address", err.last_worker)
        return (
            f"KilledWorker: the worker running it died {err.allowed_failures + 1} times (last {last});"
            " see the worker logs"
        )
    return one_line(err)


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

    def __exit__(self, *exc: object) -> None:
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
                    f"--scheduler {self.address}: the local cluster did not start ({_one_line(err)});"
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
                f"{where}: no scheduler answered within {self.connect_timeout:g} s ({_one_line(err)})"
            ) from None
        except Exception as err:  # it answered check_scheduler, then not the client
            raise ClusterError(f"{where}: the scheduler refused the client ({_one_line(err)})") from None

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
                    result = TaskFailed(_one_line(value[1] if isinstance(value, tuple) else value))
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
