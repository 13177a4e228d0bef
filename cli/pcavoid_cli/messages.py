"""What the commands print on stderr besides their tables: notes, warnings and errors, each one
bounded line (:data:`pcavoid.text.MAX_LINE` characters, the value clipped as the YAML errors
are: :func:`pcavoid.text.clip`), many warnings summed up (:class:`WarningLines`), the one
note that says ``--jobs`` or ``local:N`` was lowered (:func:`useful_execution`); click's own
errors bounded too (:class:`Commands`). The library's errors become exit codes in
:func:`pcavoid_cli.common.handle_errors`."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any, Final

import click

from pcavoid.text import MAX_LINE, clip, printable

if TYPE_CHECKING:
    from pcavoid.runs.tasks import Execution

#: Warning lines a sweep or study prints before it only counts the rest.
MAX_WARNINGS: Final = 20
#: ``Error: `` is printed before a message: :func:`bounded` keeps its room.
ERROR_ROOM: Final = len("Error: ")


def bounded(text: object, room: int = 0) -> str:
    """``text`` as one inert line (:func:`printable`) of at most :data:`MAX_LINE` characters,
    less ``room`` for what is printed before it (``Error: ``)."""
    return clip(printable(text), MAX_LINE - room)


def say(kind: str, text: str) -> None:
    """One ``warning:`` or ``note:`` line on stderr. The text names topics, frames and files
    from the log: :func:`printable` keeps it one inert line (no escape sequence, no newline that
    could forge a line of its own), and it is clipped to :data:`MAX_LINE` characters."""
    click.echo(f"{kind}: {bounded(text, len(kind) + 2)}", err=True)


class WarningLines:
    """Warnings of many tasks: the first :data:`MAX_WARNINGS` printed, the rest counted, and
    one line for them at the end (:meth:`close`), pointing to the file that holds them all
    (``where``), when there is one."""

    def __init__(self, where: str | None, limit: int = MAX_WARNINGS) -> None:
        self.where = where
        self.limit = limit
        self.printed = 0
        self.more = 0

    def say(self, text: str) -> None:
        if self.printed < self.limit:
            self.printed += 1
            say("warning", text)
        else:
            self.more += 1

    def close(self) -> None:
        """The count of the warnings not printed, once (nothing when all were)."""
        if self.more:
            listed = f"; {self.where} lists every one" if self.where else " (not shown)"
            say("warning", f"{self.more:,} more warnings like these{listed}")
            self.more = 0


def useful_execution(execution: Execution, tasks: int, what: str) -> Execution:
    """``execution`` with ``--jobs`` or ``--scheduler local:N`` lowered to what ``tasks`` tasks
    (``what``: ``"logs"``, ``"worlds"``) and this machine can use (the number of tasks, 4 workers
    per CPU: :func:`pcavoid.runs.processes.useful_workers`), and one ``note:`` line when it was."""
    from pcavoid.runs.processes import lowered

    if execution.scheduler is None:
        used, why = lowered(execution.jobs, tasks, what)
        if why is None:
            return execution
        say("note", f"--jobs {execution.jobs} lowered to {used} ({why})")
        return dataclasses.replace(execution, jobs=used)
    from pcavoid.runs.dask_pool import parse_address

    target = parse_address(execution.scheduler)  # a bad address is refused here, before any work
    if isinstance(target, str):
        return execution  # a running cluster's workers are its own
    used, why = lowered(target.requested, tasks, what)
    if why is None:
        return execution
    say("note", f"--scheduler {clip(execution.scheduler.strip(), 60)} lowered to local:{used} ({why})")
    return dataclasses.replace(execution, scheduler=f"local:{used}")


def _clipped(err: click.ClickException) -> None:
    """Click's own errors (a bad option value, an unknown option) quote what was given: clip
    the quote so that the ``Error:`` line keeps to :data:`MAX_LINE` characters."""
    excess = len(err.format_message()) + len("Error: ") - MAX_LINE
    if excess > 0:
        err.__dict__["message"] = clip(err.message, max(60, len(err.message) - excess))  # Final to mypy


class Commands(click.Group):
    """The ``pcavoid`` group: every error line click prints is bounded (:func:`_clipped`)."""

    def make_context(self, *args: Any, **kwargs: Any) -> click.Context:
        try:
            return super().make_context(*args, **kwargs)
        except click.ClickException as err:
            _clipped(err)
            raise

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except click.ClickException as err:
            _clipped(err)
            raise
