"""What every ``pcavoid`` command shares: the exit codes, errors as exit codes
(:func:`handle_errors`, ``--debug``), the start of a command over one log (:func:`log_command`),
the end of a replay (:func:`finish`), and the progress shown on stderr (:func:`progress_bar`,
:func:`tasks_progress`).

The command modules (``*_cmd.py``) import this module and never :mod:`pcavoid_cli.main`, which
only puts them in the group. The exit codes are :data:`EXIT_CODES`; ``pcavoid --help`` and the
README's table show the same text (a test checks).
"""

from __future__ import annotations

import contextlib
import functools
import os
import signal
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import click

from pcavoid.errors import ConfigError, PcavoidError, TopicError
from pcavoid.signals import raise_on_signals, signal_of
from pcavoid_cli.messages import ERROR_ROOM, bounded, say
from pcavoid_cli.options import grid_options
from pcavoid_cli.robot_options import no_robot_option
from pcavoid_cli.source_options import source_options

if TYPE_CHECKING:
    from pcavoid.jobs.replay import ReplayOutcome
    from pcavoid.runs.tasks import Progress, TaskStore

F = TypeVar("F", bound=Callable[..., Any])

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_USAGE = 2
EXIT_LOST = 3

#: Every exit code and what it means, as ``--help`` and the README show them.
EXIT_CODES: tuple[tuple[int, str], ...] = (
    (EXIT_OK, "done (NaN and out-of-range readings are data: counted in the summary)"),
    (EXIT_ERROR, "error: one line naming the file and the problem (`--debug` for the traceback)"),
    (EXIT_USAGE, "usage error: a bad option or value, an unknown topic, or several topics and no `--topic`"),
    (
        EXIT_LOST,
        "done, but data was lost: unreadable messages, chunks or records, or a log a sweep skipped",
    ),
    (129, "hung up (SIGHUP); no partial output is left behind, an earlier output is kept"),
    (130, "interrupted (Ctrl-C, SIGINT); no partial output is left behind, an earlier output is kept"),
    (143, "terminated (SIGTERM); no partial output is left behind, an earlier output is kept"),
)

EXIT_CODES_HELP = "\b\nExit codes:\n" + "\n".join(f"  {code:<3}  {text}" for code, text in EXIT_CODES)


def command(f: Callable[..., Any]) -> click.Command:
    """A ``pcavoid`` command: its ``--help`` ends with the exit codes."""
    return click.command(epilog=EXIT_CODES_HELP)(f)


def handle_errors(f: F) -> F:
    """Turn library errors into one-line messages and exit codes, in one place.

    Configuration and topic-choice errors are usage errors (exit 2); every other pcavoid error
    exits 1 with its message (which names the file); ``--debug`` re-raises for the traceback.
    Messages carry names from the log and the file system: they are printed :func:`printable`.
    """

    @functools.wraps(f)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        ctx = click.get_current_context()
        try:
            with raise_on_signals():  # SIGTERM and SIGHUP clean up as Ctrl-C does
                return f(*args, **kwargs)
        except (TopicError, ConfigError) as err:
            if _debug(ctx):
                raise
            raise click.UsageError(bounded(err, ERROR_ROOM), ctx) from err
        except PcavoidError as err:
            if _debug(ctx):
                raise
            raise click.ClickException(bounded(err, ERROR_ROOM)) from err
        except BrokenPipeError:
            # The reader of our output went away (e.g. `| head`): stop quietly, as cat does.
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            ctx.exit(EXIT_ERROR)
        except OSError as err:
            if _debug(ctx):
                raise
            where = err.filename if err.filename is not None else "pcavoid"
            raise click.ClickException(bounded(f"{where}: {err.strerror or err}", ERROR_ROOM)) from err
        except KeyboardInterrupt as err:
            if _debug(ctx):
                raise
            signum = signal_of(err)
            click.echo(
                f"pcavoid: interrupted ({signal.Signals(signum).name}); no partial output was left behind",
                err=True,
            )
            ctx.exit(128 + signum)
        except MemoryError as err:  # the readers' limits should make this unreachable: say it in a line
            if _debug(ctx):
                raise
            logs = ctx.params.get("logs") or [ctx.params.get("log") or "pcavoid"]
            where = ", ".join(str(p) for p in logs)
            raise click.ClickException(
                bounded(f"{where}: out of memory (the limits of docs/decisions.md did not hold)", ERROR_ROOM)
            ) from err

    return wrapper  # type: ignore[return-value]


def _debug(ctx: click.Context) -> bool:
    return bool(ctx.meta.get("pcavoid.debug"))


def _set_debug(ctx: click.Context, _param: click.Parameter, value: bool) -> bool:
    if value:
        ctx.meta["pcavoid.debug"] = True
    return value


debug_option = click.option(
    "--debug",
    is_flag=True,
    expose_value=False,
    is_eager=True,
    callback=_set_debug,
    help="Show the full traceback on errors.",
)


def log_command(f: Callable[..., Any]) -> click.Command:
    """A command over one LOG that replays it: the grid and source options, errors handled."""
    return command(
        click.argument("log", type=click.Path(path_type=Path))(
            handle_errors(grid_options(source_options(no_robot_option(f))))
        )
    )


def finish(outcome: ReplayOutcome) -> None:
    """After a replay: the note on invalid readings, a warning per loss; exit 3 if the log lost data."""
    note = outcome.readings_note()
    if note:
        say("note", note)
    for line in outcome.warnings():
        say("warning", line)
    if outcome.lost:
        sys.exit(EXIT_LOST)


def progress_bar(total: int | None, label: str) -> Any:
    """A progress bar on stderr when stderr is a terminal; otherwise nothing at all."""
    if not sys.stderr.isatty():
        return contextlib.nullcontext(None)
    return click.progressbar(length=total, label=label, file=sys.stderr, show_eta=True)


@contextlib.contextmanager
def tasks_progress(total: int, what: str, store: TaskStore) -> Iterator[Callable[[Progress], None]]:
    """A sweep's or study's progress: a bar on a terminal (done, failed, running, ETA), the Dask
    dashboard's address when there is one; on Ctrl-C or an OSError (a full disk), what ``--resume``
    will find."""
    bar: Any = None
    shown: list[str] = []

    def update(p: Progress) -> None:
        nonlocal bar
        if p.resumed and "resumed" not in shown:
            shown.append("resumed")
            click.echo(f"resuming: {p.resumed} of {p.total} {what} were done", err=True)
        rejected = store.rejection_note()
        if rejected and "rejected" not in shown:  # saved results that were not valid: run again
            shown.append("rejected")
            say("note", rejected)
        if p.dashboard and "dashboard" not in shown:
            shown.append("dashboard")
            click.echo(f"Dask dashboard: {p.dashboard}", err=True)
        if not sys.stderr.isatty():
            return
        if bar is None:
            bar = click.progressbar(
                length=p.total, label=what, file=sys.stderr, item_show_func=lambda _: p.line()
            )
            bar.__enter__()
        bar.update(p.finished - bar.pos, p)

    try:
        yield update
    except (KeyboardInterrupt, OSError):  # Ctrl-C, a full disk: not errors that come back on --resume
        if bar is not None:
            bar.__exit__(None, None, None)
            bar = None
        kept = len(store.keys_on_disk())
        if kept:
            hint = "the same command with --resume completes the run"
            say("note", f"{kept} finished {what} are kept in {store.folder}: {hint}")
        raise
    finally:
        if bar is not None:
            bar.__exit__(None, None, None)
