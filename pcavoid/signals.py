"""SIGINT, SIGTERM and SIGHUP as exceptions, so that every run cleans up on its way out.

Python turns SIGINT into :class:`KeyboardInterrupt`, which unwinds the stack and runs every
``finally`` and ``except BaseException`` on the way (the atomic outputs of
:mod:`pcavoid.outputs.files` remove their temporary files there). SIGTERM and SIGHUP kill the process
at once by default, leaving those files behind. :func:`raise_on_signals` makes all three raise
:class:`Interrupted` instead; :func:`deferred` holds them back during the few renames that must
not be cut in half; :func:`starting_workers` and :func:`worker_init` leave them to the parent
in sweep worker processes.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from types import FrameType
from typing import Any, Final, TypeAlias

#: The signals a run ends on, cleaning up; the exit code is 128 + the signal number.
SIGNALS: Final = tuple(
    s for s in (getattr(signal, n, None) for n in ("SIGINT", "SIGTERM", "SIGHUP")) if s is not None
)


class Interrupted(KeyboardInterrupt):
    """A run stopped by a signal; ``signum`` says which (SIGINT is Ctrl-C)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name


def signal_of(err: KeyboardInterrupt) -> int:
    """The signal behind ``err`` (a plain KeyboardInterrupt is SIGINT)."""
    return err.signum if isinstance(err, Interrupted) else int(signal.SIGINT)


def _raise(signum: int, _frame: FrameType | None) -> None:
    raise Interrupted(signum)


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


_Handler: TypeAlias = "Callable[[int, FrameType | None], Any] | int | None"


def _install(handler: Callable[[int, FrameType | None], Any], previous: dict[int, _Handler]) -> None:
    """Put ``handler`` on each of :data:`SIGNALS`, recording the old one in ``previous``. A signal
    that is ignored, or handled outside Python, is left alone (e.g. SIGHUP under ``nohup``)."""
    for s in SIGNALS:
        old = signal.getsignal(s)
        if old is signal.SIG_IGN or old is None:
            continue
        previous[s] = old
        signal.signal(s, handler)


def _restore(previous: dict[int, _Handler]) -> None:
    for s, old in previous.items():
        signal.signal(s, old)


@contextlib.contextmanager
def raise_on_signals() -> Iterator[None]:
    """Within the block, SIGINT, SIGTERM and SIGHUP raise :class:`Interrupted`.

    A signal that is ignored (``nohup`` ignores SIGHUP; a shell ignores SIGINT for a background
    job) stays ignored. The previous handlers come back after the block. Outside the main
    thread this does nothing (only the main thread may set handlers).
    """
    if not _in_main_thread():
        yield
        return
    previous: dict[int, _Handler] = {}
    try:
        _install(_raise, previous)
        yield
    finally:
        _restore(previous)


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """Hold SIGINT, SIGTERM and SIGHUP back during the block; deliver the first one after it.

    For a few renames that must finish once started (swapping a finished output in): a signal
    that arrives meanwhile takes effect right after the block, through the handler it would
    have met (so :class:`Interrupted` is raised then, or the process ends).
    """
    if not _in_main_thread():
        yield
        return
    pending: list[int] = []

    def hold(signum: int, _frame: FrameType | None) -> None:
        pending.append(signum)

    previous: dict[int, _Handler] = {}
    try:
        _install(hold, previous)
        yield
    finally:
        _restore(previous)
        if pending:
            signal.raise_signal(pending[0])


@contextlib.contextmanager
def starting_workers() -> Iterator[None]:
    """Around the start of worker processes: signals wait until the workers can take them.

    The signals are blocked (a worker inherits the mask and unblocks it in
    :func:`worker_init`, so a SIGTERM that arrives while it starts ends it then, and is not
    lost to a handler copied from the parent) and held back in the parent (:func:`deferred`).
    """
    if not _in_main_thread() or not hasattr(signal, "pthread_sigmask"):
        with deferred():
            yield
        return
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, SIGNALS)
    try:
        with deferred():
            yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


def worker_init() -> None:
    """For a worker process: the parent alone handles SIGINT and SIGHUP, SIGTERM ends it at once.

    Ctrl-C and a hang-up reach the whole process group; the parent then stops the workers
    (SIGTERM), which have nothing of their own to clean up.
    """
    for s in SIGNALS:
        signal.signal(s, signal.SIG_DFL if s == signal.SIGTERM else signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, SIGNALS)  # blocked by starting_workers
