"""``pcavoid map LOG -o DIR``: a 2D occupancy map and the robot's trajectory from a log (a thin
layer over :func:`pcavoid.jobs.map.build_map` and :func:`pcavoid.reports.map_png.write_map_folder`)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

import click

from pcavoid_cli.common import EXIT_CODES_HELP, EXIT_LOST, debug_option, handle_errors
from pcavoid_cli.messages import say
from pcavoid_cli.option_groups import choice_option, count_option
from pcavoid_cli.options import distance
from pcavoid_cli.source_options import source_options

if TYPE_CHECKING:
    from pcavoid.frames.spec import Source

#: pcavoid.mapping.grid's limits (not imported here: numpy): resolution, and the map's cells.
MIN_RESOLUTION, MAX_RESOLUTION = 0.005, 10.0
DEFAULT_MAX_CELLS, MAX_CELLS_LIMIT = 1 << 24, 1 << 28
#: pcavoid.jobs.map.MAX_RANGE_LIMIT.
MAX_RANGE_LIMIT = 1000.0


@click.command("map", epilog=EXIT_CODES_HELP)
@click.argument("log", type=click.Path(path_type=Path))
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path, file_okay=False),
    required=True,
    help="Folder for map.yaml + map.pgm (ROS map_server), trajectory.csv/.tum/.mcap and map.png.",
)
@click.option(
    "--resolution",
    type=click.FloatRange(MIN_RESOLUTION, MAX_RESOLUTION),
    default=0.05,
    show_default=True,
    help="Metres per map cell.",
)
@choice_option(
    "--pose-source",
    choices=["auto", "map", "tf", "odometry", "registration"],
    help="Where the poses come from: the first the log has (a localised map frame, then TF or "
    "Odometry, else scan registration), or the one named.",
)
@click.option(
    "--max-range",
    type=float,
    default=None,
    callback=distance("--max-range", zero=False, at_most=MAX_RANGE_LIMIT),
    help="Readings beyond this (m) are no return, free up to it; registration uses the points within "
    "it [each sensor's range_max].",
)
@click.option(
    "--refine/--no-refine",
    default=None,
    help="Refine odometry poses (tf, odometry) by scan-to-map registration [on for those, off for a "
    "localised map frame].",
)
@count_option(
    "--max-cells",
    default=DEFAULT_MAX_CELLS,
    maximum=MAX_CELLS_LIMIT,
    help="Most map cells (5 bytes each); a map that would need more is refused.",
)
@handle_errors
@source_options
@debug_option
def map_log(
    log: Path,
    output: Path,
    resolution: float,
    pose_source: str,
    max_range: float | None,
    refine: bool | None,
    max_cells: int,
    source: Source,
) -> None:
    """Map LOG: a 2D occupancy map (ROS map_server) and the robot's trajectory, in DIR.

    Poses come from the log (a localised map frame, TF, Odometry) or, when it has none, from
    lidar odometry by scan registration (kiss-icp). Cells never observed are unknown (205).
    """
    from pcavoid.jobs.map import MapSettings, build_map, render_map
    from pcavoid.reports.map_png import write_map_folder

    settings = MapSettings(resolution, pose_source, max_range, refine, max_cells)
    result = build_map(log, source, settings)
    names = write_map_folder(output, result)
    click.echo(render_map(result))
    click.echo(
        f"wrote {len(names)} files to {output}; {output / 'map.yaml'} opens in pcavoid simulate", err=True
    )
    for line in result.warnings():
        say("warning", line)
    if result.lost:
        sys.exit(EXIT_LOST)
