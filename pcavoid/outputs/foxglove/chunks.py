"""The fast chunked MCAP writer: an indexed MCAP written a chunk at a time on a worker thread."""

from __future__ import annotations

import struct
import zlib
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import IO, Any, Final

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Schema,
    Statistics,
    SummaryOffset,
)
from numpy.typing import NDArray

from pcavoid.io.decompress import zstd_compressor
from pcavoid.io.magic import MCAP_MAGIC

#: The chunks' zstd level: -2 compresses faster than 1 or -1 here and the file is 2 % larger
#: (183 MB against 179 MB on the benchmark log); -3 to -5 compress 1.3 to 1.7 times faster but
#: the file grows by a third to a half, and the command is no faster (docs/decisions.md).
ZSTD_LEVEL: Final = -2


_MESSAGE_HEAD: Final = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log and publish times
_MESSAGE_DTYPE: Final = np.dtype(
    [
        ("op", "u1"),
        ("length", "<u8"),
        ("channel", "<u2"),
        ("sequence", "<u4"),
        ("log", "<u8"),
        ("publish", "<u8"),
    ]
)  # an MCAP Message record's head, packed: 31 bytes


def _message_heads(
    channel: int, log: NDArray[np.int64], publish: NDArray[np.int64], data_sizes: NDArray[np.int64]
) -> NDArray[np.uint8]:
    """The heads of a channel's MCAP Message records (opcode, record length, channel, sequence 0,
    log and publish time): uint8 (F, 31)."""
    heads = np.zeros(len(log), _MESSAGE_DTYPE)
    heads["op"] = Opcode.MESSAGE
    heads["length"] = data_sizes + 22
    heads["channel"] = channel
    heads["log"] = log
    heads["publish"] = publish
    out: NDArray[np.uint8] = heads.view(np.uint8).reshape(len(log), _MESSAGE_DTYPE.itemsize)
    return out


# -- the MCAP file ------------------------------------------------------------------------------------

_MAGIC: Final = MCAP_MAGIC
_INDEX_ENTRY: Final = np.dtype([("time", "<u8"), ("offset", "<u8")])


def _built(builder: RecordBuilder) -> bytes:
    data: bytes = builder.end()  # type: ignore[no-untyped-call]
    return data


class _Indexed:
    """One channel's messages of one chunk: log times and offsets in the chunk's data."""

    def __init__(self, channel: int, log: NDArray[np.int64], offsets: NDArray[np.int64]) -> None:
        self.channel, self.log, self.offsets = channel, log, offsets


def _single(channel: int, log: int, data: bytes) -> tuple[NDArray[np.uint8], list[_Indexed]]:
    """One message as a chunk's data."""
    head = _message_heads(
        channel, np.array([log], np.int64), np.array([log], np.int64), np.array([len(data)], np.int64)
    )
    return np.frombuffer(head.tobytes() + data, np.uint8), [
        _Indexed(channel, np.array([log], np.int64), np.zeros(1, np.int64))
    ]


class _ChunkedMcap:
    """An indexed MCAP written a chunk per batch, its chunks compressed on a worker thread."""

    def __init__(self, stream: IO[bytes], library: str) -> None:
        self._stream = stream
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="mcap-chunks")
        self._pending: deque[Future[None]] = deque()
        self._compress = zstd_compressor(ZSTD_LEVEL, checksum=True)
        self.schemas: list[Schema] = []
        self.channels: list[Channel] = []
        self.counts: dict[int, int] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._start: int | None = None
        self._end = 0
        self._offset = 0
        self._queued = b""
        head = RecordBuilder()
        Header(profile="", library=library).write(head)
        self._queued = _MAGIC + _built(head)

    def schema(self, name: str, encoding: str, data: bytes) -> int:
        record = Schema(id=len(self.schemas) + 1, name=name, encoding=encoding, data=data)
        self.schemas.append(record)
        self._queue(record)
        return record.id

    def channel(self, topic: str, encoding: str, schema: int, metadata: dict[str, str] | None = None) -> int:
        record = Channel(
            id=len(self.channels),
            topic=topic,
            message_encoding=encoding,
            schema_id=schema,
            metadata=dict(metadata or {}),
        )
        self.channels.append(record)
        self.counts[record.id] = 0
        self._queue(record)
        return record.id

    def _queue(self, record: Schema | Channel) -> None:
        builder = RecordBuilder()
        record.write(builder)
        self._queued += _built(builder)

    def chunk(
        self, data: NDArray[np.uint8], messages: Sequence[_Indexed], fill: Callable[[], None] | None = None
    ) -> None:
        """One chunk: its data (message records) and where each channel's messages are in it;
        ``fill``, if given, completes the data on the writer's thread."""
        messages = [m for m in messages if len(m.log)]
        if not messages:
            return
        indexes = []
        for m in sorted(messages, key=lambda m: m.channel):
            self.counts[m.channel] += len(m.log)
            entries = np.empty(len(m.log), _INDEX_ENTRY)
            entries["time"], entries["offset"] = m.log, m.offsets
            body = entries.tobytes()
            head = struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 6 + len(body), m.channel, len(body))
            indexes.append((m.channel, head + body))
        start = int(min(int(m.log.min()) for m in messages))
        end = int(max(int(m.log.max()) for m in messages))
        self._start = start if self._start is None else min(self._start, start)
        self._end = max(self._end, end)
        queued, self._queued = self._queued, b""
        self._submit(lambda: self._write_chunk(queued, data, indexes, start, end, fill))

    def _submit(self, job: Callable[[], None]) -> None:
        self._pending.append(self._pool.submit(job))
        while len(self._pending) > 2:  # memory stays flat: the replay waits for the writer
            self._pending.popleft().result()

    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._offset += len(data)

    def _write_chunk(
        self,
        queued: bytes,
        data: bytes | NDArray[np.uint8],
        indexes: list[tuple[int, bytes]],
        start: int,
        end: int,
        fill: Callable[[], None] | None = None,
    ) -> None:
        self._write(queued)
        if fill is not None:
            fill()
        view = memoryview(data)  # type: ignore[arg-type]  # numpy arrays are buffers
        compressed = self._compress(view)
        crc = 0  # none: the zstd frame's own checksum (xxHash64, faster) covers the same bytes
        head = struct.pack(
            "<BQQQQI", Opcode.CHUNK, 8 * 3 + 4 + 4 + 4 + 8 + len(compressed), start, end, len(data), crc
        )
        head += struct.pack("<I", 4) + b"zstd" + struct.pack("<Q", len(compressed))
        chunk_start = self._offset
        self._write(head)
        self._write(compressed)
        chunk_length = self._offset - chunk_start
        index_start = self._offset
        index_offsets = {}
        for channel, record in indexes:
            index_offsets[channel] = self._offset
            self._write(record)
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=start,
                message_end_time=end,
                chunk_start_offset=chunk_start,
                chunk_length=chunk_length,
                message_index_offsets=index_offsets,
                message_index_length=self._offset - index_start,
                compression="zstd",
                compressed_size=len(compressed),
                uncompressed_size=len(data),
            )
        )

    def _drain(self) -> None:
        while self._pending:
            self._pending.popleft().result()

    def finish(self) -> None:
        """Writes what is left, the summary (schemas, channels, statistics, chunk indexes, their
        offsets) and the footer."""
        self._drain()
        self._pool.shutdown()
        self._write(self._queued)
        end = RecordBuilder()
        DataEnd(0).write(end)
        self._write(_built(end))
        summary_start = self._offset
        builder = RecordBuilder()
        offsets: list[SummaryOffset] = []
        statistics = Statistics(
            message_count=sum(self.counts.values()),
            schema_count=len(self.schemas),
            channel_count=len(self.channels),
            attachment_count=0,
            metadata_count=0,
            chunk_count=len(self._chunk_indexes),
            message_start_time=self._start or 0,
            message_end_time=self._end,
            channel_message_counts=dict(self.counts),
        )
        groups: list[tuple[Opcode, Sequence[Any]]] = [
            (Opcode.SCHEMA, self.schemas),
            (Opcode.CHANNEL, self.channels),
            (Opcode.STATISTICS, [statistics]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
        ]
        for opcode, records in groups:
            if records:
                group_start = builder.count
                for record in records:
                    record.write(builder)
                offsets.append(
                    SummaryOffset(opcode, summary_start + group_start, builder.count - group_start)
                )
        summary_offset_start = summary_start + builder.count
        for offset in offsets:
            offset.write(builder)
        summary = _built(builder)
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start), crc)
        footer = RecordBuilder()
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc).write(
            footer
        )
        self._write(summary + _built(footer) + _MAGIC)

    def abort(self) -> None:
        """Stops the worker (after the chunk it is writing): nothing is written after this."""
        for future in self._pending:
            future.cancel()
        self._pool.shutdown(wait=True, cancel_futures=True)


#: Messages of a copied source are written in chunks of about this many bytes (uncompressed).
SOURCE_CHUNK_BYTES: Final = 4 << 20


class _SourceCopy:
    """``--with-source``: the face of an ``mcap`` writer that :func:`pcavoid.io.passthrough.copy_into`
    writes through, into the writer's chunks (a chunk per :data:`SOURCE_CHUNK_BYTES`)."""

    def __init__(self, mcap: _ChunkedMcap) -> None:
        self._mcap = mcap
        self._pending: list[tuple[int, int, int, int, bytes]] = []
        self._bytes = 0

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        return self._mcap.schema(name, encoding, data)

    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str] | None = None
    ) -> int:
        return self._mcap.channel(topic, message_encoding, schema_id, metadata)

    def add_message(
        self, channel_id: int, log_time: int, data: bytes | memoryview, publish_time: int, sequence: int = 0
    ) -> None:
        self._pending.append((channel_id, sequence, log_time, publish_time, bytes(data)))
        self._bytes += len(data) + 31
        if self._bytes >= SOURCE_CHUNK_BYTES:
            self.flush()

    def flush(self) -> None:
        if self._pending:
            _message_chunk(self._mcap, self._pending)
        self._pending, self._bytes = [], 0


def _message_chunk(mcap: _ChunkedMcap, messages: Sequence[tuple[int, int, int, int, bytes]]) -> None:
    """Messages ``(channel, sequence, log_time, publish_time, data)`` of any channels as one chunk,
    with a message index per channel."""
    head = _MESSAGE_HEAD.pack
    records = [head(Opcode.MESSAGE, len(d) + 22, ch, seq, t, p) + d for ch, seq, t, p, d in messages]
    sizes = np.fromiter(map(len, records), np.int64, len(records))
    offsets = np.cumsum(sizes) - sizes
    channels = np.fromiter((m[0] for m in messages), np.int64, len(messages))
    times = np.fromiter((m[2] for m in messages), np.int64, len(messages))
    indexes = []
    for channel in dict.fromkeys(channels.tolist()):
        mine = channels == channel
        entries = np.empty(int(mine.sum()), _INDEX_ENTRY)
        entries["time"], entries["offset"] = times[mine], offsets[mine]
        body = entries.tobytes()
        indexes.append(
            (channel, struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 6 + len(body), channel, len(body)) + body)
        )
        mcap.counts[channel] += int(mine.sum())
    start, end = int(times.min()), int(times.max())
    mcap._start = start if mcap._start is None else min(mcap._start, start)
    mcap._end = max(mcap._end, end)
    queued, mcap._queued = mcap._queued, b""
    data = b"".join(records)
    mcap._submit(lambda: mcap._write_chunk(queued, data, indexes, start, end))
