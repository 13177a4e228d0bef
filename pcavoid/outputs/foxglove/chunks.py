"""pcavoid's one MCAP writer: an indexed MCAP written a whole chunk at a time, on a worker thread.

Both of pcavoid's MCAP outputs are written here: a replay's ``decisions.mcap``
(:mod:`pcavoid.outputs.foxglove.writer`, a chunk per batch, built in numpy: :meth:`ChunkedMcap.chunk`)
with its ``--with-source`` copy, and a simulated run's log (:mod:`pcavoid.studies.run_log`,
message by message: :class:`MessageChunks`, the face of ``mcap.writer.Writer`` that it needs).

Why not the ``mcap`` library's ``Writer``: it takes one message at a time (a record builder per
message, a message index entry per message, in Python), and a replay makes 3 to 4 messages per
frame and configuration. Here a chunk's data is handed over whole (or gathered from messages
already serialized), its message indexes are numpy arrays, and it is compressed (zstd, level
:data:`ZSTD_LEVEL`, with the zstd frame's checksum) and written by a worker thread while the
caller makes the next one: at most two chunks wait (memory stays flat). The file holds what the
``mcap`` writer writes: the header, schemas and channels, chunks each followed by their message
indexes, metadata records, the data end, and a summary (schemas, channels, statistics, chunk
indexes, metadata indexes, summary offsets) with its CRC. A chunk's own CRC is 0 ("not
checked", as the format allows): the zstd checksum (xxHash64, checked by every zstd
decompressor) covers the same bytes at less cost. Importing this module imports neither
``mcap.writer`` nor ``importlib.metadata`` (30 ms of every ``-o d.mcap``).

Measured again for issue 24: ``python bench/bench_mcap_writers.py`` rewrites every message of a
file, already serialized, with each writer (median of 5, 2 shared cores). The decisions of
``pcavoid replay bench/out/scans720_5000.mcap --kernel greedy --kernel gaussian`` (25,001
messages, 16 MB): ``mcap.writer.Writer`` 438 ms, this module's :class:`MessageChunks` 230 ms;
the whole ``-o d.mcap`` of that replay, its messages built too, adds 0.45 s (1.06 s against
0.61 s without output, whole commands, median of 5). A simulated run's log of 754 steps: laser
(3,095 messages) 19.9 ms against 9.6 ms, sonar ring (14,405 messages) 77.9 ms against
23.2 ms. So the run logs are written here too (issue 24: one MCAP writing path), not the
decisions by the library's ``Writer``.
"""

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
    Metadata,
    MetadataIndex,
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
MESSAGE_HEAD_DTYPE: Final = np.dtype(
    [
        ("op", "u1"),
        ("length", "<u8"),
        ("channel", "<u2"),
        ("sequence", "<u4"),
        ("log", "<u8"),
        ("publish", "<u8"),
    ]
)  # an MCAP Message record's head, packed: 31 bytes


def message_heads(
    channel: int, log: NDArray[np.int64], publish: NDArray[np.int64], data_sizes: NDArray[np.int64]
) -> NDArray[np.uint8]:
    """The heads of a channel's MCAP Message records (opcode, record length, channel, sequence 0,
    log and publish time): uint8 (F, 31)."""
    heads = np.zeros(len(log), MESSAGE_HEAD_DTYPE)
    heads["op"] = Opcode.MESSAGE
    heads["length"] = data_sizes + 22
    heads["channel"] = channel
    heads["log"] = log
    heads["publish"] = publish
    out: NDArray[np.uint8] = heads.view(np.uint8).reshape(len(log), MESSAGE_HEAD_DTYPE.itemsize)
    return out


# -- the MCAP file ------------------------------------------------------------------------------------

_MAGIC: Final = MCAP_MAGIC
_INDEX_ENTRY: Final = np.dtype([("time", "<u8"), ("offset", "<u8")])


def _built(builder: RecordBuilder) -> bytes:
    data: bytes = builder.end()  # type: ignore[no-untyped-call]
    return data


class Indexed:
    """One channel's messages of one chunk: log times and offsets in the chunk's data."""

    def __init__(self, channel: int, log: NDArray[np.int64], offsets: NDArray[np.int64]) -> None:
        self.channel, self.log, self.offsets = channel, log, offsets


def single_message(channel: int, log: int, data: bytes) -> tuple[NDArray[np.uint8], list[Indexed]]:
    """One message as a chunk's data."""
    head = message_heads(
        channel, np.array([log], np.int64), np.array([log], np.int64), np.array([len(data)], np.int64)
    )
    return np.frombuffer(head.tobytes() + data, np.uint8), [
        Indexed(channel, np.array([log], np.int64), np.zeros(1, np.int64))
    ]


class ChunkedMcap:
    """An indexed MCAP written a chunk per batch, its chunks compressed on a worker thread."""

    def __init__(self, stream: IO[bytes], library: str, *, profile: str = "") -> None:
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
        self._metadata: list[Metadata] = []
        head = RecordBuilder()
        Header(profile=profile, library=library).write(head)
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

    def metadata(self, name: str, data: dict[str, str]) -> None:
        """A Metadata record ``name`` (string keys and values), written after the last chunk."""
        self._metadata.append(Metadata(name=name, metadata=dict(data)))

    def _queue(self, record: Schema | Channel) -> None:
        builder = RecordBuilder()
        record.write(builder)
        self._queued += _built(builder)

    def chunk(
        self, data: NDArray[np.uint8], messages: Sequence[Indexed], fill: Callable[[], None] | None = None
    ) -> None:
        """One chunk: its data (message records) and where each channel's messages are in it;
        ``fill``, if given, completes the data on the writer's thread."""
        messages = [m for m in messages if len(m.log)]
        if messages:
            self._chunk(data, sorted(messages, key=lambda m: m.channel), fill)

    def messages(self, messages: Sequence[tuple[int, int, int, int, bytes]]) -> None:
        """Messages ``(channel, sequence, log_time, publish_time, data)`` of any channels as one
        chunk, in this order, with a message index per channel (in order of first appearance)."""
        if not messages:
            return
        head = _MESSAGE_HEAD.pack
        records = [head(Opcode.MESSAGE, len(d) + 22, ch, seq, t, p) + d for ch, seq, t, p, d in messages]
        sizes = np.fromiter(map(len, records), np.int64, len(records))
        offsets = np.cumsum(sizes) - sizes
        channels = np.fromiter((m[0] for m in messages), np.int64, len(messages))
        times = np.fromiter((m[2] for m in messages), np.int64, len(messages))
        indexed = []
        for channel in dict.fromkeys(channels.tolist()):
            mine = channels == channel
            indexed.append(Indexed(channel, times[mine], offsets[mine]))
        self._chunk(b"".join(records), indexed)

    def _chunk(
        self,
        data: bytes | NDArray[np.uint8],
        messages: Sequence[Indexed],
        fill: Callable[[], None] | None = None,
    ) -> None:
        indexes = []
        for m in messages:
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
        """Writes what is left, the metadata, the summary (schemas, channels, statistics, chunk
        and metadata indexes, their offsets) and the footer."""
        self._drain()
        self._pool.shutdown()
        self._write(self._queued)
        metadata_indexes = []
        for record in self._metadata:
            built = RecordBuilder()
            record.write(built)
            data = _built(built)
            metadata_indexes.append(MetadataIndex(offset=self._offset, length=len(data), name=record.name))
            self._write(data)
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
            metadata_count=len(self._metadata),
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
            (Opcode.METADATA_INDEX, metadata_indexes),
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


#: :class:`MessageChunks` writes chunks of about this many bytes (uncompressed; recorders write
#: 768 KiB to 4 MiB, the ``mcap`` writer 1 MiB).
CHUNK_BYTES: Final = 4 << 20


class MessageChunks:
    """The face of an ``mcap`` writer (``register_schema``, ``register_channel``,
    ``add_message``) over a :class:`ChunkedMcap`: messages already serialized, gathered into a
    chunk per ``chunk_bytes`` (:meth:`ChunkedMcap.messages`). ``--with-source`` copies a log
    through it (:func:`pcavoid.io.passthrough.copy_into`), and a simulated run's log is written
    with it. Call :meth:`flush` before the writer's ``finish``."""

    def __init__(self, mcap: ChunkedMcap, chunk_bytes: int = CHUNK_BYTES) -> None:
        self._mcap = mcap
        self._chunk_bytes = chunk_bytes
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
        self._bytes += len(data) + _MESSAGE_HEAD.size
        if self._bytes >= self._chunk_bytes:
            self.flush()

    def flush(self) -> None:
        self._mcap.messages(self._pending)
        self._pending, self._bytes = [], 0
