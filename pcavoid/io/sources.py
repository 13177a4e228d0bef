"""Log readers: one small class per format, picked by :func:`open_log` from a dispatch table.

Readers yield raw payloads with their channel and log time (integer ns); decoding is a separate
step (:mod:`pcavoid.io.laserscan`). Every reader streams: memory does not grow with the log.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Final, NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

from pcavoid.errors import LogError
from pcavoid.io.limits import MAX_CHUNK_BYTES

MCAP_MAGIC: Final = b"\x89MCAP0\r\n"
ROS1_MAGIC: Final = b"#ROSBAG V2.0\n"
SQLITE_MAGIC: Final = b"SQLite format 3\x00"


@dataclass(frozen=True)
class Channel:
    """One connection of a log: a topic with one type, encoding and definition.

    ``msgtype`` is spelled the ROS 2 way (``sensor_msgs/msg/LaserScan``); ``encoding`` is the
    payload encoding (``cdr`` or ``ros1``); ``digest`` the ROS 1 md5sum where known.
    """

    key: int
    topic: str
    msgtype: str
    encoding: str
    msgdef: str = ""
    digest: str = ""
    schema_encoding: str = ""
    schema_data: bytes = b""


@dataclass(frozen=True)
class TopicInfo:
    """A topic with its channels and message count (``None`` when the log does not say)."""

    name: str
    msgtype: str
    count: int | None
    channels: tuple[Channel, ...]


class RawMessage(NamedTuple):
    """One undecoded message: its channel, log time (ns) and payload."""

    channel: Channel
    time_ns: int
    data: bytes | memoryview


class RawBlock(NamedTuple):
    """Consecutive messages of one channel with equal-length payloads, as rows of one array.

    ``time_ns`` has shape (N,) and ``rows`` shape (N, L): row ``i`` is message ``i``'s payload.
    """

    channel: Channel
    time_ns: NDArray[np.int64]
    rows: NDArray[np.uint8]


@dataclass
class ReadProblems:
    """Problems met while reading, by kind, with counts (one warning line per kind).

    ``counts`` are losses or salvages (something could not be read as recorded: the commands
    exit 3, ``--strict`` refuses); ``notes`` are oddities that lose nothing (a warning only).
    """

    counts: Counter[str] = field(default_factory=Counter)
    notes: Counter[str] = field(default_factory=Counter)

    def add(self, kind: str, n: int = 1) -> None:
        self.counts[kind] += n

    def note(self, kind: str, n: int = 1) -> None:
        self.notes[kind] += n

    def __bool__(self) -> bool:
        return bool(self.counts)


class LogReader(Protocol):
    """What every format reader offers."""

    path: Path
    format: str
    problems: ReadProblems

    @property
    def topics(self) -> list[TopicInfo]: ...

    @property
    def start_ns(self) -> int | None:
        """Log time of the log's first message (ns), ``None`` when the log has none."""
        ...

    def messages(
        self, topics: Collection[str], start: int | None = None, stop: int | None = None
    ) -> Iterator[RawMessage]:
        """Messages of ``topics`` with log time in ``[start, stop)`` (ns), in log-time order."""
        ...

    def stream(
        self, topics: Collection[str], start: int | None = None, stop: int | None = None
    ) -> Iterator[RawMessage | RawBlock]:
        """Like :meth:`messages`, but a reader may hand over runs of messages as blocks.

        Order holds per topic, not across topics.
        """
        ...

    def close(self) -> None: ...


def _group(channels: list[Channel], counts: dict[int, int | None]) -> list[TopicInfo]:
    by_topic: dict[str, list[Channel]] = {}
    for ch in channels:
        by_topic.setdefault(ch.topic, []).append(ch)
    out = []
    for name, chans in by_topic.items():
        known = [counts.get(c.key) for c in chans]
        count = None if any(k is None for k in known) else sum(k for k in known if k is not None)
        out.append(TopicInfo(name, chans[0].msgtype, count, tuple(chans)))
    return out


def _normalize(msgtype: str) -> str:
    if "/" not in msgtype:
        return msgtype  # e.g. foxglove.LaserScan
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else msgtype


#: A chunk that decompressed and passed its checks, but holds a record that runs past its end.
DAMAGED_INSIDE = "chunks with a damaged record inside (the rest of each such chunk is lost)"


class McapLog:
    """A plain MCAP file (ros2msg/cdr or ros1msg/ros1 schemas).

    With a readable summary, chunks are read through its index (``mcap`` reads the summary).
    Without one (unindexed, truncated, or a summary ``mcap`` cannot read), the file is read
    record by record from the start and whatever is intact is kept (:mod:`pcavoid.io.mcap_scan`).
    """

    def __init__(self, path: Path, *, check_crc: bool = True) -> None:
        from mcap.reader import make_reader

        self.path = path
        self.problems = ReadProblems()
        self.check_crc = check_crc
        self._file = path.open("rb")
        self._size = path.stat().st_size
        self._channels: dict[int, Channel] = {}
        counts: dict[int, int | None] = {}
        self._start: int | None = None
        self._summary: Any = None
        self._reader: Any = None
        self._bad_chunks: set[int] = set()  # offsets of the damaged chunks met (each counted once)
        why = ""
        try:
            self._reader = make_reader(self._file)
            self._summary = self._reader.get_summary()
        except Exception as err:  # a damaged footer or summary: read the records instead
            why = f" ({_summary_reason(err)})"
            self._summary = None
        summary = self._summary
        if summary is not None and not summary.channels:
            summary = self._summary = None  # a summary without channels (not repeated): read the records
        if summary is None:
            self._scan_channels(counts)
            if why:
                self.problems.add(f"summary unreadable{why}; read the records from the start instead")
        else:
            stats = summary.statistics
            if stats is not None and stats.message_count:
                self._start = stats.message_start_time
            elif summary.chunk_indexes:  # statistics are optional in MCAP: the chunks know
                self._start = min(c.message_start_time for c in summary.chunk_indexes)
            for cid, channel in summary.channels.items():
                schema = summary.schemas.get(channel.schema_id)
                self._channels[cid] = self._channel(schema, channel)
                counts[cid] = stats.channel_message_counts.get(cid, 0) if stats is not None else None
        self._topics = _group(list(self._channels.values()), counts)
        encodings = sorted({c.encoding for c in self._channels.values()})
        indexed = "indexed" if summary is not None else "no usable index: read sequentially"
        self.format = f"mcap ({indexed}; {', '.join(encodings) or 'no channels'})"

    def _scan(self) -> Any:
        from pcavoid.io.mcap_scan import McapScan

        return McapScan(self._file, self._size, check_crc=self.check_crc)

    def _scan_channels(self, counts: dict[int, int | None]) -> None:
        """One pass over the records: the channels, their message counts and the first time."""
        from pcavoid.io.mcap_scan import ChannelRec, MessageRec

        scan = self._scan()
        for rec in scan.records():
            if isinstance(rec, MessageRec):
                counts[rec.channel_id] = (counts.get(rec.channel_id) or 0) + 1
                self._start = rec.log_time if self._start is None else min(self._start, rec.log_time)
            elif isinstance(rec, ChannelRec) and rec.id not in self._channels:
                schema = scan.schemas.get(rec.schema_id)
                self._channels[rec.id] = Channel(
                    key=rec.id,
                    topic=rec.topic,
                    msgtype=_normalize(schema.name if schema else ""),
                    encoding=rec.message_encoding,
                    msgdef=schema.data.decode("utf-8", "replace") if schema else "",
                    schema_encoding=schema.encoding if schema else "",
                    schema_data=schema.data if schema else b"",
                )
                counts.setdefault(rec.id, 0)
        if not self._channels and scan.problems:
            first = next(iter(scan.problems))
            raise LogError(f"{self.path}: nothing could be read: {first}")

    @staticmethod
    def _channel(schema: Any, channel: Any) -> Channel:
        name = schema.name if schema is not None else ""
        msgdef = schema.data.decode("utf-8", "replace") if schema is not None else ""
        return Channel(
            key=channel.id,
            topic=channel.topic,
            msgtype=_normalize(name),
            encoding=channel.message_encoding,
            msgdef=msgdef,
            schema_encoding=schema.encoding if schema is not None else "",
            schema_data=bytes(schema.data) if schema is not None else b"",
        )

    @property
    def topics(self) -> list[TopicInfo]:
        return self._topics

    @property
    def start_ns(self) -> int | None:
        return self._start

    def messages(
        self, topics: Collection[str], start: int | None = None, stop: int | None = None
    ) -> Iterator[RawMessage]:
        """Messages in log-time order. Chunks are read as :meth:`stream` reads them (every
        limit and check applies; a damaged chunk is skipped and counted) and merged by log
        time, holding only the wanted messages of the chunks that overlap in time."""
        summary = self._summary
        if summary is None or not summary.chunk_indexes:  # no index: the records, in file order
            yield from self._scan_messages(topics, start, stop)
            return
        from pcavoid.io.mcap_chunks import chunk_messages, copied, merge_chunks

        names = set(topics)
        wanted = self._wanted(names)
        delivered: Counter[int] = Counter()
        damaged = 0

        def load(index: Any) -> list[tuple[int, int, bytes]]:
            nonlocal damaged
            if not self._may_hold(index, wanted, start, stop):
                return []
            data = self._read_index(index)
            if data is None:
                damaged += 1
                return []
            found, cut = copied(chunk_messages(data, wanted, start, stop, self.problems.counts))
            if cut:
                self._damaged_inside(index)
                damaged += 1
            return found

        chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)  # file order for ties
        for t, cid, payload in merge_chunks(chunks, lambda c: c.message_start_time, load):
            delivered[cid] += 1
            yield RawMessage(self._channels[cid], t, payload)
        self._count_lost(names, delivered, damaged, start, stop)

    def _wanted(self, names: set[str]) -> set[int]:
        return {cid for cid, ch in self._channels.items() if ch.topic in names}

    @staticmethod
    def _may_hold(index: Any, wanted: set[int], start: int | None, stop: int | None) -> bool:
        """Whether a chunk (by its index) may hold wanted messages in the window."""
        if (start is not None and index.message_end_time < start) or (
            stop is not None and index.message_start_time >= stop
        ):
            return False
        offsets = index.message_index_offsets
        return not offsets or any(cid in offsets for cid in wanted)

    def _read_index(self, index: Any) -> bytes | memoryview | None:
        """A chunk's records, or ``None`` when it is damaged (counted once per chunk)."""
        from pcavoid.io.mcap_chunks import read_chunk

        try:
            return read_chunk(self._file, index, self._size, self.check_crc)
        except ValueError as err:
            if index.chunk_start_offset not in self._bad_chunks:
                self._bad_chunks.add(index.chunk_start_offset)
                self.problems.add(f"damaged chunks skipped ({err})")
            return None

    def _damaged_inside(self, index: Any) -> None:
        if index.chunk_start_offset not in self._bad_chunks:
            self._bad_chunks.add(index.chunk_start_offset)
            self.problems.add(DAMAGED_INSIDE)

    def _count_lost(
        self, names: set[str], delivered: Counter[int], damaged: int, start: int | None, stop: int | None
    ) -> None:
        """Messages of ``names`` the statistics promise but damaged chunks did not deliver."""
        if not damaged or start is not None or stop is not None:
            return
        for t in self._topics:
            if t.name in names and t.count is not None:
                got = sum(delivered[c.key] for c in t.channels)
                if got < t.count:  # a topic read twice loses the same messages twice: count once
                    kind = f"messages on {t.name} lost in damaged chunks"
                    self.problems.counts[kind] = max(self.problems.counts[kind], t.count - got)

    def _scan_messages(
        self, topics: Collection[str], start: int | None, stop: int | None
    ) -> Iterator[RawMessage]:
        from pcavoid.io.mcap_scan import MessageRec

        wanted = self._wanted(set(topics))
        scan = self._scan()
        last: dict[int, int] = {}
        for rec in scan.records():
            if not isinstance(rec, MessageRec) or rec.channel_id not in wanted:
                continue
            t = rec.log_time
            if (start is not None and t < start) or (stop is not None and t >= stop):
                continue
            if t < last.get(rec.channel_id, t):
                self.problems.note(
                    f"messages on {self._channels[rec.channel_id].topic} whose log time goes backwards"
                )
            last[rec.channel_id] = t
            yield RawMessage(self._channels[rec.channel_id], t, rec.data)
        for kind, n in scan.problems.items():  # the same file read twice has the same problems
            self.problems.counts[kind] = max(self.problems.counts[kind], n)

    def stream(
        self, topics: Collection[str], start: int | None = None, stop: int | None = None
    ) -> Iterator[RawMessage | RawBlock]:
        from pcavoid.io.mcap_chunks import Block, chunk_messages, chunks_in_order

        summary = self._summary
        indexed = summary is not None and bool(summary.chunk_indexes)
        chunks = chunks_in_order(summary.chunk_indexes) if indexed else None
        if chunks is None:  # unindexed, or chunks overlap in time: messages() merges by time
            yield from self.messages(topics, start, stop)
            return
        names = set(topics)
        wanted = self._wanted(names)
        channels = self._channels
        delivered: Counter[int] = Counter()
        damaged = 0
        try:
            for index in chunks:
                if not self._may_hold(index, wanted, start, stop):
                    continue
                data = self._read_index(index)
                if data is None:
                    damaged += 1
                    continue
                try:
                    for item in chunk_messages(data, wanted, start, stop, self.problems.counts):
                        if isinstance(item, Block):
                            delivered[item.channel_id] += len(item.time_ns)
                            yield RawBlock(channels[item.channel_id], item.time_ns, item.rows)
                        else:
                            delivered[item.channel_id] += 1
                            yield RawMessage(channels[item.channel_id], item.time_ns, item.data)
                except LogError:
                    self._damaged_inside(index)
                    damaged += 1
        except LogError as err:
            raise LogError(f"{self.path}: {err}") from err
        self._count_lost(names, delivered, damaged, start, stop)

    def close(self) -> None:
        self._file.close()


def _summary_reason(err: BaseException) -> str:
    text = _first_line(err)
    if "exceeds limit" in text or "EndOfFile" in type(err).__name__ or "truncat" in text.lower():
        return "the file is truncated or its summary is damaged"
    return f"its summary cannot be read: {text}"


def _first_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return text[0] if text else type(err).__name__


class RosbagsLog:
    """ROS 1 ``.bag`` files and ROS 2 bag folders (sqlite3 or MCAP storage), via rosbags."""

    def __init__(self, path: Path) -> None:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        self.path = path
        self.problems = ReadProblems()
        self._bad_chunks: set[int] = set()  # positions of the damaged chunks met (each counted once)
        if path.is_dir():  # a ROS 2 bag: its metadata.yaml is checked before rosbags reads it
            from pcavoid.io.ros2meta import check_connections, check_metadata

            check_metadata(path)
        self._reader = AnyReader([path], default_typestore=get_typestore(Stores.LATEST))
        try:
            self._reader.open()
        except Exception as err:
            raise LogError(f"{path}: {_rosbags_reason(err)}") from err
        if path.is_dir():
            try:
                check_connections(path, self._reader.connections)
            except LogError:
                self._reader.close()
                raise
        self.format = f"ros2 bag ({_storage(path)})" if self._reader.is2 else "ros1 bag"
        if self._reader.is2:
            try:
                _check_mcap_storage(path)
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
        self._topics = _group(channels, counts)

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
        """Messages in log-time order. A ROS 1 bag's chunks are read by pcavoid (every limit and
        check of :meth:`stream` applies) and merged by log time; ROS 2 bags go through rosbags."""
        names = set(topics)
        infos = self._chunk_infos()
        if infos is not None:
            yield from self._merged(names, infos, start, stop)
            return
        conns = [conn for conn, ch in self._conns.values() if ch.topic in names]
        if not conns:
            return
        try:
            for conn, time_ns, raw in self._reader.messages(connections=conns, start=start, stop=stop):
                yield RawMessage(self._conns[conn.id][1], time_ns, raw)
        except LogError:
            raise
        except Exception as err:
            raise LogError(f"{self.path}: {_rosbags_reason(err)}") from err

    def _chunk_infos(self) -> list[Any] | None:
        """The chunk infos of a (single) ROS 1 bag, as rosbags read them; ``None`` otherwise."""
        if self._reader.is2 or len(self._reader.readers) != 1:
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
            lost = sum(n for cid, n in info.connection_counts.items() if cid in wanted)
            if lost:
                self.problems.add("messages lost in damaged chunks", lost)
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

    def close(self) -> None:
        self._reader.close()


def _check_mcap_storage(path: Path) -> None:
    """Refuse a ROS 2 bag whose MCAP storage holds a chunk above the limit: rosbags would
    decompress it whole (it cannot be told to skip one)."""
    from pcavoid.io.mcap_scan import largest_chunk

    for storage in sorted(path.glob("*.mcap")) if path.is_dir() else []:
        with storage.open("rb") as f:
            declared = largest_chunk(f, storage.stat().st_size)
        if declared > MAX_CHUNK_BYTES:
            raise LogError(
                f"{path}: its storage file {storage.name} holds a chunk declaring {declared} bytes "
                f"uncompressed (more than the {MAX_CHUNK_BYTES >> 20} MiB limit); not read"
            )


def _storage(path: Path) -> str:
    meta = path / "metadata.yaml"
    try:
        text = meta.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return "unknown storage"
    match = re.search(r"storage_identifier:\s*(\S+)", text)
    return match.group(1) if match else "unknown storage"


def _rosbags_reason(err: BaseException) -> str:
    lines = [x.strip() for x in str(err).strip().splitlines() if x.strip()]
    text = " ".join(lines[:2])
    if isinstance(err, AssertionError) or not text:
        return f"rosbags cannot read it ({type(err).__name__} in its reader: the bag's index looks damaged)"
    return text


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
            Channel(c.conn_id, c.topic, _normalize(c.msgtype), "ros1", c.msgdef, c.md5sum)
            for c in self._reader.connections
        ]
        self._by_id = {c.key: c for c in channels}
        counts: dict[int, int | None] = dict(self._reader.counts())
        self._topics = _group(channels, counts)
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


def _open_ros1(path: Path) -> LogReader:
    try:
        return RosbagsLog(path)
    except LogError as err:
        try:
            return Ros1SalvageLog(path, str(err).removeprefix(f"{path}: "))
        except LogError:
            raise err from None


def _sniff(path: Path) -> str:
    if path.is_dir():
        if (path / "metadata.yaml").exists():
            return "ros2"
        raise LogError(f"{path}: a folder without metadata.yaml is not a ROS 2 bag")
    if not path.exists():
        raise LogError(f"{path}: no such file or folder")
    with path.open("rb") as f:
        head = f.read(16)
    if not head:
        raise LogError(f"{path}: the file is empty")
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if head.startswith(b"\x89MC") or head[1:5] == b"MCAP":
        raise LogError(f"{path}: starts like an MCAP file but its magic is wrong ({head[:8].hex(' ')})")
    if head.startswith(ROS1_MAGIC):
        return "ros1"
    if head.startswith((b"#ROSRECORD V", b"#ROSBAG V")):
        version = head.split(b"V", 1)[1].split(b"\n", 1)[0].decode("ascii", "replace")
        raise LogError(f"{path}: ROS 1 bag format version {version} is not supported (only 2.0 is)")
    if head.startswith(SQLITE_MAGIC):
        if (path.parent / "metadata.yaml").exists():
            return "ros2-file"
        raise LogError(f"{path}: an sqlite3 file without metadata.yaml beside it; pass the ROS 2 bag folder")
    raise LogError(
        f"{path}: not a log pcavoid can read (expected an MCAP file, a ROS 1 bag or a ROS 2 bag folder)"
    )


#: Format name -> opener. A new format is one new entry.
OPENERS: dict[str, Callable[[Path], LogReader]] = {
    "mcap": McapLog,
    "ros1": _open_ros1,
    "ros2": RosbagsLog,
    "ros2-file": lambda p: RosbagsLog(p.parent),
}


class open_log:  # noqa: N801 - used like open()
    """Open a log by what it is (magic bytes, or a bag folder), as a context manager."""

    def __init__(self, path: str | Path) -> None:
        p = Path(path)
        kind = _sniff(p)
        try:
            self.reader: LogReader = OPENERS[kind](p)
        except LogError:
            raise
        except Exception as err:
            raise LogError(f"{p}: {_rosbags_reason(err)}") from err

    def __enter__(self) -> LogReader:
        return self.reader

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.reader.close()
