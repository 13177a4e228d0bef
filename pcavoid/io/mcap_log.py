"""The plain MCAP reader (:class:`McapLog`): through the chunk index, or record by record."""

from __future__ import annotations

from collections import Counter
from collections.abc import Collection, Iterator
from pathlib import Path
from typing import Any

from pcavoid.errors import LogError
from pcavoid.io.names import normalize_msgtype
from pcavoid.io.reader import (
    DAMAGED_INSIDE,
    Channel,
    RawBlock,
    RawMessage,
    ReadProblems,
    TopicInfo,
    group_topics,
)
from pcavoid.text import one_line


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
        self._topics = group_topics(list(self._channels.values()), counts)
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
                    msgtype=normalize_msgtype(schema.name if schema else ""),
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
            msgtype=normalize_msgtype(name),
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
    text = one_line(err)
    if "exceeds limit" in text or "EndOfFile" in type(err).__name__ or "truncat" in text.lower():
        return "the file is truncated or its summary is damaged"
    return f"its summary cannot be read: {text}"
