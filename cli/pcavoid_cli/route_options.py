"""``pcavoid simulate``'s routes: ``--routes TRACK`` and how routes are taken along it, and the
WORLDS that mean a route study (a map with ``--routes``, or a log).

- :func:`route_options`: ``--routes``, ``--route-min``, ``--route-max``, ``--route-spacing`` and
  ``--routes-max`` as one :class:`RouteArgs` (``routes``);
- :func:`route_study`: the route study that WORLDS and those options ask for, or ``None`` for
  any other study (worlds files, BARN, a map with ``--start`` and ``--goal``).

Kept apart from :mod:`pcavoid_cli.simulate_cmd` for its size; pcavoid is imported only when a
route study runs (start-up).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import click

from pcavoid_cli.option_groups import Decorator, count_option, given_group

if TYPE_CHECKING:
    from pcavoid.core.robot import Footprint
    from pcavoid.studies.routes import RouteStudy

F = TypeVar("F", bound=Callable[..., Any])

#: The suffixes of a log file given as WORLDS (a ROS 2 bag is its folder).
LOG_SUFFIXES = (".mcap", ".bag")


@dataclass(frozen=True)
class RouteArgs:
    """What the route options say: the trajectory (``--routes``; None: not given) and how
    routes are taken along it (:class:`pcavoid.studies.routes.RouteOptions`)."""

    track: Path | None
    min_length: float
    max_length: float
    spacing: float
    max_routes: int
    given: frozenset[str] = frozenset()  # the options the command line set


def _metres(_ctx: click.Context, _param: click.Parameter, value: float) -> float:
    if not (math.isfinite(value) and 0 < value <= 1e6):
        raise click.BadParameter(f"{value:g}: expected a positive number of metres, at most 1e6")
    return value


def _length(name: str, default: float, text: str) -> Decorator:
    return click.option(
        name, type=float, default=default, show_default=True, callback=_metres, help=f"{text}, m."
    )


ROUTE_OPTIONS: list[Decorator] = [
    click.option(
        "--routes",
        "track",
        type=click.Path(path_type=Path),
        default=None,
        metavar="TRACK",
        help="Drive the routes the robot drove, in the map given as WORLDS: start and goal pairs taken "
        "along TRACK (trajectory.csv as `pcavoid map` writes it, a TUM file, or a log with poses), in "
        "the map's frame. The map's unknown cells are walls.",
    ),
    _length("--route-min", 5.0, "A route's goal lies at least this much path ahead of its start"),
    _length("--route-max", 10.0, "... and at most this much (less only at the trajectory's end)"),
    _length("--route-spacing", 5.0, "Path between the starts of two routes"),
    count_option(
        "--routes-max",
        default=50,
        maximum=100_000,
        help="The most routes: when more are free, as many spread evenly along the trajectory.",
    ),
]


def route_options(f: F) -> F:
    """The route options as ``routes`` (a :class:`RouteArgs`)."""

    def build(v: dict[str, Any], given: set[str]) -> RouteArgs:
        names = frozenset("--" + n.replace("_", "-") for n in given if n != "track")
        return RouteArgs(
            v["track"], v["route_min"], v["route_max"], v["route_spacing"], v["routes_max"], names
        )

    return given_group("routes", ROUTE_OPTIONS, build)(f)


def is_log(spec: str) -> bool:
    """Whether a WORLDS argument names a log: a folder (a ROS 2 bag), an MCAP file, a ROS 1 bag."""
    path = Path(spec)
    return path.is_dir() or path.suffix.lower() in LOG_SUFFIXES


def route_study(
    worlds: Sequence[str],
    args: RouteArgs,
    footprint: Footprint,
    *,
    max_obstacles: int,
    pose_given: bool,
) -> RouteStudy | None:
    """The route study WORLDS and ``args`` ask for: ``MAP.yaml --routes TRACK``, or a log
    (its map built first); ``None`` for any other study (where a ``--route-*`` option given is
    refused: it would mean nothing). ``pose_given``: ``--start`` or ``--goal`` was given
    (refused in a route study)."""
    from pcavoid.errors import ConfigError
    from pcavoid.studies.routes import RouteOptions, load_routes, log_routes

    logs = [w for w in worlds if is_log(w)]
    if args.track is None and not logs:
        if args.given:
            raise ConfigError(
                f"{sorted(args.given)[0]} is for a route study:"
                " give --routes TRACK with a map, or a log as WORLDS"
            )
        return None
    if len(worlds) != 1:
        raise ConfigError(
            "a route study drives one map: give one WORLDS (MAP.yaml with --routes TRACK, or a log)"
            f", not {len(worlds)}"
        )
    if pose_given:
        raise ConfigError(
            "a route study takes its starts and goals from the trajectory: drop --start and --goal"
        )
    options = RouteOptions(args.min_length, args.max_length, args.spacing, args.max_routes)
    spec = worlds[0]
    if logs:
        if args.track is not None:
            raise ConfigError(f"{spec}: a log's routes are its own trajectory; drop --routes")
        return log_routes(spec, footprint, options, max_obstacles=max_obstacles)
    if Path(spec).suffix.lower() not in (".yaml", ".yml"):
        raise ConfigError(
            f"{spec}: --routes takes the routes in a map: give its map_server MAP.yaml as WORLDS"
        )
    assert args.track is not None
    return load_routes(spec, args.track, footprint, options, max_obstacles=max_obstacles)
