"""``pcavoid report``: a replay drawn as a report folder (a thin layer over
:func:`pcavoid.reports.report.build_report`)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import click

from pcavoid.text import printable
from pcavoid_cli.common import debug_option, finish, log_command, progress_bar
from pcavoid_cli.messages import say
from pcavoid_cli.options import format_option

if TYPE_CHECKING:
    from pcavoid.frames.spec import GridOptions, Source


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
    with atomic_report_dir(output, fmt=fmt) as tmp, progress_bar(total, "replaying") as bar:

        def drawing(what: str) -> None:
            bar.label = printable(f"drawing {what}")
            bar.renderprogress_bar()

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
        say("note", line)
    finish(result.outcome)
