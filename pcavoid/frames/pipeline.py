"""One way from a log to batches of frames: open, select, window, mounts, framer, prefetch.

Replay, report, sweep and info all read logs through :func:`open_frames`::

    with open_frames(path, source) as frames:
        for batch in frames:
            ...
        frames.problems  # what the readers had to skip, by kind

The batches (:class:`~pcavoid.core.records.Batch`) are ``ScanBatch`` for LaserScan (and
projected PointCloud2) topics, ``ConeBatch`` for a ring of Range sensors; which one is decided
here, once.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Generator, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.records import Batch, Mount
from pcavoid.errors import ConfigError, LogError, TopicError
from pcavoid.frames.prefetch import prefetch
from pcavoid.frames.spec import DEFAULT_SOURCE, Source
from pcavoid.frames.timespec import parse_time
from pcavoid.io.batching import Batcher
from pcavoid.io.reader import LogReader, ReadProblems, TopicInfo
from pcavoid.io.scans import scan_topics, select_sources
from pcavoid.io.sonar import SonarFramer, check_mounts, ring_label
from pcavoid.io.sources import open_log

if TYPE_CHECKING:
    from pcavoid.io.goal import GoalTrack
    from pcavoid.io.tf_time import TfBuffer

#: Frames per batch unless the run asks for fewer (a large grid does: Evaluator.batch_frames).
BATCH_FRAMES = 512


def resolve_window(reader: LogReader, start: str | None, end: str | None) -> tuple[int | None, int | None]:
    """``--start``/``--end`` texts as a half-open window ``[start, end)`` of log times (ns)."""
    need_origin = any(t is not None and t.strip().startswith("+") for t in (start, end))
    origin = reader.start_ns if need_origin else None
    lo = parse_time(start, origin) if start is not None else None
    hi = parse_time(end, origin) if end is not None else None
    if lo is not None and hi is not None and hi < lo:
        raise ConfigError(f"the window ends before it starts (--start {start} is after --end {end})")
    return lo, hi


def log_mounts(reader: LogReader, source: Source) -> dict[str, Mount]:
    """Mounts from the log's TF alone, up to the source's base frame (none without one)."""
    from pcavoid.io.tf import tf_mounts

    if not source.base_frame:
        return {}
    if source.tf_topics:  # a namespaced tree
        from pcavoid.io.tf_time import read_tf_buffer

        return buffer_mounts(read_tf_buffer(reader, tf_topics=source.tf_topics), source.base_frame)
    return tf_mounts(reader, source.base_frame)


@dataclass
class Frames:
    """An open log's frames, batch by batch, and what reading them found.

    Attributes:
        reader: the open log.
        chosen: the topics read.
        streams: what the frames are labelled by: each LaserScan topic, or one label for a ring.
        mounts: the sensor mounts in use (TF, then the layout over it).
        tf: the mounts the log's TF gives.
        ring: the frames are a ring of Range sensors (cone batches), not scans.
        goal: the goal and the robot's pose over time, when the source names a goal topic.
    """

    reader: LogReader
    chosen: list[TopicInfo]
    streams: list[str]
    mounts: dict[str, Mount]
    tf: dict[str, Mount]
    ring: bool
    _batches: Generator[Batch, None, None]
    goal: GoalTrack | None = None

    def goal_bearings(self, batch: Batch) -> NDArray[np.float64] | None:
        """The goal's bearing at each frame of ``batch`` (``None`` without a goal topic)."""
        return None if self.goal is None else self.goal.bearings(batch.time_ns)

    def __iter__(self) -> Iterator[Batch]:
        return self._batches

    @property
    def path(self) -> Path:
        return self.reader.path

    @property
    def problems(self) -> ReadProblems:
        return self.reader.problems

    def empty_reason(self, source: Source) -> str:
        """Why no frame was read, as the end of ``LOG: no scans to replay...``."""
        where = " in the window" if source.windowed else ""
        if self.problems.counts:
            return f"{where} ({self.problems.losses()})"
        if all(t.count == 0 for t in self.chosen):
            return f"{where} (topic {', '.join(t.name for t in self.chosen)} has no messages)"
        return where


def refuse_damaged(path: str | Path, problems: Mapping[str, int]) -> None:
    """``--strict``: raise :class:`LogError` naming the first loss, if the log lost anything."""
    if problems:
        kind, n = next(iter(problems.items()))
        count = f"{n} " if n > 1 else ""
        raise LogError(f"{path}: {count}{kind} (refused: --strict)")


@contextlib.contextmanager
def open_frames(
    path: str | Path,
    source: Source = DEFAULT_SOURCE,
    *,
    batch_frames: int = BATCH_FRAMES,
    every_scan_topic: bool = False,
    on_select: Callable[[list[str]], None] | None = None,
) -> Iterator[Frames]:
    """Open the log at ``path`` and frame the topics ``source`` selects, in its window.

    ``every_scan_topic`` reads every LaserScan topic instead (``pcavoid info``), whatever the
    source names, and the whole log.

    Raises:
        LogError: the log cannot be read, or has no (or several, and none chosen) scan topics.
        ConfigError: the window is not one.
    """
    with open_log(path) as reader:
        if source.fused and not every_scan_topic:
            yield from _fused_frames(reader, path, source, on_select)
            return
        if every_scan_topic:
            ring, chosen = False, scan_topics(reader)
        else:
            ring, chosen = select_sources(reader, source.topics)
        names = [t.name for t in chosen]
        streams = [ring_label(names)] if ring else names
        if on_select is not None:
            on_select(streams)
        lo, hi = (None, None) if every_scan_topic else resolve_window(reader, source.start, source.end)
        tf = log_mounts(reader, source)
        mounts = {**tf, **source.mounts}
        goal = None
        if source.goal_topic is not None:
            from pcavoid.io.goal import read_goal_track

            goal = read_goal_track(reader, source.goal_topic, source.base_frame or "base_link")
        framer: Batcher | SonarFramer
        if ring:
            check_mounts(reader, chosen, mounts)
            framer = SonarFramer(chosen, reader.problems, mounts, source=str(path), max_frames=batch_frames)
        else:
            framer = Batcher(
                chosen,
                reader.problems,
                batch_frames,
                source=str(path),
                mounts=mounts,
                z_band=source.z_band,
                max_beams=source.max_beams,
            )
        stream: Iterator[Batch] = framer.run(reader.stream(names, lo, hi))
        batches = prefetch(stream)
        try:
            yield Frames(reader, chosen, streams, mounts, tf, ring, batches, goal)
        finally:
            batches.close()


def buffer_mounts(buffer: TfBuffer, base_frame: str) -> dict[str, Mount]:
    """Each frame's mount in ``base_frame`` at the buffer's first transform of its chain (the
    unfused replay's reading of TF; fused frames look moving mounts up at each reading)."""
    from pcavoid.io.names import normalize_frame_id

    base = normalize_frame_id(base_frame)
    out: dict[str, Mount] = {}
    for frame in sorted(buffer.frames - {base}):
        if base not in buffer.chain(frame):
            continue
        chain = buffer.chain(frame)
        edges = [buffer.dynamic[f] for f in chain[: chain.index(base)] if f in buffer.dynamic]
        t = min((int(e.stamps_ns[0]) for e in edges), default=0)
        p = buffer.planar(base, frame, t)
        if bool(p.valid):
            out[frame] = Mount(yaw=float(p.yaw), flipped=bool(p.flipped), x=float(p.x), y=float(p.y))
    if out:
        out.setdefault(base, Mount())
    return out


def fusion_sources(reader: LogReader, topics: Sequence[str] = ()) -> tuple[list[TopicInfo], list[TopicInfo]]:
    """The scan topics and Range topics to fuse: those named, or every one of the log."""
    from pcavoid.io.decoders import SCAN_DECODERS
    from pcavoid.io.sonar import RANGE_TYPES

    by_name = {t.name: t for t in reader.topics}
    named = [by_name.get(name) for name in topics]
    missing = [name for name, t in zip(topics, named, strict=True) if t is None]
    if missing:
        raise TopicError(f"{reader.path}: no topic {missing[0]!r} to fuse")
    pool = [t for t in named if t is not None] or list(reader.topics)
    rings = [t for t in pool if t.msgtype in RANGE_TYPES]
    scans = [t for t in pool if t.msgtype in SCAN_DECODERS]
    odd = [t.name for t in pool if topics and t not in rings and t not in scans]
    if odd:
        raise TopicError(f"{reader.path}: {odd[0]} is not a scan, cloud or Range topic: it cannot be fused")
    if not scans and not rings:
        raise LogError(f"{reader.path}: no scan, cloud or Range topic to fuse")
    return scans, rings


def _fused_frames(
    reader: LogReader, path: str | Path, source: Source, on_select: Callable[[list[str]], None] | None
) -> Iterator[Frames]:
    from pcavoid.io.fusion import FusionFramer

    scans, rings = fusion_sources(reader, source.topics)
    label = [*scans, *rings][0].name if len(scans) + len(rings) == 1 else "fused"
    if on_select is not None:
        on_select([label])
    lo, hi = resolve_window(reader, source.start, source.end)
    buffer = None
    if source.base_frame:
        from pcavoid.io.tf_time import read_tf_buffer

        buffer = read_tf_buffer(reader, tf_topics=source.tf_topics or None)
        tf = buffer_mounts(buffer, source.base_frame)
    else:
        tf = {}
    mounts = {**tf, **source.mounts}
    goal = None
    if source.goal_topic is not None:
        from pcavoid.io.goal import read_goal_track

        goal = read_goal_track(reader, source.goal_topic, source.base_frame or "base_link")
    framer = FusionFramer(
        scans,
        rings,
        reader.problems,
        mounts,
        clock=source.clock,
        stale=source.stale,
        body=source.body,
        min_range=source.min_range,
        z_band=source.z_band,
        source=str(path),
        base_frame=source.base_frame or "base_link",
        tf=buffer,
        layout=list(source.mounts),
        max_beams=source.max_beams,
        reference_point=source.reference_point,
    )
    stream: Iterator[Batch] = framer.run(reader.messages(framer.topic_names, lo, hi))
    batches = prefetch(stream)
    try:
        yield Frames(reader, [*scans, *rings], [label], mounts, tf, False, batches, goal)
    finally:
        batches.close()


def probe(
    path: str | Path, topics: Sequence[str] = (), *, fused: bool = False
) -> tuple[int | None, int | None]:
    """(messages on the scan topics that would be replayed, log start time in ns), cheaply.

    Counts come from the log's index where it has one (``None`` when it does not say). Fused,
    the count is an upper bound (the frames are the clock's messages).
    """
    with open_log(path) as reader:
        if fused:
            scans, rings = fusion_sources(reader, topics)
            chosen = [*scans, *rings]
        else:
            chosen = select_sources(reader, topics).topics
        counts = [t.count for t in chosen]
        total = None if any(c is None for c in counts) else sum(c for c in counts if c is not None)
        return total, reader.start_ns
