"""The ``pcavoid`` command: a thin click layer over the library.

The exit codes are :data:`EXIT_CODES`; ``pcavoid --help`` and the README's table show the same
text (a test checks).
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import click

from pcavoid._version import __version__
from pcavoid.io.loglists import DEFAULT_MAX_LOGS
from pcavoid.text import listing, printable
from pcavoid_cli.messages import (
    Commands,
    WarningLines,
    debug_option,
    handle_errors,
    say,
    useful_execution,
)
from pcavoid_cli.options import (
    execution_options,
    format_option,
    grid_options,
    mount_options,
    results_folder_option,
    source_options,
)
from pcavoid_cli.robot_options import no_robot_option, robot_options

if TYPE_CHECKING:
    from pcavoid.frames.spec import GridOptions, RobotOptions, Source
    from pcavoid.jobs.replay import ReplayOutcome
    from pcavoid.runs.tasks import Execution, Progress, TaskStore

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


@click.group(cls=Commands, epilog=EXIT_CODES_HELP, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="pcavoid")
@debug_option
def main() -> None:
    """Replay recorded range scans through the probabilistic-clearance obstacle avoider.

    Reads sensor_msgs/LaserScan from MCAP files, ROS 1 bags and ROS 2 bag folders (sqlite3 or
    MCAP storage); evaluates every kernel and parameter combination on every frame.
    """


@main.command(epilog=EXIT_CODES_HELP)
@click.argument("log", type=click.Path(path_type=Path))
@handle_errors
@mount_options
@debug_option
def info(log: Path, source: Source) -> None:
    """Show the scan sources of LOG: counts, rate, beams, angles, ranges, special values, mounts.

    LaserScan topics, PointCloud2 topics (projected) and rings of Range sensors; a source that
    cannot be used says why.
    """
    from pcavoid.jobs.info import describe, render_info

    report = describe(log, source)
    click.echo(render_info(report))
    for line in report.warnings:
        _say("warning", line)
    if report.lost:
        sys.exit(EXIT_LOST)


@main.command(epilog=EXIT_CODES_HELP)
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path, file_okay=False),
    required=True,
    help="Folder to write figure1, figure2 and figure3 into (made if missing).",
)
@click.option(
    "--kernel", "kernel", default="gaussian", show_default=True, metavar="SPEC", help="Kernel of figure 3."
)
@click.option("--alpha", type=float, default=1.0, show_default=True, help="Range exponent of eq. 1.")
@click.option(
    "--beta", type=float, default=0.0, show_default=True, help="Alignment exponent (section 5 uses 0)."
)
@click.option(
    "--edge",
    type=click.Choice(["truncate", "renormalize"]),
    default="truncate",
    show_default=True,
    help="Kernel at the edges.",
)
@format_option
@handle_errors
@debug_option
def figures(output: Path, kernel: str, alpha: float, beta: float, edge: str, fmt: str) -> None:
    """Draw the paper's figures 1-3 from the test profile of ALGORITHM.md section 5.

    Figure 1: P over sectors with the isolated maximum A. Figure 2: the weighing functions of
    the registry. Figure 3: P (solid) and Q (broken) with A, B and D.
    """
    from pcavoid.core import Config, Edge, parse_kernel

    k = parse_kernel(kernel)
    Config(k, alpha, beta)  # validates alpha and beta
    from pcavoid.outputs.files import FIGURES_MARKER, atomic_folder
    from pcavoid.reports.figures import paper_figures

    with atomic_folder(output, FIGURES_MARKER, fmt, any_folder=True) as tmp:
        paths = paper_figures(tmp, k, alpha, beta, fmt=fmt, edge=Edge(edge))
    for p in paths:
        click.echo(str(output / p.name))


def log_command(f: F) -> F:
    """A command over one LOG that replays it: the grid and source options, errors handled."""
    command = main.command(epilog=EXIT_CODES_HELP)
    return command(
        click.argument("log", type=click.Path(path_type=Path))(
            handle_errors(grid_options(source_options(no_robot_option(f))))
        )
    )  # type: ignore[return-value]


@log_command
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path, dir_okay=False),
    default=None,
    help="Write the decisions, one row per frame per configuration: .csv, .jsonl or .parquet "
    "('-': CSV on stdout); or .mcap, for Foxglove and Lichtblick (the scan, arrows, records; "
    "a layout beside it, NAME.layout.json).",
)
@click.option(
    "--with-source",
    is_flag=True,
    help="With -o FILE.mcap: copy the log's other topics into it too (one file, the whole picture).",
)
@debug_option
def replay(
    log: Path, grid: GridOptions, max_configs: int, source: Source, output: Path | None, with_source: bool
) -> None:
    """Replay LOG under every configuration and summarise each one's decisions.

    Every combination of --kernel, --alpha, --beta and --sector-width is a configuration.
    """
    from pcavoid.api import replay as run_replay
    from pcavoid.reports.terminal import render_summary

    to_stdout = output is not None and str(output) == "-"
    target = sys.stdout if to_stdout else output
    if with_source and (output is None or to_stdout):
        raise click.UsageError("--with-source copies the log into the -o FILE.mcap output: give one")
    done = run_replay(
        log,
        grid=grid,
        source=source,
        output=target,
        keep=False,
        max_configs=max_configs,
        with_source=with_source,
    )
    click.echo(render_summary(done.outcome, done.run, goal=source.goal_topic is not None), err=to_stdout)
    if output is not None and not to_stdout:
        click.echo(f"wrote {done.rows_written} rows to {output}", err=True)
        if output.suffix.lower() == ".mcap":
            from pcavoid.outputs.foxglove.layout import layout_path

            copied = f"; {done.copied} messages of the log copied" if with_source else ""
            click.echo(f"  for Foxglove and Lichtblick: layout {layout_path(output)}{copied}", err=True)
    _finish(done.outcome)


def _finish(outcome: ReplayOutcome) -> None:
    """After a replay: the note on invalid readings, a warning per loss; exit 3 if the log lost data."""
    note = outcome.readings_note()
    if note:
        _say("note", note)
    for line in outcome.warnings():
        _say("warning", line)
    if outcome.lost:
        sys.exit(EXIT_LOST)


_say = say  # one bounded, inert warning: or note: line (pcavoid_cli.messages)


@contextlib.contextmanager
def tasks_progress(total: int, what: str, store: TaskStore) -> Iterator[Callable[[Progress], None]]:
    """A sweep's or study's progress: a bar on a terminal (done, failed, running, ETA), the Dask
    dashboard's address when there is one; on Ctrl-C or an OSError (a full disk), what ``--resume``
    will find."""
    bar: Any = None
    shown: list[str] = []
    state: list[Progress] = []

    def update(p: Progress) -> None:
        nonlocal bar
        if not state:
            state.append(p)
        if p.resumed and "resumed" not in shown:
            shown.append("resumed")
            click.echo(f"resuming: {p.resumed} of {p.total} {what} were done", err=True)
        rejected = store.rejection_note()
        if rejected and "rejected" not in shown:  # saved results that were not valid: run again
            shown.append("rejected")
            _say("note", rejected)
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
            _say("note", f"{kept} finished {what} are kept in {store.folder}: {hint}")
        raise
    finally:
        if bar is not None:
            bar.__exit__(None, None, None)


def _progress(total: int | None, label: str) -> Any:
    """A progress bar on stderr when stderr is a terminal; otherwise nothing at all."""
    import contextlib

    if not sys.stderr.isatty():
        return contextlib.nullcontext(None)
    return click.progressbar(length=total, label=label, file=sys.stderr, show_eta=True)


@log_command
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path, file_okay=False),
    required=True,
    help="Report folder (index.html and figures); its earlier report is replaced only when the new one "
    "is complete, other files there are kept.",
)
@click.option(
    "--frame",
    "frames",
    type=click.IntRange(min=0),
    multiple=True,
    help="Also show this frame (repeatable; per topic, from 0).",
)
@click.option(
    "--time",
    "times",
    multiple=True,
    help="Also show the frame closest to this time (repeatable; forms of --start).",
)
@format_option
@debug_option
def report(
    log: Path,
    grid: GridOptions,
    max_configs: int,
    source: Source,
    output: Path,
    frames: tuple[int, ...],
    times: tuple[str, ...],
    fmt: str,
) -> None:
    """Replay LOG and write a report folder: open OUTPUT/index.html in a browser.

    The report shows each configuration's heading over the log, P and Q and a top view of the
    scan for a few frames (where the configurations disagree most, where P has its most
    isolated peak, and any --frame or --time), the kernels, and a summary table.
    """
    from pcavoid.frames.pipeline import probe
    from pcavoid.frames.timespec import parse_time
    from pcavoid.outputs.files import atomic_report_dir
    from pcavoid.reports.report import build_report

    run = grid.run(max_configs)
    total, origin = probe(log, source.topics, fused=source.fused)
    when = [parse_time(t, origin) for t in times]
    with atomic_report_dir(output, fmt=fmt) as tmp, _progress(total, "replaying") as bar:

        def drawing(what: str) -> None:
            bar.label = printable(f"drawing {what}")
            bar.render_progress()

        result = build_report(
            log,
            tmp,
            run,
            source,
            frames=frames,
            times=when,
            fmt=fmt,
            progress=bar.update if bar is not None else None,
            on_draw=drawing if bar is not None else None,
        )
    click.echo(f"wrote {len(result.files)} files to {output}; open {output / 'index.html'}", err=True)
    for line in result.notes:
        _say("note", line)
    _finish(result.outcome)


@main.command(epilog=EXIT_CODES_HELP)
@click.argument("logs", nargs=-1, required=True)
@handle_errors
@grid_options
@source_options
@robot_options
@click.option("--grid", "grid_file", type=click.Path(path_type=Path, dir_okay=False), help="YAML grid file.")
@click.option("--seed", type=int, default=None, help="Seed of the spike injection [0].")
@click.option("--rank-by", default=None, help="Metric to rank by [path_contact_rate]; see docs/metrics.md.")
@click.option(
    "--top", type=click.IntRange(min=1), default=10, show_default=True, help="Rows of the printed ranking."
)
@click.option(
    "--max-logs",
    type=click.IntRange(min=1),
    default=DEFAULT_MAX_LOGS,
    show_default=True,
    help="Refuse to sweep more logs than this (or to read more entries from @LIST files), before any work.",
)
@execution_options
@results_folder_option
@format_option
@debug_option
def sweep(
    logs: tuple[str, ...],
    grid: GridOptions,
    max_configs: int,
    source: Source,
    robot: RobotOptions,
    grid_file: Path | None,
    seed: int | None,
    rank_by: str | None,
    top: int,
    max_logs: int,
    execution: Execution,
    resume: bool,
    output: Path,
    fmt: str,
) -> None:
    """Evaluate every configuration of a grid on every frame of LOGS and rank them.

    LOGS are files, globs, folders (searched for .mcap, .bag and ROS 2 bag folders) or @LIST
    files (one log, glob or folder per line; relative to the list's folder). The grid
    comes from the options (every combination of --kernel, --alpha, --beta, --sector-width)
    and/or --grid FILE; options given on the command line override the file. Writes
    results.csv, results.jsonl, heat maps, a trade-off plot and index.html (the page of it all:
    open OUTPUT/index.html in a browser) into OUTPUT.
    """
    import dataclasses

    from pcavoid.api import sweep as run_sweep
    from pcavoid.io.loglists import find_logs
    from pcavoid.jobs.sweep import SweepPlan, plan_fingerprint
    from pcavoid.outputs.files import WORK_FOLDER, atomic_report_dir
    from pcavoid.reports.sweep_folder import LOGS_FILE, write_sweep
    from pcavoid.reports.terminal import rank_validation, render_ranking, sweep_alignment
    from pcavoid.runs.tasks import TaskStore

    given = dataclasses.replace(grid, seed=seed, rank_by=rank_by or None, robot=robot)
    if grid_file is not None:
        from pcavoid.jobs.grid_file import load_grid

        given = given.over(load_grid(grid_file, max_configs=max_configs))
    plan = SweepPlan.from_options(given, source, max_configs=max_configs, where=grid_file)
    paths = find_logs(logs, max_logs=max_logs)  # bounded before any work (docs/bad-inputs.md)
    if not paths:
        raise click.UsageError("no logs found in " + listing(list(logs), 3))
    click.echo(f"sweeping {len(plan.run.configs)} configurations over {len(paths)} log(s)", err=True)
    execution = useful_execution(execution, len(paths), "logs")
    warnings = WarningLines(str(output / LOGS_FILE))  # 20 lines, then a count: that file has all

    def done(r: Any) -> None:
        if r.error:
            warnings.say(f"{r.error}; skipped")

    used = {
        "alignment": sweep_alignment(plan),
        "fov_deg": plan.run.settings.fov_deg,
        "rank_by": plan.rank_by,
        "rank_validation": rank_validation(plan),
        "goal_topic": plan.source.goal_topic,
        "robot": dataclasses.asdict(plan.options.robot),
        "controller": dataclasses.asdict(plan.options.controller),
    }
    store = TaskStore(output / WORK_FOLDER, plan_fingerprint(plan), resume=resume, what="sweep", lock=True)
    with (
        store.until_done(),  # one run at a time in OUTPUT; the store goes once the outputs are written
        atomic_report_dir(output, marker="pcavoid-sweep.json", fmt=fmt, info=used) as tmp,
        tasks_progress(len(paths), "logs", store) as progress,
    ):
        outcome = run_sweep(
            [str(p) for p in paths],
            plan=plan,
            execution=execution,
            store=store,
            on_done=done,
            progress=progress,
            warn=False,
            max_logs=max_logs,
        )
        written = write_sweep(tmp, outcome, fmt)  # a full disk here too leaves the logs done for --resume
    store.remove()
    click.echo(render_ranking(outcome, top))
    click.echo(f"wrote {len(written)} files to {output}; open {output / 'index.html'}", err=True)
    for line in [*outcome.problems(), *outcome.notes()]:  # notes lose nothing: they do not make exit 3
        warnings.say(line)
    warnings.close()
    if outcome.lost:
        sys.exit(EXIT_LOST)


from pcavoid_cli import simulate_cmd  # noqa: E402, F401  (registers `pcavoid simulate` on main)
