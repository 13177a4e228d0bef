"""Where a replay's decisions go, chosen by the output's suffix: one table of writers.

Each entry opens its output atomically (nothing half-written is left behind as if complete)
and hands back a :class:`~pcavoid.outputs.contract.Sink`: ``write(result)`` per evaluated
batch, ``rows`` written so far.
``.csv``, ``.jsonl`` and ``.ndjson`` are the decision table (:mod:`pcavoid.outputs.decision_table`);
other formats register here (:func:`register_sink`).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager as ContextManager
from pathlib import Path

from pcavoid.errors import ConfigError
from pcavoid.outputs.contract import Sink, SinkContext

#: suffix -> (what it is, opener): the opener makes the output at ``path`` atomically.
Opener = Callable[[Path, SinkContext], ContextManager[Sink]]
SINKS: dict[str, tuple[str, Opener]] = {}


def register_sink(suffixes: tuple[str, ...], what: str, opener: Opener) -> None:
    for suffix in suffixes:
        SINKS[suffix.lower()] = (what, opener)


def suffixes() -> list[str]:
    return sorted(SINKS)


def open_sink(path: Path, context: SinkContext) -> ContextManager[Sink]:
    """The writer for ``path``'s suffix; :class:`ConfigError` for a suffix no writer takes."""
    entry = SINKS.get(path.suffix.lower())
    if entry is None:
        raise ConfigError(f"{path}: output format is chosen by suffix; use {', '.join(suffixes())}")
    if context.with_source and path.suffix.lower() != ".mcap":
        raise ConfigError(f"{path}: --with-source copies the log into an MCAP output: use -o FILE.mcap")
    return entry[1](path, context)


@contextlib.contextmanager
def _table(path: Path, context: SinkContext) -> Iterator[Sink]:
    from pcavoid.outputs.decision_table import DecisionWriter, format_for
    from pcavoid.outputs.files import atomic_output

    fmt = format_for(path)
    with atomic_output(path) as stream:
        yield DecisionWriter(stream, fmt, context.run.configs)


register_sink((".csv",), "CSV decision table", _table)
register_sink((".jsonl", ".ndjson"), "JSON Lines decision table", _table)


@contextlib.contextmanager
def _foxglove(path: Path, context: SinkContext) -> Iterator[Sink]:
    from pcavoid.outputs.foxglove.writer import (
        open_foxglove,  # here: a CSV replay loads no protobuf (start-up)
    )

    with open_foxglove(path, context) as sink:
        yield sink


register_sink((".mcap",), "MCAP for Foxglove and Lichtblick (scan, arrows, decision records)", _foxglove)


def _parquet(path: Path, context: SinkContext) -> ContextManager[Sink]:
    from pcavoid.outputs.parquet import open_decisions  # pyarrow only when a .parquet is written

    return open_decisions(path, context)


register_sink((".parquet",), "Parquet decision table", _parquet)
