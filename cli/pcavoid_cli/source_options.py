"""The source options: how a log is read, defined once and made into one record.

- :func:`source_options`: ``--topic``, ``--start``/``--end``, ``--strict``, the mounts,
  ``--z-min``/``--z-max``, fusion and the self-filter (``--body``, ``--min-range``) as a
  :class:`pcavoid.frames.spec.Source` (``source``);
- :func:`mount_options`: the mounts and ``--max-beams`` alone (``info``).

Kept apart from :mod:`pcavoid_cli.options` (the grid, format, folder and execution options) for
its size. The library (numpy) is imported when a command runs, not when ``--help`` is shown.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import click

from pcavoid.io.limits import DEFAULT_MAX_BEAMS
from pcavoid_cli.option_groups import Decorator, count_option, option_group, outline
from pcavoid_cli.options import distance

if TYPE_CHECKING:
    from pcavoid.core.fused import Body
    from pcavoid.frames.spec import Source

F = TypeVar("F", bound=Callable[..., Any])


def _height(_ctx: click.Context, _param: click.Parameter, value: float) -> float:
    if math.isnan(value):
        raise click.BadParameter("nan: a height must be a number of metres (or -inf/inf for no limit)")
    return value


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
    count_option(
        "--max-beams",
        default=DEFAULT_MAX_BEAMS,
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
