"""The plumbing of the shared option groups (:mod:`pcavoid_cli.options`,
:mod:`pcavoid_cli.robot_options`): a group of click options handed to a command as one record,
which of them the command line gave, and the outline callback of ``--footprint`` and ``--body``."""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import click

F = TypeVar("F", bound=Callable[..., Any])
Decorator = Callable[[Callable[..., Any]], Callable[..., Any]]


def option_group(
    name: str, options: Sequence[Decorator], build: Callable[[dict[str, Any]], Any]
) -> Callable[[F], F]:
    """A decorator adding ``options`` to a command and handing it ``build(values)`` as ``name``
    instead of the options' values (one keyword per option)."""

    def probe() -> None: ...

    for option in options:
        option(probe)
    keys = [p.name for p in getattr(probe, "__click_params__", []) if p.name]

    def decorate(f: F) -> F:
        @functools.wraps(f)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            values = {k: kwargs.pop(k) for k in keys}
            kwargs[name] = build(values)
            return f(*args, **kwargs)

        command: Callable[..., Any] = wrapper
        for option in reversed(options):
            command = option(command)
        return command  # type: ignore[return-value]

    return decorate


def given(names: Sequence[str]) -> set[str]:
    """Which of the current command's parameters the command line (or the environment) set."""
    ctx = click.get_current_context()
    sources = (click.core.ParameterSource.COMMANDLINE, click.core.ParameterSource.ENVIRONMENT)
    return {n for n in names if ctx.get_parameter_source(n) in sources}


def outline(kind: str) -> Callable[[click.Context, click.Parameter, Any], Any]:
    """A click callback reading ``LENGTHxWIDTH`` or a radius into ``kind`` (``"footprint"``:
    :class:`pcavoid.core.robot.Footprint`; ``"body"``: :class:`pcavoid.core.fused.Body`);
    ``None`` (not given) passes."""

    def convert(_ctx: click.Context, param: click.Parameter, value: str | None) -> Any:
        if value is None:
            return None
        from pcavoid.core.fused import Body
        from pcavoid.core.robot import Footprint
        from pcavoid.errors import ConfigError

        make: type[Body] | type[Footprint] = Footprint if kind == "footprint" else Body
        try:
            return make.parse(value, kind)
        except ConfigError as err:
            raise click.BadParameter(str(err).removeprefix(f"{kind} ")) from None

    return convert
