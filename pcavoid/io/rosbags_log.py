"""What the ROS 1 and ROS 2 bag readers share (:class:`RosbagsLog`): rosbags opens the log."""

from __future__ import annotations

from collections.abc import Collection, Iterator
from pathlib import Path
from typing import Any, Final

from pcavoid.errors import LogError
from pcavoid.io.reader import (
    Channel,
    RawBlock,
    RawMessage,
    ReadProblems,
    TopicInfo,
    group_topics,
)
from pcavoid.text import one_line

#: The most of a rosbags error a message quotes. Its "hash mismatch" quotes the type and both
#: hashes (about 230 characters for real ones), the second as the bag's metadata gives it.
REASON_LIMIT: Final = 300


class RosbagsLog:
    """What the readers of ROS 1 bags and ROS 2 bag folders share: rosbags opens the log and
    lists its connections, and reads messages (a format's reader may read them itself)."""

    format: str

    def __init__(self, path: Path) -> None:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        self.path = path
        self.problems = ReadProblems()
        self._before_open()
        self._reader = AnyReader([path], default_typestore=get_typestore(Stores.LATEST))
        try:
            self._reader.open()
        except Exception as err:
            raise LogError(f"{path}: {rosbags_reason(err)}") from err
        try:
            self._after_open()
        except LogError:
            self._reader.close()
            raise
        self._conns: dict[int, Any] = {}
        channels = []
        counts: dict[int, int | None] = {}
        for conn in self._reader.connections:
            encoding = "ros1" if not self._reader.is2 else getattr(conn.ext, "serialization_format", "cdr")
            ch = Channel(
                key=conn.id,
                topic=conn.topic,
                msgtype=conn.msgtype,
                encoding=encoding,
                msgdef=conn.msgdef.data if conn.msgdef is not None else "",
                digest=conn.digest if not self._reader.is2 else "",
            )
            self._conns[conn.id] = (conn, ch)
            channels.append(ch)
            counts[conn.id] = conn.msgcount
        self._topics = group_topics(channels, counts)

    def _before_open(self) -> None:
        """What is checked before rosbags reads the log (a :class:`LogError` refuses it)."""

    def _after_open(self) -> None:
        """What is checked once rosbags has opened the log (a :class:`LogError` refuses it)."""

    @property
    def topics(self) -> list[TopicInfo]:
        return self._topics

    @property
    def start_ns(self) -> int | None:
        if not any(t.count for t in self._topics):
            return None
        return int(self._reader.start_time)

    def messages(
        self, topics: Collection[str], start: int | None = None, stop: int | None = None
    ) -> Iterator[RawMessage]:
        """Messages in log-time order, through rosbags."""
        names = set(topics)
        conns = [conn for conn, ch in self._conns.values() if ch.topic in names]
        if not conns:
            return
        try:
            for conn, time_ns, raw in self._reader.messages(connections=conns, start=start, stop=stop):
                yield RawMessage(self._conns[conn.id][1], time_ns, raw)
        except LogError:
            raise
        except Exception as err:
            raise LogError(f"{self.path}: {rosbags_reason(err)}") from err

    def stream(
        self, topics: Collection[str], start: int | None = None, stop: int | None = None
    ) -> Iterator[RawMessage | RawBlock]:
        yield from self.messages(topics, start, stop)

    def close(self) -> None:
        self._reader.close()


def rosbags_reason(err: BaseException) -> str:
    """Why rosbags cannot read a log, as part of one line of at most :data:`REASON_LIMIT` characters."""
    if isinstance(err, AssertionError) or not str(err).strip():
        return f"rosbags cannot read it ({type(err).__name__} in its reader: the bag's index looks damaged)"
    return one_line(err, 2, limit=REASON_LIMIT)
