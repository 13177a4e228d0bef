"""From a log to a stream of :class:`pcavoid.core.Scan`: topic selection and decoding."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import NamedTuple

from pcavoid.core.records import Scan
from pcavoid.errors import DecodeError, LogError, TopicError
from pcavoid.io.cloud import CLOUD_TYPES
from pcavoid.io.laserscan import LASERSCAN_TYPES, Fields
from pcavoid.io.limits import geometry_problem
from pcavoid.io.reader import Channel, LogReader, TopicInfo
from pcavoid.io.sonar import RANGE_TYPES
from pcavoid.text import listing


def scan_topics(reader: LogReader) -> list[TopicInfo]:
    """The log's LaserScan topics, in the order the log lists them."""
    return [t for t in reader.topics if t.msgtype in LASERSCAN_TYPES]


def select_topics(reader: LogReader, requested: Sequence[str] = ()) -> list[TopicInfo]:
    """The topics to replay: those requested, or the only scan topic of the log.

    Raises :class:`TopicError` (a usage error) naming the file and listing the candidates when
    there are several scan topics and none is chosen, or a requested topic is missing or not a
    LaserScan; :class:`LogError` when the log has no scan topic at all.
    """
    scans = scan_topics(reader)
    names = listing([t.name for t in scans]) or "none"  # at most 10: a log may hold thousands
    if requested:
        by_name = {t.name: t for t in reader.topics}
        chosen = []
        for name in requested:
            info = by_name.get(name)
            if info is None:
                raise TopicError(f"{reader.path}: no topic {name!r} in the log (scan topics: {names})")
            if info.msgtype not in LASERSCAN_TYPES | CLOUD_TYPES:
                raise TopicError(
                    f"{reader.path}: topic {name!r} is {info.msgtype}, not a LaserScan (scan topics: {names})"
                )
            chosen.append(info)
        return chosen
    clouds = [t for t in reader.topics if t.msgtype in CLOUD_TYPES]
    if not scans and len(clouds) == 1:
        return clouds  # a PointCloud2 topic, when it is the only candidate
    if not scans:
        kinds = listing([f"{t.name} ({t.msgtype})" for t in reader.topics], limit=8) or "no topics at all"
        lost = f"; it lost data that may have held one: {reader.problems.losses()}" if reader.problems else ""
        raise LogError(f"{reader.path}: no sensor_msgs/LaserScan topic in the log (it has {kinds}){lost}")
    if len(scans) > 1:
        raise TopicError(
            f"{reader.path}: the log has {len(scans)} scan topics; choose one with --topic: {names}"
        )
    return scans


class Selection(NamedTuple):
    """What to replay: scan topics (LaserScan, PointCloud2), or one ring of Range topics."""

    ring: bool
    topics: list[TopicInfo]


def select_sources(reader: LogReader, requested: Sequence[str] = ()) -> Selection:
    """The topics to replay: scans, or a ring of Range sensors (``ring``).

    Requested topics must all be LaserScans, or all Range topics (one ring of sensors).
    Without a request: the log's only LaserScan topic; with none, all its Range topics as one
    ring; errors as :func:`select_topics`.
    """
    by_name = {t.name: t for t in reader.topics}
    ranges = [t for t in reader.topics if t.msgtype in RANGE_TYPES]
    if requested and all(name in by_name and by_name[name].msgtype in RANGE_TYPES for name in requested):
        return Selection(True, [by_name[name] for name in requested])
    if requested and any(name in by_name and by_name[name].msgtype in RANGE_TYPES for name in requested):
        raise TopicError(f"{reader.path}: replay LaserScan topics or Range topics, not both at once")
    if not requested and not scan_topics(reader) and ranges:
        return Selection(True, ranges)
    return Selection(False, select_topics(reader, requested))


def iter_scans(
    reader: LogReader,
    topics: Sequence[TopicInfo],
    start: int | None = None,
    stop: int | None = None,
) -> Iterator[Scan]:
    """Decoded scans of ``topics`` in ``[start, stop)`` (log time, ns).

    Messages that do not decode, or whose geometry is unusable
    (:func:`pcavoid.io.limits.geometry_problem`), are skipped and counted in ``reader.problems``.
    """
    decoders: dict[int, Callable[[bytes | memoryview], Fields]] = {}
    problems = reader.problems
    for ch in (c for t in topics for c in t.channels):
        try:
            decoders[ch.key] = _decoder(ch)
        except DecodeError as err:
            raise DecodeError(f"{reader.path}: topic {ch.topic}: {err}") from err
    names = [t.name for t in topics]
    for raw in reader.messages(names, start, stop):
        decode = decoders.get(raw.channel.key)
        if decode is None:
            continue
        try:
            fields = decode(raw.data)
        except DecodeError:
            problems.add(f"messages on {raw.channel.topic} that do not decode as LaserScan")
            continue
        _stamp, _frame, amin, ainc, rmin, rmax, ranges = fields
        problem = geometry_problem(int(ranges.shape[0]), amin, ainc, rmin, rmax)
        if problem is not None:
            problems.add(f"scans on {raw.channel.topic} with unusable geometry ({problem})")
            continue
        yield Scan(raw.channel.topic, raw.time_ns, *fields)


def _decoder(ch: Channel) -> Callable[[bytes | memoryview], Fields]:
    from pcavoid.io.decoders import scan_decoding

    return scan_decoding(ch.msgtype).decoder(ch)
