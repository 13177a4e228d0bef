"""The plumbing of the shared option groups (:mod:`pcavoid_cli.options`,
:mod:`pcavoid_cli.source_options`, :mod:`pcavoid_cli.robot_options`): a group of click options
handed to a command as one record (:func:`option_group`), or as a record of only what the command
line gave (:func:`given_group`); the option of fixed choices and of a count, each defined once
(:func:`choice_option`, :func:`count_option`); and the outline callback of ``--footprint`` and ``--body``."""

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


def on_command_line(names: Sequence[str]) -> set[str]:
    """Which of the current command's parameters the command line (or the environment) set."""
    ctx = click.get_current_context()
    sources = (click.core.ParameterSource.COMMANDLINE, click.core.ParameterSource.ENVIRONMENT)
    return {n for n in names if ctx.get_parameter_source(n) in sources}


def given_group(
    name: str, options: Sequence[Decorator], build: Callable[[dict[str, Any], set[str]], Any]
) -> Callable[[F], F]:
    """:func:`option_group` for a record that holds only what the command line gave:
    ``build(values, given)``, ``given`` the names of the options the command line set
    (:func:`on_command_line`)."""
    return option_group(name, options, lambda values: build(values, on_command_line(list(values))))


def choice_option(*names: str, choices: list[str], help: str, default: str | None = None) -> Callable[[F], F]:
    """An option of fixed ``choices``, shown with its default: ``default``, or the first."""
    chosen = choices[0] if default is None else default
    return click.option(*names, type=click.Choice(choices), default=chosen, show_default=True, help=help)


def count_option(
    *names: str, default: int, help: str, minimum: int = 1, maximum: int | None = None
) -> Callable[[F], F]:
    """A whole number from ``minimum`` (up to ``maximum``), shown with its default."""
    return click.option(
        *names, type=click.IntRange(minimum, maximum), default=default, show_default=True, help=help
    )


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
