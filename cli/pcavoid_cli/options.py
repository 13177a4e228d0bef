"""The option groups the commands share, each defined once and made into one record.

- :func:`grid_options`: ``--kernel``, ``--alpha``, ... as a :class:`pcavoid.frames.spec.GridOptions`
  (``grid``), holding only what the command line gave, and ``--max-configs``;
- :func:`source_options`: ``--topic``, ``--start``/``--end``, ``--strict``, the mounts,
  ``--z-min``/``--z-max``, fusion and the self-filter (``--body``, ``--min-range``) as a
  :class:`pcavoid.frames.spec.Source` (``source``);
  :func:`mount_options` is the mounts and ``--max-beams`` alone (``info``);
- :data:`format_option`: ``--format`` of the drawing commands;
- the robot's options (``--footprint``, ``--v-max``, ...) are :mod:`pcavoid_cli.robot_options`.

The library (numpy) is imported when a command runs, not when ``--help`` is shown.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import click

from pcavoid.io.limits import DEFAULT_MAX_BEAMS
from pcavoid_cli.option_groups import Decorator, given, option_group, outline

if TYPE_CHECKING:
    from pcavoid.core.fused import Body
    from pcavoid.frames.spec import GridOptions, Source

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


def _height(_ctx: click.Context, _param: click.Parameter, value: float) -> float:
    if math.isnan(value):
        raise click.BadParameter("nan: a height must be a number of metres (or -inf/inf for no limit)")
    return value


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


def _choice(name: str, choices: list[str], help: str) -> Decorator:
    """An option of fixed choices, the first the default."""
    return click.option(name, type=click.Choice(choices), default=choices[0], show_default=True, help=help)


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
    _choice(
        "--edge",
        ["truncate", "renormalize", "wrap"],
        "Kernel at the edges of the view ('wrap' needs --fov 360).",
    ),
    _choice(
        "--reduction",
        ["min", "mean", "median", "corridor"],
        "How a sector's beams make its range (corridor: the free length of a --robot-width corridor "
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
    _choice(
        "--unknown", ["blocked", "free"], "A sector with no valid reading: blocked (R=0) or free (R=horizon)."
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
max_configs_option = click.option(
    "--max-configs",
    type=click.IntRange(min=1),
    default=MAX_CONFIGS,
    show_default=True,
    help="Refuse a grid of more configurations than this, before any work (docs/metrics.md: "
    "what each costs).",
)


def grid_options(f: F) -> F:
    """``--kernel`` ... ``--safety-distance`` as ``grid`` (a GridOptions), and ``max_configs``."""
    group = option_group("grid", GRID_OPTIONS, lambda v: grid_from_values(v, given(list(v))))
    return group(max_configs_option(f))


MOUNT_OPTIONS: list[Decorator] = [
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
        "--tf-topic",
        "tf_topics",
        multiple=True,
        help="TF topic to read instead of /tf and /tf_static (repeatable; e.g. /robot/tf, which brings "
        "/robot/tf_static).",
    ),
    click.option(
        "--max-beams",
        type=click.IntRange(min=1),
        default=DEFAULT_MAX_BEAMS,
        show_default=True,
        help="Scans with more beams are skipped and counted (exit 3); raise it for a dense 3D lidar as a "
        "scan.",
    ),
]

WINDOW_OPTIONS: list[Decorator] = [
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
    click.option(
        "--fuse",
        is_flag=True,
        help="One frame from every scan, cloud and Range source (or those named by --topic), about the "
        "base frame's origin, through each sensor's full mount (docs/decisions.md, 'Fusion').",
    ),
    click.option(
        "--clock", default=None, help="With --fuse: the topic whose messages make the frames [the fastest]."
    ),
    click.option(
        "--stale",
        type=float,
        default=1.5,
        show_default=True,
        help="With --fuse: a source's latest reading older than this many of its periods is left out.",
    ),
    click.option(
        "--body",
        default=None,
        metavar="LENGTHxWIDTH|RADIUS",
        callback=lambda ctx, param, value: _body(ctx, param, value),
        help="The robot's body about the base frame, m: LENGTHxWIDTH or a radius; readings inside it are its "
        "own returns: dropped and counted (fuses) [the --layout's body].",
    ),
    click.option(
        "--reference-point",
        default=None,
        metavar="X,Y",
        help="With --fuse: the point of the base frame (m) that sectors are taken about [0,0] (fuses).",
    ),
    click.option(
        "--min-range",
        type=float,
        default=0.0,
        callback=distance("--min-range", zero=True),
        help="Readings nearer their sensor than this (m) are the robot's own body: dropped (fuses).",
    ),
    click.option(
        "--goal-topic",
        default=None,
        help="PoseStamped goal topic (as `pcavoid simulate` logs /goal_pose): eq. 1's alignment is taken "
        "from the goal's bearing, with the robot's pose from /tf, as the closed loop decides.",
    ),
]


def source_from_values(values: dict[str, Any]) -> Source:
    """The :class:`Source` of the options (a window, topics and height band where they exist)."""
    from pcavoid.frames.spec import Source

    layout = values["layout"]
    mounts: dict[str, Any] = {}
    if layout is not None:
        from pcavoid.io.layout import load_layout

        mounts = load_layout(layout)
    return Source(
        topics=tuple(values.get("topics", ())),
        start=values.get("start"),
        end=values.get("end"),
        strict=bool(values.get("strict", False)),
        mounts=mounts,
        base_frame=values["base_frame"],
        z_band=(values.get("z_min", -math.inf), values.get("z_max", math.inf)),
        max_beams=values["max_beams"],
        tf_topics=tuple(values.get("tf_topics") or ()),
        goal_topic=values.get("goal_topic") or None,
        fuse=bool(values.get("fuse", False)),
        clock=values.get("clock") or None,
        stale=float(values.get("stale", 1.5)),
        body=values.get("body") or _layout_body(layout),
        min_range=float(values.get("min_range") or 0.0),
        reference_point=_point(values.get("reference_point")),
    )


def _point(text: str | None) -> tuple[float, float]:
    from pcavoid.errors import ConfigError

    if not text:
        return (0.0, 0.0)
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError as err:
        raise ConfigError(f"--reference-point {text!r}: expected X,Y in metres") from err
    return (x, y)


def _layout_body(layout: Path | None) -> Body | None:
    if layout is None:
        return None
    from pcavoid.io.layout import load_body

    return load_body(layout)


def _body(ctx: click.Context, param: click.Parameter, value: str | None) -> Body | None:
    """``--body``, read as the robot's outline is (:func:`pcavoid_cli.option_groups.outline`)."""
    body: Body | None = outline("body")(ctx, param, value)
    return body


def source_options(f: F) -> F:
    """The options of how a log is read (window, topics, strictness, mounts, heights), as
    ``source`` (a Source)."""
    return option_group("source", [*WINDOW_OPTIONS, *MOUNT_OPTIONS], source_from_values)(f)


def mount_options(f: F) -> F:
    """The mounts (``--layout``, ``--base-frame``) and ``--max-beams``, as ``source``."""
    return option_group("source", MOUNT_OPTIONS, source_from_values)(f)


#: ``-o DIR``, the folder a sweep or a study writes into.
results_folder_option = click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path, file_okay=False),
    required=True,
    help="Folder for the results.",
)

format_option = click.option(
    "--format",
    "fmt",
    type=click.Choice(["png", "svg", "pdf"]),
    default="png",
    show_default=True,
    help="Image format of the figures.",
)


def execution_options(f: F) -> F:
    """``--jobs``, ``--scheduler``, ``--dashboard``, ``--retries`` and ``--resume`` (sweep and
    simulate), as one ``execution`` (:class:`pcavoid.runs.tasks.Execution`) and ``resume`` argument."""

    @functools.wraps(f)
    def wrapper(
        *args: Any, jobs: int, scheduler: str | None, retries: int, dashboard: bool | None, **kwargs: Any
    ) -> Any:
        import sys

        from pcavoid.runs.tasks import Execution

        shown = sys.stderr.isatty() if dashboard is None else dashboard
        execution = Execution(jobs=jobs, scheduler=scheduler, retries=retries, dashboard=shown)
        return f(*args, execution=execution, **kwargs)

    options = [
        click.option(
            "--jobs",
            type=click.IntRange(min=1),
            default=1,
            show_default=True,
            help="Tasks in parallel processes of this machine.",
        ),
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
        click.option(
            "--retries",
            type=click.IntRange(min=0),
            default=2,
            show_default=True,
            help="Run a failing task again this many times before recording its error.",
        ),
        click.option(
            "--resume",
            is_flag=True,
            help="Complete an interrupted run into the same -o folder: finished tasks are kept.",
        ),
    ]
    for option in reversed(options):
        wrapper = option(wrapper)
    return wrapper  # type: ignore[return-value]
