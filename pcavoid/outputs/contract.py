"""The sink contract: what a replay hands its outputs, and what an output must offer back.

Below every writer and the registry that picks one (:mod:`pcavoid.outputs.registry`), so that a
writer names the contract without importing the registry that imports it. The contract is
a shape, not a base class: :class:`Sink` is a Protocol (a ``write(result)`` and a ``rows``
count); a sink that also wants each batch's P and Q offers ``observe_group``
(:func:`observers_of`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from pcavoid.core.engine import BatchResult, GroupWork
from pcavoid.frames.spec import RunSpec


class Sink(Protocol):
    """A replay sink that counts what it wrote."""

    rows: int

    def write(self, result: BatchResult) -> None: ...


def observers_of(sink: object) -> list[Callable[[GroupWork], None]]:
    """``[sink.observe_group]`` for a sink that wants each batch's P and Q (the MCAP writer),
    else none: pass them as the replay's ``observers``."""
    observe = getattr(sink, "observe_group", None)
    return [observe] if callable(observe) else []


@dataclass(frozen=True)
class SinkContext:
    """What a writer may need besides the results: the run and the log replayed, whether
    the log's other topics go into the output too (``--with-source``: MCAP only), and whether
    a loss in them refuses the output (``--strict``)."""

    run: RunSpec
    log: Path
    with_source: bool = False
    strict: bool = False
