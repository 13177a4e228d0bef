"""Replay a log: read, decode, evaluate every configuration, hand each batch to the sinks.

The one function here, :func:`replay`, is what the ``replay`` command (and later reports and
sweeps) call; it knows nothing of click or files beyond the log.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from pcavoid.core.engine import BatchResult, Config, Evaluator, Settings
from pcavoid.core.records import Batch, Mount
from pcavoid.core.summary import ConfigSummary, SummaryAccumulator
from pcavoid.errors import ConfigError, LogError
from pcavoid.io.batching import Batcher
from pcavoid.io.limits import DEFAULT_MAX_BEAMS
from pcavoid.io.scans import select_sources
from pcavoid.io.sonar import SonarFramer, check_mounts, ring_label
from pcavoid.io.sources import LogReader, TopicInfo, open_log
from pcavoid.prefetch import prefetch
from pcavoid.timespec import parse_time

Sink = Callable[[BatchResult], None]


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


def resolve_window(reader: LogReader, start: str | None, end: str | None) -> tuple[int | None, int | None]:
    """``--start``/``--end`` texts as a half-open window ``[start, end)`` of log times (ns)."""
    need_origin = any(t is not None and t.strip().startswith("+") for t in (start, end))
    origin = reader.start_ns if need_origin else None
    lo = parse_time(start, origin) if start is not None else None
    hi = parse_time(end, origin) if end is not None else None
    if lo is not None and hi is not None and hi < lo:
        raise ConfigError(f"the window ends before it starts (--start {start} is after --end {end})")
    return lo, hi


def replay_batches(
    batches: Iterable[Batch],
    evaluator: Evaluator,
    outcome: ReplayOutcome,
    sinks: Sequence[Sink] = (),
) -> Iterator[BatchResult]:
    """Evaluate a stream of batches, update ``outcome`` and feed ``sinks``; yields each result."""
    accumulators: dict[str, SummaryAccumulator] = {}
    n_cfg = len(evaluator.configs)
    for result in (evaluator.evaluate(b) for b in batches):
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


def log_mounts(
    reader: LogReader, base_frame: str | None, overrides: Mapping[str, Mount] | None = None
) -> dict[str, Mount]:
    """Mounts from the log's TF (up to ``base_frame``), overridden by ``overrides`` (a layout)."""
    from pcavoid.io.tf import tf_mounts

    found = tf_mounts(reader, base_frame) if base_frame else {}
    found.update({k.lstrip("/"): v for k, v in (overrides or {}).items()})
    return found


def make_framer(
    kind: str,
    topics: Sequence[TopicInfo],
    reader: LogReader,
    mounts: Mapping[str, Mount],
    *,
    batch_size: int = 512,
    z_band: tuple[float, float] = (-math.inf, math.inf),
    max_beams: int = DEFAULT_MAX_BEAMS,
) -> Batcher | SonarFramer:
    """What turns the raw messages of the chosen topics into batches: scans, or a sonar ring."""
    if kind == "range":
        check_mounts(reader, topics, mounts)
        return SonarFramer(topics, reader.problems, mounts, source=str(reader.path), max_frames=batch_size)
    return Batcher(
        topics,
        reader.problems,
        batch_size,
        source=str(reader.path),
        mounts=mounts,
        z_band=z_band,
        max_beams=max_beams,
    )


def probe(path: str | Path, topics: Sequence[str] = ()) -> tuple[int | None, int | None]:
    """(messages on the scan topics that would be replayed, log start time in ns), cheaply.

    Counts come from the log's index where it has one (``None`` when it does not say).
    """
    with open_log(path) as reader:
        _kind, chosen = select_sources(reader, topics)
        counts = [t.count for t in chosen]
        total = None if any(c is None for c in counts) else sum(c for c in counts if c is not None)
        return total, reader.start_ns


def replay(
    path: str | Path,
    configs: Sequence[Config],
    settings: Settings | None = None,
    *,
    topics: Sequence[str] = (),
    start: str | None = None,
    end: str | None = None,
    sinks: Sequence[Sink] = (),
    batch_size: int = 512,
    strict: bool = False,
    mounts: Mapping[str, Mount] | None = None,
    base_frame: str | None = "base_link",
    z_band: tuple[float, float] = (-math.inf, math.inf),
    max_beams: int = DEFAULT_MAX_BEAMS,
) -> ReplayOutcome:
    """Replay the scan topics of the log at ``path`` under every configuration.

    Args:
        path: an MCAP file, a ROS 1 bag, or a ROS 2 bag folder.
        configs: the configurations to evaluate (e.g. from :func:`pcavoid.core.config_grid`).
        settings: choices shared by every configuration.
        topics: scan topics to replay; by default the log's only LaserScan topic.
        start, end: the window ``[start, end)``, in any form :func:`pcavoid.timespec.parse_time` reads.
        sinks: called with each :class:`BatchResult` as it is computed (e.g. a table writer).
        mounts: how sensor frames sit on the robot (e.g. from
            :func:`pcavoid.io.layout.load_layout`); they override the log's TF.
        base_frame: the robot frame that TF chains are composed up to (``None``: ignore TF).
        z_band: heights (m, in the cloud's frame) of the PointCloud2 points read as obstacles.
            Frames with no mount in TF or ``mounts`` are taken as facing ahead.
        max_beams: scans with more beams are skipped and counted (a loss: see
            :mod:`pcavoid.io.limits`).
        strict: raise :class:`LogError` when the log is damaged (anything a reader had to skip
            or salvage) instead of replaying what could be read.

    Raises:
        LogError: the log cannot be read, or has no (or several, and none chosen) scan topics.
    """
    evaluator = Evaluator(configs, settings)
    with open_log(path) as reader:
        kind, chosen = select_sources(reader, topics)
        lo, hi = resolve_window(reader, start, end)
        label = [ring_label([t.name for t in chosen])] if kind == "range" else [t.name for t in chosen]
        outcome = ReplayOutcome(Path(path), label)
        all_mounts = log_mounts(reader, base_frame, mounts)
        frames = evaluator.batch_frames(batch_size)  # fewer frames per batch for a large grid
        framer = make_framer(
            kind, chosen, reader, all_mounts, batch_size=frames, z_band=z_band, max_beams=max_beams
        )
        batches: Iterable[Batch] = prefetch(framer.run(reader.stream([t.name for t in chosen], lo, hi)))
        for _ in replay_batches(batches, evaluator, outcome, sinks):
            pass
        outcome.problems.update(reader.problems.counts)
        outcome.notes.update(reader.problems.notes)
    if strict and outcome.problems:
        kind, n = next(iter(outcome.problems.items()))
        count = f"{n} " if n > 1 else ""
        raise LogError(f"{path}: {count}{kind} (refused: --strict)")
    if outcome.frames == 0:
        where = " in the window" if (start is not None or end is not None) else ""
        if outcome.problems:
            why = f" ({next(iter(outcome.problems))})"
        elif all(t.count == 0 for t in chosen):
            why = f" (topic {', '.join(t.name for t in chosen)} has no messages)"
        else:
            why = ""
        raise LogError(f"{path}: no scans to replay{where}{why}")
    for name in outcome.topics:
        outcome.summaries.setdefault(name, [])
    return outcome
