"""A log's messages as an MCAP writer re-logs them unchanged (``--with-source``).

:class:`SourceLog` opens a log (an MCAP file, a ROS 1 bag, a ROS 2 bag folder with sqlite3 or
MCAP storage) and yields every message, in log-time order, as a :class:`SourceMessage`: its
:class:`SourceChannel` (topic, message encoding, metadata) with its :class:`SourceSchema` (name,
encoding, data), log and publish time (integer ns) and the payload bytes as recorded. Nothing is
decoded. :func:`copy_into` writes such messages into an ``mcap`` writer, registering each schema
and channel once.

What each kind of log gives (the MCAP profiles: ``ros1`` and ``ros2`` of the MCAP spec):

- MCAP: the schema, channel and message records exactly as they are (sequence, publish time and
  channel metadata included), in log-time order; the chunks are read as the replay reads them
  (:func:`pcavoid.io.mcap_chunks.read_chunk`: size limits, decompression and CRC checked), so a
  damaged chunk's messages are dropped on every topic and counted per topic in
  :attr:`SourceLog.problems` (``messages on /chatter lost in damaged chunks``);
- ROS 1 bag: schema ``ros1msg`` named ``pkg/Type`` with the connection header's message
  definition, message encoding ``ros1``; publish time is the log time (a bag has no other);
- ROS 2 bag: schema ``ros2msg`` named ``pkg/msg/Type`` with the bag's own definition, or, for a
  bag without type definitions (rosbag2 before Iron), the one rosbags' type store generates
  (the main definition, then each dependency after a line of 80 ``=`` and ``MSG: pkg/Type``);
  message encoding as the bag says (``cdr``); publish time is the log time.

Memory stays flat: one message at a time. The ROS bags are read by pcavoid's own readers
(:func:`pcavoid.io.sources.open_log`), so what they count as problems (damaged chunks, salvaged
records) is in :attr:`SourceLog.problems`, as is what an MCAP lost; a file that is not a log is
a :class:`~pcavoid.errors.LogError` naming the file.
"""

from __future__ import annotations

import struct
from collections import Counter
from collections.abc import Collection, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Final, NamedTuple

from pcavoid.io.reader import DAMAGED_INSIDE, Channel, LogReader, ReadProblems

#: The line between the sections of a ``ros2msg``/``ros1msg`` definition.
SECTION_RULE: Final = "=" * 80


@dataclass(frozen=True)
class SourceSchema:
    """A schema record: ``name`` (``sensor_msgs/msg/LaserScan``), ``encoding`` (``ros2msg``,
    ``ros1msg``, ``protobuf``, ``jsonschema``, ...) and ``data`` (the definition)."""

    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class SourceChannel:
    """A channel record: ``topic``, ``message_encoding`` (``cdr``, ``ros1``, ...), ``metadata``
    (as sorted key/value pairs, so that the record is hashable) and its schema (``None``: the
    channel has none, schema id 0 in MCAP). ``key`` tells apart channels of the source that
    share everything else (the source's channel id)."""

    key: int
    topic: str
    message_encoding: str
    schema: SourceSchema | None
    metadata: tuple[tuple[str, str], ...] = ()

    @property
    def metadata_dict(self) -> dict[str, str]:
        return dict(self.metadata)


class SourceMessage(NamedTuple):
    """One message to re-log: its channel, log and publish time (ns), payload and sequence."""

    channel: SourceChannel
    log_time: int
    publish_time: int
    data: bytes | memoryview
    sequence: int = 0


_MESSAGE_FIELDS: Final = struct.Struct("<HIQQ")  # an MCAP message: channel, sequence, log and publish time


def _mcap_channel(summary: Any, channel: Any) -> SourceChannel:
    """A channel record of an MCAP's summary, with its schema (none for schema id 0)."""
    schema = summary.schemas.get(channel.schema_id) if channel.schema_id != 0 else None
    sch = SourceSchema(schema.name, schema.encoding, bytes(schema.data)) if schema is not None else None
    return SourceChannel(
        key=channel.id,
        topic=channel.topic,
        message_encoding=channel.message_encoding,
        schema=sch,
        metadata=tuple(sorted(channel.metadata.items())),
    )


def _starts_mcap(path: Path) -> bool:
    from pcavoid.io.magic import MCAP_MAGIC

    with path.open("rb") as f:
        return f.read(len(MCAP_MAGIC)) == MCAP_MAGIC


def _ros1_name(msgtype: str) -> str:
    """``sensor_msgs/msg/LaserScan`` -> ``sensor_msgs/LaserScan`` (the ROS 1 spelling)."""
    pkg, _, name = msgtype.rpartition("/")
    pkg = pkg.removesuffix("/msg")
    return f"{pkg}/{name}" if pkg else name


def _ros2_name(msgtype: str) -> str:
    """``sensor_msgs/LaserScan`` -> ``sensor_msgs/msg/LaserScan`` (as rosbag2 names schemas)."""
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else msgtype


def _looks_idl(text: str) -> bool:
    return any(line.lstrip().startswith("module ") for line in text.splitlines())


class _Ros2Definitions:
    """ROS 2 definitions by type: the bag's own, else generated by rosbags' type store."""

    def __init__(self) -> None:
        self._store: Any = None
        self._made: dict[str, SourceSchema | None] = {}

    def schema(self, ch: Channel) -> SourceSchema | None:
        name = _ros2_name(ch.msgtype)
        if ch.msgdef.strip():
            encoding = "ros2idl" if _looks_idl(ch.msgdef) else "ros2msg"
            return SourceSchema(name, encoding, ch.msgdef.encode())
        if name not in self._made:
            self._made[name] = self._generate(name)
        return self._made[name]

    def _generate(self, name: str) -> SourceSchema | None:
        if self._store is None:
            from rosbags.typesys import Stores, get_typestore

            self._store = get_typestore(Stores.LATEST)
        try:
            text, _digest = self._store.generate_msgdef(name, ros_version=2)
        except Exception:  # a type the store does not know: the channel goes without a schema
            return None
        return SourceSchema(name, "ros2msg", str(text).encode())


class SourceLog:
    """A log opened to copy its messages through, as a context manager.

    ``problems`` holds what the ROS bag readers counted while reading (losses and salvages);
    read it once :meth:`messages` is exhausted.
    """

    def __init__(self, path: str | Path) -> None:
        from pcavoid.io.sources import open_log

        self.path = Path(path)
        self._file: IO[bytes] | None = None
        self._reader: LogReader | None = None
        self._summary: Any = None
        if self.path.is_file() and _starts_mcap(self.path):
            self.kind = "mcap"
            self.problems = ReadProblems()
            self._file = self.path.open("rb")
            try:
                self._summary = self._read_summary()
            except BaseException:
                self._file.close()
                raise
        else:
            self._reader = open_log(self.path).reader
            self.kind = self._reader.format
            self.problems = self._reader.problems

    def _read_summary(self) -> Any:
        """The MCAP's summary, or ``None`` when it has no usable one (then the records are read
        from the start, as :class:`~pcavoid.io.mcap_log.McapLog` reads them)."""
        from mcap.reader import make_reader

        assert self._file is not None
        try:
            summary = make_reader(self._file).get_summary()
        except Exception:  # as McapLog does: read the records instead
            why = "the file is truncated or its summary is damaged"
            self.problems.add(f"summary unreadable ({why}); read the records from the start instead")
            summary = None
        self._file.seek(0)
        return summary if summary is not None and summary.channels else None

    def topics(self) -> list[str]:
        """The log's topics, in the order the log lists them."""
        if self._reader is not None:
            return [t.name for t in self._reader.topics]
        if self._summary is not None:
            return list(dict.fromkeys(c.topic for c in self._summary.channels.values()))
        return list(dict.fromkeys(m.channel.topic for m in self._scan_messages(set())))

    def messages(self, skip_topics: Collection[str] = ()) -> Iterator[SourceMessage]:
        """Every message of the log not on ``skip_topics``, in log-time order."""
        skip = set(skip_topics)
        if self._reader is None:
            if self._summary is None:
                yield from self._scan_messages(skip)
            else:
                yield from self._mcap_messages(skip)
        else:
            yield from self._bag_messages(self._reader, skip)

    def _mcap_messages(self, skip: set[str]) -> Iterator[SourceMessage]:
        """Through the chunk index, each chunk checked as the replay's reader checks it; the
        messages merged in log-time order (equal times in file order, as the ``mcap`` reader
        gives them). Without chunk indexes, the records from the start."""
        from pcavoid.io.mcap_chunks import MSG_PREFIX, merge_chunks, message_records

        summary = self._summary
        if not summary.chunk_indexes:
            yield from self._scan_messages(skip)
            return
        channels = {
            cid: _mcap_channel(summary, channel)
            for cid, channel in summary.channels.items()
            if channel.topic not in skip
        }
        delivered: Counter[int] = Counter()
        damaged = 0

        def load(index: Any) -> list[tuple[int, int, bytes]]:
            nonlocal damaged
            offsets = index.message_index_offsets
            if offsets and not any(cid in offsets for cid in channels):
                return []
            data = self._read_chunk(index)
            if data is None:
                damaged += 1
                return []
            found, cut = message_records(data, channels, self.problems.counts)
            if cut:
                self.problems.add(DAMAGED_INSIDE)
                damaged += 1
            return found

        head = MSG_PREFIX - 9  # channel, sequence, log and publish time
        chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)  # file order for ties
        for log_time, cid, body in merge_chunks(chunks, lambda c: c.message_start_time, load):
            _cid, sequence, _log, publish = _MESSAGE_FIELDS.unpack_from(body, 0)
            delivered[cid] += 1
            yield SourceMessage(channels[cid], log_time, publish, body[head:], sequence)
        if damaged:
            self._count_lost(channels, delivered)

    def _read_chunk(self, index: Any) -> bytes | memoryview | None:
        """A chunk's records, or ``None`` when it is damaged (counted as the replay counts it)."""
        from pcavoid.io.mcap_chunks import read_chunk

        assert self._file is not None
        try:
            return read_chunk(self._file, index, self.path.stat().st_size)
        except ValueError as err:
            self.problems.add(f"damaged chunks skipped ({err})")
            return None

    def _count_lost(self, channels: dict[int, SourceChannel], delivered: Counter[int]) -> None:
        """Per topic, the messages the file's statistics promise that damaged chunks did not
        deliver (the replay's reader counts the scan topics the same way)."""
        stats = self._summary.statistics
        if stats is None:
            return
        promised: Counter[str] = Counter()
        got: Counter[str] = Counter()
        for cid, ch in channels.items():
            promised[ch.topic] += stats.channel_message_counts.get(cid, 0)
            got[ch.topic] += delivered[cid]
        for topic, n in promised.items():
            if got[topic] < n:
                self.problems.add(f"messages on {topic} lost in damaged chunks", n - got[topic])

    def _scan_messages(self, skip: set[str]) -> Iterator[SourceMessage]:
        """Without a usable summary (or without chunk indexes): the records in file order,
        whatever is intact (the scan checks every chunk and counts its problems); channel
        metadata is kept where a summary lists the channel (the scan does not read it)."""
        from pcavoid.io.mcap_scan import ChannelRec, McapScan, MessageRec

        assert self._file is not None
        scan = McapScan(self._file, self.path.stat().st_size)
        listed = self._summary.channels if self._summary is not None else {}
        channels: dict[int, SourceChannel | None] = {}
        for rec in scan.records():
            if isinstance(rec, ChannelRec) and rec.id not in channels:
                s = scan.schemas.get(rec.schema_id)
                sch = SourceSchema(s.name, s.encoding, s.data) if s is not None and rec.schema_id else None
                known = listed.get(rec.id)
                metadata = tuple(sorted(known.metadata.items())) if known is not None else ()
                ch = SourceChannel(rec.id, rec.topic, rec.message_encoding, sch, metadata)
                channels[rec.id] = None if rec.topic in skip else ch
            elif isinstance(rec, MessageRec):
                if rec.channel_id not in channels:
                    self.problems.add("messages before (or without) their channel record skipped")
                    continue
                found = channels[rec.channel_id]
                if found is not None:
                    yield SourceMessage(found, rec.log_time, rec.publish_time, rec.data, rec.sequence)
        for kind, n in scan.problems.items():
            self.problems.counts[kind] = max(self.problems.counts[kind], n)

    def _bag_messages(self, reader: LogReader, skip: set[str]) -> Iterator[SourceMessage]:
        topics = [t.name for t in reader.topics if t.name not in skip]
        channels: dict[int, SourceChannel] = {}
        ros2 = _Ros2Definitions()
        for msg in reader.messages(topics):
            ch = channels.get(msg.channel.key)
            if ch is None:
                ch = channels[msg.channel.key] = self._bag_channel(msg.channel, ros2)
            yield SourceMessage(ch, msg.time_ns, msg.time_ns, msg.data)

    def _bag_channel(self, ch: Channel, ros2: _Ros2Definitions) -> SourceChannel:
        if ch.encoding == "ros1":
            schema: SourceSchema | None = SourceSchema(_ros1_name(ch.msgtype), "ros1msg", ch.msgdef.encode())
        else:
            schema = ros2.schema(ch)
        return SourceChannel(ch.key, ch.topic, ch.encoding, schema)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
        if self._reader is not None:
            self._reader.close()

    def __enter__(self) -> SourceLog:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def source_messages(path: str | Path, skip_topics: Collection[str] = ()) -> Iterator[SourceMessage]:
    """Every message of the log at ``path`` not on ``skip_topics``, in log-time order, ready to
    re-log (see :class:`SourceLog`; the log is closed when the iterator is exhausted or closed)."""
    with SourceLog(path) as log:
        yield from log.messages(skip_topics)


@dataclass
class ChannelTable:
    """The schemas and channels registered in one ``mcap`` writer, each once.

    Pass the same table to several :func:`copy_into` calls on one writer (copying a source in
    time windows between other writes), so that nothing is registered twice.
    """

    writer: Any
    schemas: dict[SourceSchema, int] = field(default_factory=dict)
    channels: dict[SourceChannel, int] = field(default_factory=dict)

    def channel_id(self, ch: SourceChannel) -> int:
        found = self.channels.get(ch)
        if found is not None:
            return found
        schema_id = 0
        if ch.schema is not None:
            schema_id = self.schemas.get(ch.schema, 0)
            if not schema_id:
                s = ch.schema
                schema_id = self.schemas[s] = self.writer.register_schema(s.name, s.encoding, s.data)
        cid: int = self.writer.register_channel(ch.topic, ch.message_encoding, schema_id, ch.metadata_dict)
        self.channels[ch] = cid
        return cid


def copy_into(writer: Any, messages: Iterable[SourceMessage], *, table: ChannelTable | None = None) -> int:
    """Add ``messages`` to the started ``mcap.writer.Writer`` ``writer``, each schema and channel
    registered once (in ``table`` when given, so that later calls share it); returns how many
    messages were added."""
    if table is None:
        table = ChannelTable(writer)
    elif table.writer is not writer:
        raise ValueError("the channel table belongs to another writer")
    ids = table.channels
    n = 0
    add = writer.add_message
    for msg in messages:
        ch = msg.channel
        cid = ids.get(ch)
        if cid is None:
            cid = table.channel_id(ch)
        add(cid, log_time=msg.log_time, data=msg.data, publish_time=msg.publish_time, sequence=msg.sequence)
        n += 1
    return n
