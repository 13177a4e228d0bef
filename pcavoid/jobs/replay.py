"""Replay a log: read, decode, evaluate every configuration, hand each batch to the sinks.

The one function here, :func:`replay`, is what the ``replay`` command (and later reports and
sweeps) call; it knows nothing of click or files beyond the log.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.engine import BatchResult, Evaluator, GroupWork
from pcavoid.core.records import Batch
from pcavoid.core.summary import ConfigSummary, SummaryAccumulator
from pcavoid.errors import LogError
from pcavoid.frames.pipeline import open_frames, refuse_damaged
from pcavoid.frames.spec import DEFAULT_SOURCE, RunSpec, Source
from pcavoid.io.reader import ReadProblems

#: What a replay feeds each evaluated batch to (a writer's ``write``, a keeper, a progress bar);
#: not the outputs' ``Sink`` protocol (:mod:`pcavoid.outputs.contract`), whose ``write`` is one.
BatchCallback = Callable[[BatchResult], None]
Observer = Callable[[GroupWork], None]


@dataclass
class ReplayOutcome:
    """What a replay did: per-topic summaries, and what it skipped (by kind, with counts)."""

    path: Path
    topics: list[str]
    frames: int = 0
    readings: int = 0
    dropped_nan: int = 0
    dropped_out_of_range: int = 0
    summaries: dict[str, list[ConfigSummary]] = field(default_factory=dict)
    problems: dict[str, int] = field(default_factory=dict)
    notes: dict[str, int] = field(default_factory=dict)

    @property
    def lost(self) -> bool:
        """True when the log itself lost something: messages, chunks or records that could not be
        read (the CLI then exits 3). Invalid readings (NaN, out of range) are data, not losses."""
        return bool(self.problems)

    @property
    def invalid_readings(self) -> int:
        """Readings in the field of view dropped as invalid (NaN, or outside the sensor's limits)."""
        return self.dropped_nan + self.dropped_out_of_range

    def warnings(self) -> list[str]:
        """One line per kind of loss or oddity in the log (not the invalid readings: see
        :meth:`readings_line` and :meth:`readings_note`)."""
        return [
            f"{self.path}: {n} {kind}" if n > 1 else f"{self.path}: {kind}"
            for kind, n in [*self.problems.items(), *self.notes.items()]
        ]

    def add_problems(self, problems: ReadProblems) -> None:
        """What another reading of the same log met (``--with-source``'s copy of its other
        topics): a kind both readings met counts once, with the larger count (a damaged chunk is
        one chunk, and the losses are counted per topic)."""
        for mine, theirs in ((self.problems, problems.counts), (self.notes, problems.notes)):
            for kind, n in theirs.items():
                mine[kind] = max(mine.get(kind, 0), n)

    def _invalid_parts(self) -> str:
        parts = [f"{self.dropped_nan} NaN"] if self.dropped_nan else []
        if self.dropped_out_of_range:
            parts.append(f"{self.dropped_out_of_range} outside [range_min, range_max]")
        return ", ".join(parts)

    def readings_line(self) -> str:
        """The readings in the field of view and the invalid ones dropped, for the summary."""
        if not self.invalid_readings:
            return f"readings: {self.readings} in the field of view, none invalid"
        share = self.invalid_readings / max(self.readings, 1)
        return (
            f"readings: {self.readings} in the field of view, {self.invalid_readings} invalid "
            f"({share:.1%}) dropped: {self._invalid_parts()}"
        )

    def readings_note(self) -> str | None:
        """At most one line for stderr about the invalid readings (``None`` when there are none)."""
        if not self.invalid_readings:
            return None
        share = self.invalid_readings / max(self.readings, 1)
        hint = "; pass --no-return nan if the driver means 'no return'" if self.dropped_nan else ""
        return (
            f"{self.path}: {self.invalid_readings} of {self.readings} readings ({share:.1%}) were invalid "
            f"and dropped ({self._invalid_parts()}){hint}"
        )


def replay_batches(
    batches: Iterable[Batch],
    evaluator: Evaluator,
    outcome: ReplayOutcome,
    sinks: Sequence[BatchCallback] = (),
    goal: Callable[[Batch], NDArray[np.float64] | None] | None = None,
    observers: Sequence[Observer] = (),
) -> Iterator[BatchResult]:
    """Evaluate a stream of batches, update ``outcome`` and feed ``sinks``; yields each result.

    ``goal`` gives the goal's bearings of a batch's frames (:meth:`Frames.goal_bearings`).
    ``observers`` are called with each width group's :class:`GroupWork` (P and Q) of a batch,
    before the sinks get its result (the MCAP writer's records carry P and Q)."""
    accumulators: dict[str, SummaryAccumulator] = {}
    n_cfg = len(evaluator.configs)

    def observe(work: GroupWork) -> None:
        for observer in observers:
            observer(work)

    watch = observe if observers else None
    for result in (evaluator.evaluate(b, goal=goal(b) if goal else None, observe=watch) for b in batches):
        topic = result.batch.topic
        acc = accumulators.get(topic)
        if acc is None:
            acc = accumulators[topic] = SummaryAccumulator(topic, n_cfg)
        acc.update(result)
        outcome.frames += len(result.batch)
        outcome.readings += result.readings
        outcome.dropped_nan += result.dropped_nan
        outcome.dropped_out_of_range += result.dropped_out_of_range
        for sink in sinks:
            sink(result)
        yield result
    for topic, acc in accumulators.items():
        outcome.summaries[topic] = acc.summaries()


def replay(
    path: str | Path,
    run: RunSpec,
    source: Source = DEFAULT_SOURCE,
    *,
    sinks: Sequence[BatchCallback] = (),
    observers: Sequence[Observer] = (),
) -> ReplayOutcome:
    """Replay the scan topics of the log at ``path`` under every configuration of ``run``.

    Args:
        path: an MCAP file, a ROS 1 bag, or a ROS 2 bag folder.
        run: the configurations (e.g. from :meth:`pcavoid.frames.spec.GridOptions.run`) and settings.
        source: which topics and window to read, and how (:class:`pcavoid.frames.spec.Source`).
        sinks: called with each :class:`BatchResult` as it is computed (e.g. a table writer).
        observers: called with each width group's :class:`GroupWork` (R, P, Q) of a batch.

    Raises:
        LogError: the log cannot be read, or has no (or several, and none chosen) scan topics;
            or, with ``source.strict``, it is damaged.
    """
    evaluator = Evaluator(run.configs, run.settings)
    with open_frames(path, source, batch_frames=evaluator.batch_frames()) as frames:
        outcome = ReplayOutcome(Path(path), list(frames.streams))
        for _ in replay_batches(frames, evaluator, outcome, sinks, frames.goal_bearings, observers):
            pass
        outcome.problems.update(frames.problems.counts)
        outcome.notes.update(frames.problems.notes)
        if source.strict:
            refuse_damaged(path, outcome.problems)
        if outcome.frames == 0:
            raise LogError(f"{path}: no scans to replay{frames.empty_reason(source)}")
    for name in outcome.topics:
        outcome.summaries.setdefault(name, [])
    return outcome
