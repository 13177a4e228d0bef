"""The option groups the commands share, each defined once and made into one record.

- :func:`grid_options`: ``--kernel``, ``--alpha``, ... as a :class:`pcavoid.frames.spec.GridOptions`
  (``grid``), holding only what the command line gave, and ``--max-configs``;
- :data:`format_option`: ``--format`` of the drawing commands; :data:`results_folder_option`:
  ``-o DIR`` of a sweep or a study;
- :func:`execution_options`: ``--jobs``, ``--scheduler``, ... as a
  :class:`pcavoid.runs.tasks.Execution` (``execution``);
- how a log is read (``--topic``, the mounts, ...) is :mod:`pcavoid_cli.source_options`; the
  robot's options (``--footprint``, ``--v-max``, ...) are :mod:`pcavoid_cli.robot_options`.

The library (numpy) is imported when a command runs, not when ``--help`` is shown.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import click

from pcavoid_cli.option_groups import Decorator, choice_option, count_option, given_group, option_group

if TYPE_CHECKING:
    from pcavoid.frames.spec import GridOptions
    from pcavoid.runs.tasks import Execution

F = TypeVar("F", bound=Callable[..., Any])

#: The default of --max-configs (pcavoid.core.engine.DEFAULT_MAX_CONFIGS; not imported: numpy).
MAX_CONFIGS = 1000

#: The bound of --horizon, metres (pcavoid.core.sectors.MAX_HORIZON_M; not imported: numpy).
MAX_HORIZON_M = 10_000.0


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


def distance(
    what: str, *, zero: bool, at_most: float | None = None
) -> Callable[[click.Context, click.Parameter, Any], Any]:
    """A distance in metres: finite, and > 0 (or >= 0 with ``zero``), and not above ``at_most``
    when given; None (not given) passes."""

    def check(_ctx: click.Context, _param: click.Parameter, value: float | None) -> float | None:
        if value is None:
            return value
        if not (math.isfinite(value) and (value >= 0 if zero else value > 0)):
            raise click.BadParameter(
                f"{value:g}: {what} must be a finite number of metres {'>=' if zero else '>'} 0"
            )
        if at_most is not None and value > at_most:
            raise click.BadParameter(f"{value:g}: {what} must be at most {at_most:g} metres")
        return value

    return check


def grid_from_values(values: dict[str, Any], given: set[str]) -> GridOptions:
    """The grid options of the command line: those ``given``, ``None`` for the rest (the
    library's defaults equal the options' defaults: a test checks)."""
    from pcavoid.core import NoReturn, Reduction, Unknown, parse_kernel
    from pcavoid.core.clearance import Alignment
    from pcavoid.core.smoothing import Edge
    from pcavoid.frames.spec import GridOptions

    def has(key: str) -> bool:
        return key in given

    kernels = values["kernels"]
    return GridOptions(
        kernels=tuple(parse_kernel(s) for s in kernels) if has("kernels") and kernels else None,
        alpha=tuple(values["alpha"]) if has("alpha") else None,
        beta=tuple(values["beta"]) if has("beta") else None,
        sector_width=tuple(values["widths"]) if has("widths") else None,
        fov=values["fov"] if has("fov") else None,
        alignment=Alignment(values["alignment"]) if values["alignment"] else None,
        horizon=values["horizon"],
        edge=Edge(values["edge"]) if has("edge") else None,
        reduction=Reduction(values["reduction"]) if has("reduction") else None,
        unknown=Unknown(values["unknown"]) if has("unknown") else None,
        no_return=frozenset(NoReturn(v) for v in values["no_return"]) if values["no_return"] else None,
        safety_distance=values["safety_distance"] if has("safety_distance") else None,
        robot_width=values["robot_width"],
    )


def _numbers(name: str, what: str, help: str) -> Decorator:
    """A comma list of numbers >= 0, default 1."""
    return click.option(name, default="1", show_default=True, callback=_float_list(what), help=help)


GRID_OPTIONS: list[Decorator] = [
    click.option(
        "--kernel",
        "kernels",
        multiple=True,
        metavar="SPEC",
        help="Kernel NAME or NAME:key=value,... (repeatable; default: greedy and gaussian). "
        "Names: greedy, gaussian, rational, inverse-power, inverse-shifted, triangular, box; "
        "every kernel takes radius=N (default 4, 'inf' for none). Robust filters: erosion, median "
        "(k=1), trimmed (k=2, cut=1), over sectors i-k..i+k.",
    ),
    _numbers("--alpha", "alpha", "Range exponent of eq. 1 (comma list)."),
    _numbers("--beta", "beta", "Alignment exponent of eq. 1 (comma list)."),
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
        "--alignment",
        type=click.Choice(["abs", "forward"]),
        default=None,
        help="Eq. 1's alignment term: abs, the paper's |cos theta|^beta, or forward, max(0, cos theta)^beta "
        "(the same up to 180 deg) [default: abs up to --fov 180, forward wider; simulate: forward, about "
        "the goal].",
    ),
    click.option(
        "--horizon",
        type=float,
        default=None,
        callback=distance("the horizon", zero=False, at_most=MAX_HORIZON_M),
        help=f"Cap on sector ranges, metres, at most {MAX_HORIZON_M:g} [default: each scan's range_max].",
    ),
    choice_option(
        "--edge",
        choices=["truncate", "renormalize", "wrap"],
        help="Kernel at the edges of the view ('wrap' needs --fov 360).",
    ),
    choice_option(
        "--reduction",
        choices=["min", "mean", "median", "corridor"],
        help="How a sector's beams make its range (corridor: the free length of a --robot-width corridor "
        "along the sector's centre, from every beam).",
    ),
    click.option(
        "--robot-width",
        type=float,
        default=None,
        callback=distance("the robot width", zero=False),
        help="Corridor width, m, of --reduction corridor and of the sweep's clearance metrics [as wide as "
        "the robot: sweep's and simulate's --footprint, 0.33 for the Jackal; 0.33 in replay and report].",
    ),
    choice_option(
        "--unknown",
        choices=["blocked", "free"],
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
        callback=distance("the safety distance", zero=True),
        help="A chosen sector closer than this (m) is blocked.",
    ),
]

#: Shown by ``--help`` of every command that reads a grid; not part of the grid itself.
max_configs_option = count_option(
    "--max-configs",
    default=MAX_CONFIGS,
    help="Refuse a grid of more configurations than this, before any work (docs/metrics.md: "
    "what each costs).",
)


def grid_options(f: F) -> F:
    """``--kernel`` ... ``--safety-distance`` as ``grid`` (a GridOptions), and ``max_configs``."""
    return given_group("grid", GRID_OPTIONS, grid_from_values)(max_configs_option(f))


#: ``-o DIR``, the folder a sweep or a study writes into.
results_folder_option = click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path, file_okay=False),
    required=True,
    help="Folder for the results.",
)

format_option = choice_option(
    "--format", "fmt", choices=["png", "svg", "pdf"], help="Image format of the figures."
)


def _execution(values: dict[str, Any]) -> Execution:
    from pcavoid.runs.tasks import Execution

    shown = sys.stderr.isatty() if values["dashboard"] is None else values["dashboard"]
    return Execution(
        jobs=values["jobs"], scheduler=values["scheduler"], retries=values["retries"], dashboard=shown
    )


EXECUTION_OPTIONS: list[Decorator] = [
    count_option("--jobs", default=1, help="Tasks in parallel processes of this machine."),
    click.option(
        "--scheduler",
        metavar="ADDRESS",
        default=None,
        help="Run the tasks on Dask instead: tcp://HOST:8786 (a running `dask scheduler`), or"
        ' local:N (a LocalCluster of N one-thread workers). Needs pip install "pcavoid[dask]",'
        " and the same pcavoid on every worker.",
    ),
    click.option(
        "--dashboard/--no-dashboard",
        default=None,
        help="With --scheduler local:N: serve Dask's dashboard and print its address (about"
        " 1 s more to start). Default: when stderr is a terminal.",
    ),
    count_option(
        "--retries",
        default=2,
        minimum=0,
        help="Run a failing task again this many times before recording its error.",
    ),
]

#: ``--resume``: not part of how the tasks run, but of what the command does with its folder.
resume_option = click.option(
    "--resume",
    is_flag=True,
    help="Complete an interrupted run into the same -o folder: finished tasks are kept.",
)


def execution_options(f: F) -> F:
    """``--jobs``, ``--scheduler``, ``--dashboard``, ``--retries`` and ``--resume`` (sweep and
    simulate), as one ``execution`` (:class:`pcavoid.runs.tasks.Execution`) and ``resume`` argument."""
    return option_group("execution", EXECUTION_OPTIONS, _execution)(resume_option(f))
