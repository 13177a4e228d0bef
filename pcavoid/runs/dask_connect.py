"""Reaching a Dask scheduler without hanging or misreading (``--scheduler``): a scheduler
file read bounded, and an address checked before ``distributed.Client`` dials it, each step
within a timeout (docs/bad-inputs.md, "--scheduler"). :mod:`pcavoid.runs.dask_pool` runs the tasks.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import stat
import struct
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Final, TypeVar

from pcavoid.errors import ConfigError, PcavoidError
from pcavoid.runs.task import task_error
from pcavoid.text import clip

T = TypeVar("T")

#: Seconds to wait for a scheduler before giving up on it: to accept the connection, then again
#: for its first answer (:func:`check_scheduler`).
CONNECT_TIMEOUT_S: Final = 10.0
#: A Dask server's first message (its handshake) is about 200 bytes; a first frame declaring more
#: than this is not Dask's protocol (an HTTP server's ``HTTP/1.1`` reads as 3.5e18 bytes).
HANDSHAKE_MAX_BYTES: Final = 1 << 16
#: A scheduler file (``dask scheduler --scheduler-file``) is its identity, about 1 KB.
SCHEDULER_FILE_MAX_BYTES: Final = 1 << 20


class ClusterError(PcavoidError):
    """The scheduler cannot be reached, or its workers cannot run pcavoid's tasks."""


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
        raise ConfigError(f"{where}: not a scheduler file (not JSON: {task_error(err)})") from None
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
                raise _UnreachableError(task_error(why)) from None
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
        why = f": {task_error(real)}" if isinstance(real, BaseException) else ""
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
        raise ConfigError(f"{where}: {task_error(err)}") from None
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
                f"{where}: no scheduler answered within {timeout:g} s ({task_error(err)})"
            ) from None
        raise ClusterError(f"{not_dask} ({task_error(err)}); {hint}") from None
    except MemoryError:  # a length within the limit of the first look, then a larger one
        raise ClusterError(f"{not_dask} (it declares a message larger than memory); {hint}") from None
    except Exception as err:  # msgpack's and struct's errors, ...
        raise ClusterError(f"{not_dask} (its handshake does not decode: {task_error(err)}); {hint}") from None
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


#: The loggers whose records, once the client is torn down mid-task, are tracebacks of closed
#: streams (``tornado.application``: "Exception in callback ... StreamClosedError").
DASK_LOGGERS: Final = ("tornado.application", "tornado.general", "asyncio", "distributed")


def quiet_dask_logs() -> None:
    """Silence :data:`DASK_LOGGERS` for the rest of the process: a pool left by an exception
    (Ctrl-C, a failed task) is closing while its event loop still reports the connections that
    closing cuts, after the user's one-line message."""
    for name in DASK_LOGGERS:
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)
