"""ROS 1 bags: a healthy bag's chunks read in bulk (:class:`Ros1BagLog`, through
:mod:`pcavoid.io.ros1_chunks`); a bag whose index rosbags refuses read record by record
(:class:`Ros1SalvageLog`, through :mod:`pcavoid.io.ros1_salvage`); :func:`open_ros1` tries
the first, then the second."""

from __future__ import annotations

from collections.abc import Collection, Iterator
from pathlib import Path
from typing import IO, Any

from pcavoid.errors import LogError
from pcavoid.io.limits import MAX_CHUNK_BYTES
from pcavoid.io.names import normalize_msgtype
from pcavoid.io.reader import (
    DAMAGED_INSIDE,
    Channel,
    LogReader,
    RawBlock,
    RawMessage,
    ReadProblems,
    TopicInfo,
    group_topics,
)
from pcavoid.io.rosbags_log import RosbagsLog


class Ros1BagLog(RosbagsLog):
    """A ROS 1 ``.bag`` file: rosbags reads its index, pcavoid its chunks."""

    format = "ros1 bag"

    def __init__(self, path: Path) -> None:
        self._bad_chunks: set[int] = set()  # positions of the damaged chunks met (each counted once)
        self._lost: set[tuple[int, int]] = set()  # (chunk, connection) whose loss is counted
        super().__init__(path)

    def messages(
        self, topics: Collection[str], start: int | None = None, stop: int | None = None
    ) -> Iterator[RawMessage]:
        """Messages in log-time order. A ROS 1 bag's chunks are read by pcavoid (every limit and
        check of :meth:`stream` applies) and merged by log time."""
        names = set(topics)
        infos = self._chunk_infos()
        if infos is not None:
            yield from self._merged(names, infos, start, stop)
            return
        yield from super().messages(topics, start, stop)

    def _chunk_infos(self) -> list[Any] | None:
        """The chunk infos of the bag, as rosbags read them; ``None`` when it has none."""
        if len(self._reader.readers) != 1:
            return None
        infos = getattr(self._reader.readers[0], "chunk_infos", None)
        return list(infos) if infos else None

    def _wanted(self, names: set[str]) -> set[int]:
        return {cid for cid, (_conn, ch) in self._conns.items() if ch.topic in names}

    def _read_info(
        self, f: IO[bytes], info: Any, wanted: set[int], start: int | None, stop: int | None, size: int
    ) -> bytes | memoryview | None:
        """A chunk's records, or ``None`` (out of the window, nothing wanted, or damaged: counted)."""
        from pcavoid.io.ros1_chunks import read_chunk

        if (start is not None and info.end_time < start) or (stop is not None and info.start_time >= stop):
            return None
        if not any(cid in wanted for cid in info.connection_counts):
            return None
        try:
            return read_chunk(f, info.pos, size)
        except ValueError as err:
            if info.pos not in self._bad_chunks:  # a chunk read twice (TF, then scans) counts once
                self._bad_chunks.add(info.pos)
                self.problems.add(f"damaged chunks skipped ({err})")
            for cid, n in info.connection_counts.items():  # per topic, as the MCAP reader counts
                if cid in wanted and n and (info.pos, cid) not in self._lost:
                    self._lost.add((info.pos, cid))
                    self.problems.add(f"messages on {self._conns[cid][1].topic} lost in damaged chunks", n)
            return None

    def _merged(
        self, names: set[str], infos: list[Any], start: int | None, stop: int | None
    ) -> Iterator[RawMessage]:
        from pcavoid.io.mcap_chunks import copied, merge_chunks
        from pcavoid.io.ros1_chunks import chunk_messages

        wanted = self._wanted(names)
        if not wanted:
            return
        size = self.path.stat().st_size
        with self.path.open("rb") as f:

            def load(info: Any) -> list[tuple[int, int, bytes]]:
                data = self._read_info(f, info, wanted, start, stop, size)
                if data is None:
                    return []
                found, cut = copied(chunk_messages(data, wanted, start, stop))
                if cut:
                    self.problems.add(DAMAGED_INSIDE)
                return found

            try:
                for t, cid, payload in merge_chunks(infos, lambda c: c.start_time, load):
                    yield RawMessage(self._conns[cid][1], t, payload)
            except LogError as err:
                raise LogError(f"{self.path}: {err}") from err

    def stream(
        self, topics: Collection[str], start: int | None = None, stop: int | None = None
    ) -> Iterator[RawMessage | RawBlock]:
        infos = self._chunk_infos()
        if infos is None:
            yield from self.messages(topics, start, stop)
            return
        from pcavoid.io.mcap_chunks import Block
        from pcavoid.io.ros1_chunks import chunk_messages, chunks_in_order

        chunks = chunks_in_order(infos)
        if chunks is None:  # chunks overlap in time: messages() merges them
            yield from self.messages(topics, start, stop)
            return
        wanted = self._wanted(set(topics))
        size = self.path.stat().st_size
        try:
            with self.path.open("rb") as f:
                for info in chunks:
                    data = self._read_info(f, info, wanted, start, stop, size)
                    if data is None:
                        continue
                    try:
                        for item in chunk_messages(data, wanted, start, stop):
                            ch = self._conns[item.channel_id][1]
                            if isinstance(item, Block):
                                yield RawBlock(ch, item.time_ns, item.rows)
                            else:
                                yield RawMessage(ch, item.time_ns, item.data)
                    except LogError:
                        self.problems.add(DAMAGED_INSIDE)
        except LogError as err:
            raise LogError(f"{self.path}: {err}") from err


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
        return Ros1BagLog(path)
    except LogError as err:
        try:
            return Ros1SalvageLog(path, str(err).removeprefix(f"{path}: "))
        except LogError:
            raise err from None
