"""The ``pcavoid`` command: a thin click layer over the library.

The exit codes are :data:`EXIT_CODES`; ``pcavoid --help`` and the README's table show the same
text (a test checks).
"""

from __future__ import annotations

import functools
import math
import os
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import click

from pcavoid import __version__
from pcavoid.errors import ConfigError, PcavoidError, TopicError
from pcavoid.io.limits import DEFAULT_MAX_BEAMS
from pcavoid.signals import raise_on_signals, signal_of
from pcavoid.text import printable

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
            raise click.UsageError(printable(err), ctx) from err
        except PcavoidError as err:
            if _debug(ctx):
                raise
            raise click.ClickException(printable(err)) from err
        except BrokenPipeError:
            # The reader of our output went away (e.g. `| head`): stop quietly, as cat does.
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            ctx.exit(EXIT_ERROR)
        except OSError as err:
            if _debug(ctx):
                raise
            where = err.filename if err.filename is not None else "pcavoid"
            raise click.ClickException(printable(f"{where}: {err.strerror or err}")) from err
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
                printable(f"{where}: out of memory (the limits of docs/decisions.md did not hold)")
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


def _float_list(
    name: str, minimum: float | None = 0.0
) -> Callable[[click.Context, click.Parameter, str], list[float]]:
    def convert(ctx: click.Context, param: click.Parameter, value: str) -> list[float]:
        out = []
        for item in str(value).split(","):
            item = item.strip()
            try:
                x = float(item)
            except ValueError:
                raise click.BadParameter(
                    f"{item!r} is not a number (expected a comma list like 0.5,1,2)"
                ) from None
            if not math.isfinite(x) or (minimum is not None and x < minimum):
                raise click.BadParameter(f"{item!r}: {name} must be a finite number >= {minimum:g}")
            out.append(x)
        return list(dict.fromkeys(out))

    return convert


def _widths(ctx: click.Context, param: click.Parameter, value: str) -> list[float]:
    from pcavoid.core.sectors import MIN_SECTOR_WIDTH_DEG

    return _float_list("sector width", MIN_SECTOR_WIDTH_DEG)(ctx, param, value)


def _fov(_ctx: click.Context, _param: click.Parameter, value: float) -> float:
    from pcavoid.core.sectors import MIN_SECTOR_WIDTH_DEG

    if not MIN_SECTOR_WIDTH_DEG <= value <= 360:  # NaN too
        raise click.BadParameter(
            f"{value:g}: the field of view must be from {MIN_SECTOR_WIDTH_DEG:g} (the narrowest sector) "
            "to 360 degrees"
        )
    return value


def _distance(what: str, *, zero: bool) -> Callable[[click.Context, click.Parameter, Any], Any]:
    """A distance in metres: finite, and > 0 (or >= 0 with ``zero``); None (not given) passes."""

    def check(_ctx: click.Context, _param: click.Parameter, value: float | None) -> float | None:
        if value is not None and not (math.isfinite(value) and (value >= 0 if zero else value > 0)):
            raise click.BadParameter(
                f"{value:g}: {what} must be a finite number of metres {'>=' if zero else '>'} 0"
            )
        return value

    return check


def _height(_ctx: click.Context, _param: click.Parameter, value: float) -> float:
    if math.isnan(value):
        raise click.BadParameter("nan: a height must be a number of metres (or -inf/inf for no limit)")
    return value


def _z_band(z_min: float, z_max: float) -> tuple[float, float]:
    """The PointCloud2 height band; a reversed one keeps no point and is refused (equal bounds
    keep the points at exactly that height: the band is closed)."""
    if z_min > z_max:
        raise click.UsageError(
            f"--z-min {z_min:g} is above --z-max {z_max:g}: the height band would keep no point"
        )
    return z_min, z_max


max_beams_option = click.option(
    "--max-beams",
    type=click.IntRange(min=1),
    default=DEFAULT_MAX_BEAMS,
    show_default=True,
    help="Scans with more beams are skipped and counted (exit 3); raise it for a dense 3D lidar as a scan.",
)


#: The default of --max-configs (pcavoid.core.engine.DEFAULT_MAX_CONFIGS; not imported: numpy).
MAX_CONFIGS = 1000


def replay_options(f: F) -> F:
    """The options shared by every command that replays a log (replay, and later report, sweep)."""
    decorators = [
        click.option(
            "--kernel",
            "kernels",
            multiple=True,
            metavar="SPEC",
            help="Kernel NAME or NAME:key=value,... (repeatable; default: greedy and gaussian). "
            "Names: greedy, gaussian, rational, inverse-power, inverse-shifted, triangular, box; "
            "every kernel takes radius=N (default 4, 'inf' for none).",
        ),
        click.option(
            "--alpha",
            default="1",
            show_default=True,
            callback=_float_list("alpha"),
            help="Range exponent of eq. 1 (comma list).",
        ),
        click.option(
            "--beta",
            default="1",
            show_default=True,
            callback=_float_list("beta"),
            help="Alignment exponent of eq. 1 (comma list).",
        ),
        click.option(
            "--sector-width",
            "widths",
            default="5",
            show_default=True,
            callback=_widths,
            help="Sector width in degrees (comma list); must divide the field of view.",
        ),
        click.option(
            "--fov",
            type=float,
            default=180.0,
            show_default=True,
            callback=_fov,
            help="Field of view about the heading, degrees (at most 360).",
        ),
        click.option(
            "--horizon",
            type=float,
            default=None,
            callback=_distance("the horizon", zero=False),
            help="Cap on sector ranges, metres [default: each scan's range_max].",
        ),
        click.option(
            "--edge",
            type=click.Choice(["truncate", "renormalize", "wrap"]),
            default="truncate",
            show_default=True,
            help="Kernel at the edges of the view ('wrap' needs --fov 360).",
        ),
        click.option(
            "--reduction",
            type=click.Choice(["min", "mean", "median"]),
            default="min",
            show_default=True,
            help="How a sector's beams make its range.",
        ),
        click.option(
            "--unknown",
            type=click.Choice(["blocked", "free"]),
            default="blocked",
            show_default=True,
            help="A sector with no valid reading: blocked (R=0) or free (R=horizon).",
        ),
        click.option(
            "--no-return",
            "no_return",
            multiple=True,
            type=click.Choice(["nan", "zero"]),
            help="Also read NaN or 0 as 'no return' (free up to range_max), for drivers that write them.",
        ),
        click.option(
            "--safety-distance",
            type=float,
            default=0.0,
            show_default=True,
            callback=_distance("the safety distance", zero=True),
            help="A chosen sector closer than this (m) is blocked.",
        ),
        click.option(
            "--topic",
            "topics",
            multiple=True,
            help="Scan topic to replay (repeatable) [default: the only one].",
        ),
        click.option(
            "--start",
            default=None,
            help="Window start: ns, epoch seconds (with a '.'), RFC 3339, or +SECONDS from log start.",
        ),
        click.option("--end", default=None, help="Window end (exclusive), in the same forms as --start."),
        click.option(
            "--layout",
            type=click.Path(path_type=Path, dir_okay=False),
            default=None,
            help="YAML file of sensor mounts (yaw_deg, roll_deg per frame id): docs/decisions.md.",
        ),
        click.option(
            "--base-frame",
            default="base_link",
            show_default=True,
            help="Robot frame that the log's TF (/tf_static, /tf) is composed up to, for sensor mounts.",
        ),
        click.option(
            "--z-min",
            type=float,
            default=-math.inf,
            callback=_height,
            help="PointCloud2: lowest point height kept, m [all].",
        ),
        click.option(
            "--z-max",
            type=float,
            default=math.inf,
            callback=_height,
            help="PointCloud2: highest point height kept, m [all].",
        ),
        click.option(
            "--strict",
            is_flag=True,
            help="Refuse a damaged log (exit 1) instead of replaying what could be saved from it.",
        ),
        max_beams_option,
        click.option(
            "--max-configs",
            type=click.IntRange(min=1),
            default=MAX_CONFIGS,
            show_default=True,
            help="Refuse a grid of more configurations than this, before any work (docs/metrics.md: "
            "what each costs).",
        ),
    ]
    for decorator in reversed(decorators):
        f = decorator(f)
    return f


def build_run(
    kernels: Sequence[str],
    alpha: Sequence[float],
    beta: Sequence[float],
    widths: Sequence[float],
    fov: float,
    horizon: float | None,
    edge: str,
    reduction: str,
    unknown: str,
    no_return: Sequence[str],
    safety_distance: float,
    max_configs: int = MAX_CONFIGS,
    source: Path | None = None,
) -> tuple[list[Any], Any]:
    """Configurations and settings from the shared options (library errors become usage errors).

    A grid of more than ``max_configs`` configurations is refused before anything is made
    (``source``, the grid file, is named in the message).
    """
    from pcavoid.core import (
        BinningPolicy,
        Edge,
        NoReturn,
        Reduction,
        Settings,
        Unknown,
        check_grid_size,
        config_grid,
        parse_kernel,
    )

    specs = list(kernels) or ["greedy", "gaussian"]
    parsed = list(dict.fromkeys(parse_kernel(s) for s in specs))
    try:
        check_grid_size(len(parsed), len(alpha), len(beta), len(widths), max_configs)
    except ConfigError as err:
        raise ConfigError(f"{source}: {err}" if source is not None else str(err)) from None
    policy = BinningPolicy(
        horizon=horizon,
        reduction=Reduction(reduction),
        unknown=Unknown(unknown),
        no_return=frozenset(NoReturn(v) for v in no_return),
    )
    settings = Settings(fov_deg=fov, edge=Edge(edge), binning=policy, safety_distance=safety_distance)
    configs = config_grid(parsed, alpha, beta, widths)
    for w in widths:
        grid = settings.grid(w)
        if settings.edge is Edge.WRAP and not grid.is_full_circle:
            raise ConfigError("--edge wrap needs a full circle: pass --fov 360")
    return configs, settings


@click.group(epilog=EXIT_CODES_HELP, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="pcavoid")
@debug_option
def main() -> None:
    """Replay recorded range scans through the probabilistic-clearance obstacle avoider.

    Reads sensor_msgs/LaserScan from MCAP files, ROS 1 bags and ROS 2 bag folders (sqlite3 or
    MCAP storage); evaluates every kernel and parameter combination on every frame.
    """


@main.command(epilog=EXIT_CODES_HELP)
@click.argument("log", type=click.Path(path_type=Path))
@click.option(
    "--layout",
    type=click.Path(path_type=Path, dir_okay=False),
    default=None,
    help="YAML file of sensor mounts.",
)
@click.option("--base-frame", default="base_link", show_default=True, help="Robot frame for the log's TF.")
@max_beams_option
@debug_option
@handle_errors
def info(log: Path, layout: Path | None, base_frame: str, max_beams: int) -> None:
    """Show the scan sources of LOG: counts, rate, beams, angles, ranges, special values, mounts.

    LaserScan topics, PointCloud2 topics (projected) and rings of Range sensors; a source that
    cannot be used says why.
    """
    from pcavoid.info import describe, render_info

    report = describe(log, _mounts(layout), base_frame, max_beams)
    click.echo(render_info(report))
    for line in report.warnings:
        _say("warning", line)
    if report.lost:
        sys.exit(EXIT_LOST)


@main.command(epilog=EXIT_CODES_HELP)
@click.argument("log", type=click.Path(path_type=Path))
@replay_options
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path, dir_okay=False),
    default=None,
    help="Write the decisions, one row per frame per configuration: .csv or .jsonl ('-': CSV on stdout).",
)
@debug_option
@handle_errors
def replay(
    log: Path,
    output: Path | None,
    topics: tuple[str, ...],
    start: str | None,
    end: str | None,
    strict: bool,
    layout: Path | None,
    base_frame: str,
    z_min: float,
    z_max: float,
    max_beams: int,
    **options: Any,
) -> None:
    """Replay LOG under every configuration and summarise each one's decisions.

    Every combination of --kernel, --alpha, --beta and --sector-width is a configuration.
    """
    from pcavoid.output import DecisionWriter, atomic_output, format_for
    from pcavoid.render import render_summary
    from pcavoid.replay import replay as run_replay

    configs, settings = build_run(**options)
    z_band = _z_band(z_min, z_max)
    mounts = _mounts(layout)
    to_stdout = output is not None and str(output) == "-"
    if output is not None and not to_stdout:
        fmt = format_for(output)
        if not output.parent.exists():
            raise click.UsageError(f"{output}: the folder {output.parent} does not exist")
    common: dict[str, Any] = {
        "topics": topics,
        "start": start,
        "end": end,
        "strict": strict,
        "mounts": mounts,
        "base_frame": base_frame,
        "z_band": z_band,
        "max_beams": max_beams,
    }
    if output is None:
        outcome = run_replay(log, configs, settings, **common)
        rows = 0
    elif to_stdout:
        writer = DecisionWriter(sys.stdout, "csv", configs)
        outcome = run_replay(log, configs, settings, sinks=[writer.write], **common)
        rows = writer.rows
    else:
        with atomic_output(output) as stream:
            writer = DecisionWriter(stream, fmt, configs)
            outcome = run_replay(log, configs, settings, sinks=[writer.write], **common)
        rows = writer.rows
    summary = render_summary(outcome, configs, settings)
    click.echo(summary, err=to_stdout)
    if output is not None and not to_stdout:
        click.echo(f"wrote {rows} rows to {output}", err=True)
    _finish(outcome)


def _finish(outcome: Any) -> None:
    """After a replay: the note on invalid readings, a warning per loss; exit 3 if the log lost data."""
    note = outcome.readings_note()
    if note:
        _say("note", note)
    for line in outcome.warnings():
        _say("warning", line)
    if outcome.lost:
        sys.exit(EXIT_LOST)


def _say(kind: str, text: str) -> None:
    """One ``warning:`` or ``note:`` line on stderr. The text names topics, frames and files
    from the log: :func:`printable` keeps it one inert line (no escape sequence, no newline that
    could forge a line of its own)."""
    click.echo(f"{kind}: {printable(text)}", err=True)


def _mounts(layout: Path | None) -> Any:
    if layout is None:
        return None
    from pcavoid.io.layout import load_layout

    return load_layout(layout)


def _progress(total: int | None, label: str) -> Any:
    """A progress bar on stderr when stderr is a terminal; otherwise nothing at all."""
    import contextlib

    if not sys.stderr.isatty():
        return contextlib.nullcontext(None)
    return click.progressbar(length=total, label=label, file=sys.stderr, show_eta=True)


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
@click.option("--format", "fmt", type=click.Choice(["png", "svg", "pdf"]), default="png", show_default=True)
@debug_option
@handle_errors
def figures(output: Path, kernel: str, alpha: float, beta: float, edge: str, fmt: str) -> None:
    """Draw the paper's figures 1-3 from the test profile of ALGORITHM.md section 5.

    Figure 1: P over sectors with the isolated maximum A. Figure 2: the weighing functions of
    the registry. Figure 3: P (solid) and Q (broken) with A, B and D.
    """
    from pcavoid.core import Config, Edge, parse_kernel

    k = parse_kernel(kernel)
    Config(k, alpha, beta)  # validates alpha and beta
    from pcavoid.output import FIGURES_MARKER, atomic_folder
    from pcavoid.report.figures import paper_figures

    with atomic_folder(output, FIGURES_MARKER, fmt, any_folder=True) as tmp:
        paths = paper_figures(tmp, k, alpha, beta, fmt=fmt, edge=Edge(edge))
    for p in paths:
        click.echo(str(output / p.name))


@main.command(epilog=EXIT_CODES_HELP)
@click.argument("log", type=click.Path(path_type=Path))
@replay_options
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
@click.option("--format", "fmt", type=click.Choice(["png", "svg", "pdf"]), default="png", show_default=True)
@debug_option
@handle_errors
def report(
    log: Path,
    output: Path,
    topics: tuple[str, ...],
    start: str | None,
    end: str | None,
    frames: tuple[int, ...],
    times: tuple[str, ...],
    fmt: str,
    strict: bool,
    layout: Path | None,
    base_frame: str,
    z_min: float,
    z_max: float,
    max_beams: int,
    **options: Any,
) -> None:
    """Replay LOG and write a report folder: open OUTPUT/index.html in a browser.

    The report shows each configuration's heading over the log, P and Q and a top view of the
    scan for a few frames (where the configurations disagree most, where P has its most
    isolated peak, and any --frame or --time), the kernels, and a summary table.
    """
    from pcavoid.output import atomic_report_dir
    from pcavoid.replay import probe
    from pcavoid.report.report import build_report
    from pcavoid.timespec import parse_time

    configs, settings = build_run(**options)
    z_band = _z_band(z_min, z_max)
    total, origin = probe(log, topics)
    when = [parse_time(t, origin) for t in times]
    with atomic_report_dir(output, fmt=fmt) as tmp, _progress(total, "replaying") as bar:

        def drawing(what: str) -> None:
            bar.label = printable(f"drawing {what}")
            bar.render_progress()

        result = build_report(
            log,
            tmp,
            configs,
            settings,
            topics=topics,
            start=start,
            end=end,
            frames=frames,
            times=when,
            fmt=fmt,
            strict=strict,
            mounts=_mounts(layout),
            base_frame=base_frame,
            z_band=z_band,
            max_beams=max_beams,
            progress=bar.update if bar is not None else None,
            on_draw=drawing if bar is not None else None,
        )
    click.echo(f"wrote {len(result.files)} files to {output}; open {output / 'index.html'}", err=True)
    for line in result.notes:
        _say("note", line)
    _finish(result.outcome)


_GRID_OPTION = {  # grid-file key -> (option name in build_run, converter)
    "alpha": "alpha",
    "beta": "beta",
    "sector_width": "widths",
    "fov": "fov",
    "horizon": "horizon",
    "edge": "edge",
    "reduction": "reduction",
    "unknown": "unknown",
    "no_return": "no_return",
    "safety_distance": "safety_distance",
}


@main.command(epilog=EXIT_CODES_HELP)
@click.argument("logs", nargs=-1, required=True)
@replay_options
@click.option("--grid", "grid_file", type=click.Path(path_type=Path, dir_okay=False), help="YAML grid file.")
@click.option(
    "--robot-width",
    type=float,
    default=None,
    callback=_distance("the robot width", zero=False),
    help="Corridor width for the clearance metrics, m [0.5].",
)
@click.option("--seed", type=int, default=None, help="Seed of the spike injection [0].")
@click.option("--rank-by", default=None, help="Metric to rank by [clearance_p5]; see docs/metrics.md.")
@click.option(
    "--top", type=click.IntRange(min=1), default=10, show_default=True, help="Rows of the printed ranking."
)
@click.option(
    "--jobs", type=click.IntRange(min=1), default=1, show_default=True, help="Logs in parallel processes."
)
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path, file_okay=False),
    required=True,
    help="Folder for the results.",
)
@click.option("--format", "fmt", type=click.Choice(["png", "svg", "pdf"]), default="png", show_default=True)
@debug_option
@handle_errors
def sweep(
    logs: tuple[str, ...],
    output: Path,
    topics: tuple[str, ...],
    start: str | None,
    end: str | None,
    grid_file: Path | None,
    robot_width: float | None,
    seed: int | None,
    rank_by: str | None,
    top: int,
    jobs: int,
    fmt: str,
    strict: bool,
    layout: Path | None,
    base_frame: str,
    z_min: float,
    z_max: float,
    max_beams: int,
    **options: Any,
) -> None:
    """Evaluate every configuration of a grid on every frame of LOGS and rank them.

    LOGS are files, globs or folders (searched for .mcap, .bag and ROS 2 bag folders). The grid
    comes from the options (every combination of --kernel, --alpha, --beta, --sector-width)
    and/or --grid FILE; options given on the command line override the file. Writes
    results.csv, results.jsonl, heat maps and a trade-off plot into OUTPUT.
    """
    from pcavoid.core.metrics import METRICS, MetricOptions, ranking
    from pcavoid.output import atomic_report_dir
    from pcavoid.render import table
    from pcavoid.sweep import DEFAULT_RANK, find_logs, result_rows, write_results
    from pcavoid.sweep import pooled as pool
    from pcavoid.sweep import sweep as run_sweep

    ctx = click.get_current_context()
    scalars: dict[str, Any] = {}
    if grid_file is not None:
        from pcavoid.grid import load_grid

        grid = load_grid(grid_file, max_configs=options["max_configs"])
        given = {
            n for n in ctx.params if ctx.get_parameter_source(n) is click.core.ParameterSource.COMMANDLINE
        }
        if grid.kernels is not None and "kernels" not in given:
            options["kernels"] = [k.label for k in grid.kernels]
        for key, values in grid.lists.items():
            if _GRID_OPTION[key] not in given:
                options[_GRID_OPTION[key]] = values
        for key, value in grid.scalars.items():
            if key in _GRID_OPTION and _GRID_OPTION[key] not in given:
                options[_GRID_OPTION[key]] = value
        scalars = grid.scalars
        if "topic" in scalars and not topics:
            topics = (scalars["topic"],)
    if len(topics) > 1:
        raise click.UsageError("a sweep reads one scan topic per log: give --topic once")
    sweep_opts = MetricOptions(
        robot_width=robot_width if robot_width is not None else scalars.get("robot_width", 0.5),
        seed=seed if seed is not None else scalars.get("seed", 0),
    )
    metric = rank_by or scalars.get("rank_by", DEFAULT_RANK)
    if metric not in METRICS:
        raise click.UsageError(f"--rank-by {metric!r} is not a metric; metrics: {', '.join(METRICS)}")
    configs, settings = build_run(**options, source=grid_file)
    z_band = _z_band(z_min, z_max)
    paths = find_logs(logs)
    if not paths:
        raise click.UsageError("no logs found in " + ", ".join(logs))
    click.echo(f"sweeping {len(configs)} configurations over {len(paths)} log(s)", err=True)

    def done(r: Any) -> None:
        if r.error:
            _say("warning", f"{r.error}; skipped")
        elif sys.stderr.isatty():
            click.echo(f"  {printable(r.log)}: {int(r.sums.frames[0])} frames in {r.seconds:.1f} s", err=True)

    with atomic_report_dir(output, marker="pcavoid-sweep.json", fmt=fmt) as tmp:
        results = run_sweep(
            paths,
            configs,
            settings,
            sweep_opts,
            topic=topics[0] if topics else None,
            start=start,
            end=end,
            jobs=jobs,
            on_done=done,
            mounts=_mounts(layout),
            base_frame=base_frame,
            z_band=z_band,
            max_beams=max_beams,
        )
        if strict:
            bad = [r for r in results if r.error or r.problems]
            if bad:
                from pcavoid.errors import LogError

                first = bad[0]
                why = first.error or f"{first.log}: {next(iter(first.problems))}"
                raise LogError(f"{why} (refused: --strict)")
        total = pool(results)
        if total is None:
            from pcavoid.errors import LogError

            raise LogError("no log could be swept: " + "; ".join(r.error or r.log for r in results))
        order = ranking(total, metric)
        rows = result_rows(results, configs, order)
        write_results(tmp, rows)
        from pcavoid.report.sweep_plots import draw_sweep_plots

        per_config = [total.values(i) for i in range(len(configs))]
        draw_sweep_plots(tmp, configs, per_config, metric, METRICS[metric], fmt)
        _write_manifest(tmp, results, metric, len(configs))
    pooled_rows = [r for r in rows if r["log"] == "(pooled)"]
    pooled_rows.sort(key=lambda r: int(r["rank"]))  # type: ignore[call-overload]
    shown = pooled_rows[:top]
    headers = [
        "rank",
        "#",
        "kernel",
        "alpha",
        "beta",
        "width",
        metric,
        "clear",
        "clear_p5",
        "regret",
        "jitter",
        "switch",
        "spike",
        "blocked",
    ]
    cols = [
        "clearance_mean",
        "clearance_p5",
        "regret_mean",
        "jitter_mean_deg",
        "switch_rate",
        "spike_rate",
        "blocked_rate",
    ]
    body = [
        [
            str(r["rank"]),
            str(r["config"]),
            str(r["kernel"]),
            f"{r['alpha']:g}",
            f"{r['beta']:g}",
            f"{r['sector_width_deg']:g}",
            _fmt(r[metric]),
            *(_fmt(r[c]) for c in cols),
        ]
        for r in shown
    ]
    frames = int(total.frames[0])
    ok = sum(1 for r in results if r.sums is not None)
    click.echo(
        f"ranked by {metric} ({'higher' if METRICS[metric] else 'lower'} is better), "
        f"{frames} frames from {ok} log(s); top {len(shown)} of {len(configs)}"
    )
    click.echo(table(headers, body, [c != 2 for c in range(len(headers))]))
    click.echo(f"wrote {output / 'results.csv'} and plots in {output}", err=True)
    failed = [r for r in results if r.sums is None]
    problems = [
        f"{r.log}: {n} {kind}" if n > 1 else f"{r.log}: {kind}"
        for r in results
        for kind, n in r.problems.items()
    ]
    notes = [
        f"{r.log}: {n} {kind}" if n > 1 else f"{r.log}: {kind}"
        for r in results
        for kind, n in r.notes.items()
    ]
    for line in [*problems, *notes]:  # notes lose nothing: they do not make exit 3
        _say("warning", line)
    if failed or problems:
        sys.exit(EXIT_LOST)


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return "-" if math.isnan(value) else f"{value:.3g}"
    return str(value)


def _write_manifest(folder: Path, results: Sequence[Any], metric: str, n_configs: int) -> None:
    import json

    logs = [
        {
            "log": r.log,
            "topic": r.topic,
            "ok": r.sums is not None,
            "error": r.error,
            "seconds": round(r.seconds, 3),
            "problems": r.problems,
            "readings": r.readings,
            "invalid_readings": {"nan": r.dropped_nan, "out_of_range": r.dropped_out_of_range},
        }
        for r in results
    ]
    (folder / "sweep-logs.json").write_text(
        json.dumps({"rank_by": metric, "configurations": n_configs, "logs": logs}, indent=1) + "\n",
        encoding="utf-8",
    )
