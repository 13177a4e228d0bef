"""``pcavoid info``: what a log holds, source by source (a thin layer over pcavoid.jobs.info)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

import click

from pcavoid_cli.common import EXIT_LOST, command, debug_option, handle_errors
from pcavoid_cli.messages import say
from pcavoid_cli.source_options import mount_options

if TYPE_CHECKING:
    from pcavoid.frames.spec import Source


@command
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
        say("warning", line)
    if report.lost:
        sys.exit(EXIT_LOST)
