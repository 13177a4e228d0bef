"""ROS 1 bags: a bag whose index rosbags refuses is read record by record
(:class:`Ros1SalvageLog`, through :mod:`pcavoid.io.ros1_salvage`); :func:`open_ros1` tries
rosbags first."""

from __future__ import annotations

from collections.abc import Collection, Iterator
from pathlib import Path

from pcavoid.errors import LogError
from pcavoid.io.limits import MAX_CHUNK_BYTES
from pcavoid.io.names import normalize_msgtype
from pcavoid.io.reader import Channel, LogReader, RawBlock, RawMessage, ReadProblems, TopicInfo, group_topics
from pcavoid.io.rosbags_log import RosbagsLog

#: What the sequential ROS 1 reader's damage kinds mean for a user, and whether data was lost.
_SALVAGE_KINDS = {
    "truncated record": ("record(s) cut off by the end of the file (truncated: what follows is lost)", True),
    "damaged record": ("damaged record(s) (the rest of the file could not be followed)", True),
    "damaged chunk": ("damaged chunk(s) skipped (their messages are lost)", True),
    "unknown compression": ("chunk(s) with an unknown compression skipped", True),
    "oversized chunk": (
        f"chunk(s) declaring more than the {MAX_CHUNK_BYTES >> 20} MiB limit uncompressed skipped "
        "(their messages are lost)",
        True,
    ),
    "unknown record": ("record(s) of an unknown kind skipped", False),
    "damaged index record": ("damaged index record(s) ignored (the chunks were read instead)", False),
    "unknown connection": ("message(s) for an unknown connection skipped", True),
    "conflicting connection": (
        "connection record(s) contradicting an earlier one (the first was kept)",
        False,
    ),
}


class Ros1SalvageLog:
    """A ROS 1 bag whose index rosbags refuses, read record by record from its chunks."""

    format = "ros1 bag (index damaged: read sequentially)"

    def __init__(self, path: Path, reason: str) -> None:
        from pcavoid.io.ros1_salvage import Ros1SalvageReader

        self.path = path
        self.problems = ReadProblems()
        self._reader = Ros1SalvageReader(path)
        self.problems.add(f"bag index unusable ({reason}); read the chunks sequentially instead")
        channels = [
            Channel(c.conn_id, c.topic, normalize_msgtype(c.msgtype), "ros1", c.msgdef, c.md5sum)
            for c in self._reader.connections
        ]
        self._by_id = {c.key: c for c in channels}
        counts: dict[int, int | None] = dict(self._reader.counts())
        self._topics = group_topics(channels, counts)
        for kind, n in self._reader.report.damaged.items():
            text, lost = _SALVAGE_KINDS.get(kind, (kind, True))
            if lost:
                self.problems.add(text, n)
            else:
                self.problems.note(text, n)

    @property
    def topics(self) -> list[TopicInfo]:
        return self._topics

    @property
    def start_ns(self) -> int | None:
        for _conn, time_ns, _raw in self._reader.messages():
            return time_ns
        return None

    def messages(
        self, topics: Collection[str], start: int | None = None, stop: int | None = None
    ) -> Iterator[RawMessage]:
        for conn, time_ns, raw in self._reader.messages(topics, start, stop):
            yield RawMessage(self._by_id[conn.conn_id], time_ns, raw)

    def stream(
        self, topics: Collection[str], start: int | None = None, stop: int | None = None
    ) -> Iterator[RawMessage | RawBlock]:
        return self.messages(topics, start, stop)

    def close(self) -> None:
        pass


def open_ros1(path: Path) -> LogReader:
    try:
        return RosbagsLog(path)
    except LogError as err:
        try:
            return Ros1SalvageLog(path, str(err).removeprefix(f"{path}: "))
        except LogError:
            raise err from None
