"""``pcavoid replay``: a log under every configuration, its decisions summarised or written
(a thin layer over :func:`pcavoid.api.replay`)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

import click

from pcavoid_cli.common import debug_option, finish, log_command

if TYPE_CHECKING:
    from pcavoid.frames.spec import GridOptions, Source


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
    finish(done.outcome)
