"""The robot's options, defined once for every command that has a robot (``sweep``, ``simulate``).

- :func:`robot_options`: ``--footprint``, ``--v-max``, ``--w-max`` and the controller's
  ``--k-w``, ``--d-stop``, ``--d-slow`` as one :class:`pcavoid.frames.spec.RobotOptions` (``robot``),
  holding only what the command line gave (its :meth:`~pcavoid.frames.spec.RobotOptions.robot` and
  :meth:`~pcavoid.frames.spec.RobotOptions.controller` fill in BARN's Jackal: the options' defaults,
  a test checks);
- :data:`no_robot_option`: ``replay`` and ``report`` have no robot: a ``--footprint`` there is
  refused with a pointer to ``--body`` (the self-filter, which it used to be).

Kept apart from :mod:`pcavoid_cli.options` (the grid and source groups) only for its size.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeVar

import click

from pcavoid_cli.option_groups import Decorator, given_group, outline

if TYPE_CHECKING:
    from pcavoid.core.robot import Footprint
    from pcavoid.frames.spec import RobotOptions

F = TypeVar("F", bound=Callable[..., Any])

#: The outline's forms, as the options' metavar shows them.
OUTLINE = "LENGTHxWIDTH|RADIUS"


def _bounded(unit: str, *, zero: bool = False, top: float = math.inf) -> Callable[..., float]:
    """A finite number > 0 (>= 0 with ``zero``) and at most ``top``, in ``unit``."""

    def check(_ctx: click.Context, _param: click.Parameter, value: float) -> float:
        if not (math.isfinite(value) and (value >= 0 if zero else value > 0) and value <= top):
            most = f", at most {top:g}" if math.isfinite(top) else ""
            sign = ">=" if zero else ">"
            raise click.BadParameter(f"{value:g}: expected a number of {unit} {sign} 0{most}")
        return value

    return check


def _number(
    name: str, default: float, unit: str, text: str, shown: str | None = None, **bounds: Any
) -> Decorator:
    return click.option(
        name,
        type=float,
        default=default,
        show_default=shown or True,
        callback=_bounded(unit, **bounds),
        help=f"{text}, {unit}.",
    )


ROBOT_OPTIONS: list[Decorator] = [
    click.option(
        "--footprint",
        default="0.42x0.33",
        show_default=True,
        metavar=OUTLINE,
        callback=outline("footprint"),
        help="The robot's outline about its centre, m: LENGTHxWIDTH (a rectangle, x ahead) or a radius "
        "(a circle). What collides in simulate; what the sweep's metrics measure with. The corridors of the "
        "clearance metrics and of --reduction corridor are as wide (unless --robot-width).",
    ),
    _number("--v-max", 2.0, "m/s", "Top speed", top=50.0),
    _number("--w-max", math.pi, "rad/s", "Top turn rate", "pi", top=50.0),
    _number("--k-w", 2.0, "1/s", "The controller's turn gain: w = k_w * heading"),
    _number("--d-stop", 0.3, "m", "Range of the chosen sector at which the robot stops", zero=True),
    _number("--d-slow", 2.0, "m", "Range over which it slows down to a stop"),
]


def robot_from_values(values: dict[str, Any], given: set[str]) -> RobotOptions:
    """The robot options of the command line: those ``given``, ``None`` for the rest."""
    from pcavoid.frames.spec import RobotOptions

    footprint: Footprint | None = values["footprint"] if "footprint" in given else None
    names = ("v_max", "w_max", "k_w", "d_stop", "d_slow")
    limits = {k: float(values[k]) if k in given else None for k in names}
    return RobotOptions(footprint=footprint, **limits)


def robot_options(f: F) -> F:
    """``--footprint``, ``--v-max``, ``--w-max``, ``--k-w``, ``--d-stop``, ``--d-slow`` as
    ``robot`` (a :class:`pcavoid.frames.spec.RobotOptions`)."""
    return given_group("robot", ROBOT_OPTIONS, robot_from_values)(f)


def _no_robot(ctx: click.Context, _param: click.Parameter, value: str | None) -> None:
    if value is not None:
        raise click.BadParameter(
            f"{ctx.info_name} has no robot model (--footprint is the robot's outline in sweep and simulate);"
            f" to drop the robot's own returns, use --body {OUTLINE}"
        )


#: ``--footprint`` where there is no robot (replay, report): refused, pointing at ``--body``.
no_robot_option = click.option("--footprint", hidden=True, expose_value=False, callback=_no_robot)
