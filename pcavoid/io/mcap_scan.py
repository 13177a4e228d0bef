"""Read an MCAP file record by record from the start, saving what a damaged file still holds.

Used when a file has no summary (unindexed, or truncated before its footer) or when the
``mcap`` library cannot read its summary. Like ``mcap recover``, it keeps every intact record:
it stops at a truncation, skips a chunk whose CRC or decompression fails, refuses declared
lengths that run past the file (no allocation from a declared size), and counts every kind of
problem it meets. Record layouts: https://mcap.dev/spec
"""

from __future__ import annotations

import struct
import zlib
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from typing import IO

from pcavoid.io.decompress import decompress
from pcavoid.io.limits import MAX_CHUNK_BYTES
from pcavoid.io.magic import MCAP_MAGIC
from pcavoid.io.mcap_chunks import MESSAGE

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_CHUNK, OP_DATA_END = 0x01, 0x02, 0x03, 0x04, 0x06, 0x0F
_REC = struct.Struct("<BQ")
_CHUNK = struct.Struct("<QQQI")
_MSG = struct.Struct("<HIQQ")


@dataclass(frozen=True)
class SchemaRec:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class ChannelRec:
    id: int
    schema_id: int
    topic: str
    message_encoding: str


@dataclass(frozen=True)
class MessageRec:
    channel_id: int
    log_time: int
    data: memoryview
    sequence: int = 0
    publish_time: int = 0


class _ShortError(Exception):
    """A field runs past the end of its record."""


def _str(buf: memoryview, pos: int, end: int) -> tuple[str, int]:
    if pos + 4 > end:
        raise _ShortError
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    if pos + n > end:
        raise _ShortError
    return bytes(buf[pos : pos + n]).decode("utf-8", "replace"), pos + n


def _schema(buf: memoryview, pos: int, end: int) -> SchemaRec:
    if pos + 2 > end:
        raise _ShortError
    (sid,) = struct.unpack_from("<H", buf, pos)
    name, pos = _str(buf, pos + 2, end)
    encoding, pos = _str(buf, pos, end)
    if pos + 4 > end:
        raise _ShortError
    (n,) = struct.unpack_from("<I", buf, pos)
    if pos + 4 + n > end:
        raise _ShortError
    return SchemaRec(sid, name, encoding, bytes(buf[pos + 4 : pos + 4 + n]))


def _channel(buf: memoryview, pos: int, end: int) -> ChannelRec:
    if pos + 4 > end:
        raise _ShortError
    cid, sid = struct.unpack_from("<HH", buf, pos)
    topic, pos = _str(buf, pos + 4, end)
    encoding, pos = _str(buf, pos, end)
    return ChannelRec(cid, sid, topic, encoding)


class McapScan:
    """One sequential pass over an MCAP file; :attr:`problems` counts what was wrong."""

    def __init__(self, f: IO[bytes], size: int, *, check_crc: bool = True) -> None:
        self.f = f
        self.size = size
        self.check_crc = check_crc
        self.problems: Counter[str] = Counter()
        self.schemas: dict[int, SchemaRec] = {}
        self.channels: dict[int, ChannelRec] = {}

    def records(self) -> Iterator[SchemaRec | ChannelRec | MessageRec]:
        """Schemas, channels and messages in file order (messages of a chunk in record order)."""
        f = self.f
        f.seek(0)
        if f.read(8) != MCAP_MAGIC:
            self.problems["the file does not start with the MCAP magic"] += 1
            return
        pos = 8
        while True:
            head = f.read(9)
            if len(head) == 0:
                self.problems["the file ends without a footer (truncated at a record boundary)"] += 1
                return
            if len(head) < 9:
                self.problems["the file ends inside a record (truncated)"] += 1
                return
            op, length = _REC.unpack(head)
            if length > self.size - pos - 9:
                what = "a chunk" if op == OP_CHUNK else "a record"
                self.problems[
                    f"the file ends inside {what} (truncated, or a damaged length): its messages are lost"
                ] += 1
                return
            pos += 9 + length
            if op in (OP_FOOTER, OP_DATA_END):
                return
            if op not in (OP_SCHEMA, OP_CHANNEL, OP_CHUNK, MESSAGE):
                f.seek(length, 1)
                continue
            if length > MAX_CHUNK_BYTES + (1 << 20):  # not read into memory: stepped over
                what = "chunks" if op == OP_CHUNK else "records"
                limit = MAX_CHUNK_BYTES >> 20
                kind = f"{what} longer than the {limit} MiB limit skipped (their messages are lost)"
                self.problems[kind] += 1
                f.seek(length, 1)
                continue
            body = memoryview(f.read(length))
            if op == OP_CHUNK:
                yield from self._chunk(body)
            else:
                yield from self._items(body, 0, len(body), op)

    def _items(
        self, buf: memoryview, start: int, end: int, op: int
    ) -> Iterator[SchemaRec | ChannelRec | MessageRec]:
        try:
            if op == OP_SCHEMA:
                s = _schema(buf, start, end)
                self.schemas[s.id] = s
                yield s
            elif op == OP_CHANNEL:
                c = _channel(buf, start, end)
                self.channels[c.id] = c
                yield c
            elif op == MESSAGE:
                if end - start < 22:
                    raise _ShortError
                cid, seq, log_time, pub = _MSG.unpack_from(buf, start)
                yield MessageRec(cid, log_time, buf[start + 22 : end], seq, pub)
        except _ShortError:
            self.problems["records whose fields run past their end (damaged)"] += 1

    def _chunk(self, body: memoryview) -> Iterator[SchemaRec | ChannelRec | MessageRec]:
        try:
            if len(body) < _CHUNK.size + 4:
                raise _ShortError
            _t0, _t1, size, crc = _CHUNK.unpack_from(body, 0)
            compression, pos = _str(body, _CHUNK.size, len(body))
            if pos + 8 > len(body):
                raise _ShortError
            (n,) = struct.unpack_from("<Q", body, pos)
            pos += 8
            if pos + n > len(body):
                raise _ShortError
            data = decompress(compression, body[pos : pos + n], size)
        except _ShortError:
            self.problems["chunks whose header is damaged (their messages are lost)"] += 1
            return
        except ValueError as err:
            self.problems[f"chunks that do not decompress ({err}; their messages are lost)"] += 1
            return
        if self.check_crc and crc != 0 and zlib.crc32(data) != crc:
            self.problems["chunks that fail their CRC check (their messages are lost)"] += 1
            return
        view = memoryview(data)
        p, end = 0, len(view)
        while p + 9 <= end:
            op, length = _REC.unpack_from(view, p)
            if length > end - p - 9:
                self.problems["chunks whose records run past their end (the rest of the chunk is lost)"] += 1
                return
            if op in (OP_SCHEMA, OP_CHANNEL, MESSAGE):
                yield from self._items(view, p + 9, p + 9 + length, op)
            p += 9 + length


def largest_chunk(f: IO[bytes], size: int) -> int:
    """The largest uncompressed size any chunk record of an MCAP file declares (0: none), read
    from the chunk headers alone (nothing is decompressed); stops where the file is cut."""
    f.seek(0)
    if f.read(8) != MCAP_MAGIC:
        return 0
    pos, largest = 8, 0
    while pos + 9 <= size:
        f.seek(pos)
        op, length = _REC.unpack(f.read(9))
        if op in (OP_FOOTER, OP_DATA_END) or length > size - pos - 9:
            break
        if op == OP_CHUNK and length >= _CHUNK.size:
            _t0, _t1, declared, _crc = _CHUNK.unpack(f.read(_CHUNK.size))
            largest = max(largest, declared)
        pos += 9 + length
    return largest
