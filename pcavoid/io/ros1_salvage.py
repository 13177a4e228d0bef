"""Salvage reader for ROS 1 bags (format 2.0) whose index is damaged.

rosbags' ROS 1 reader trusts the index at the end of a bag and refuses a bag whose index
records are inconsistent, although the chunks holding the messages are usually intact.
This module ignores the index: it reads the file sequentially from the magic line on, one
record (one chunk) at a time, and yields the messages found in the chunks, in file order.

Damage never raises: every problem met is counted in :attr:`Ros1SalvageReader.report`
under one of these kinds, and reading goes on where that is safe:

``'truncated record'``
    a record runs past the end of the file; reading stops, everything before is kept.
``'damaged record'``
    a record header is malformed (a field without ``=``, no ``op``, a ``conn``/``time``
    field of the wrong size, a connection without type or topic); the record is skipped.
    A header longer than :data:`MAX_HEADER_LEN` means the reader lost its place: it stops.
``'damaged chunk'``
    a chunk does not decompress, its uncompressed size disagrees with its ``size`` field,
    or a record inside it runs past its end; the rest of that chunk is skipped.
``'unknown compression'``
    a chunk compressed with something else than none, bz2 or lz4; the chunk is skipped.
``'oversized chunk'``
    a chunk declaring more than :data:`pcavoid.io.limits.MAX_CHUNK_BYTES` uncompressed (or
    holding more compressed); it is skipped unread. Decompression never produces more than
    a chunk's declared ``size`` + 1 bytes, so a chunk that lies about its size is damaged.
``'unknown record'``
    a record with an unknown ``op``, or a record that has no business inside a chunk.
``'damaged index record'``
    an index-data or chunk-info record whose ``data_len`` disagrees with its ``count`` (the
    known writer bug: ``count * 20`` declared, ``count * 12`` written); the reader steps over
    the bytes actually written when the declared length does not lead to a record.
``'unknown connection'``
    a message whose connection id has no connection record anywhere in the file.
``'conflicting connection'``
    a second connection record for an id, with different content; the first one is kept.

Only :class:`pcavoid.errors.LogError` is raised: for a file that cannot be opened or read,
or that is not a ROS 1 bag of format 2.0.
"""

from __future__ import annotations

import os
import re
import struct
from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, Final

from pcavoid.errors import LogError
from pcavoid.io.decompress import DecompressError, decompress
from pcavoid.io.limits import MAX_CHUNK_BYTES

__all__ = ["MAX_HEADER_LEN", "Ros1Connection", "Ros1SalvageReader", "SalvageReport"]

MAGIC: Final = b"#ROSBAG V2.0\n"

OP_MSGDATA = 0x02
OP_BAGHEADER = 0x03
OP_IDXDATA = 0x04
OP_CHUNK = 0x05
OP_CHUNKINFO = 0x06
OP_CONNECTION = 0x07
_KNOWN_OPS = frozenset({OP_MSGDATA, OP_BAGHEADER, OP_IDXDATA, OP_CHUNK, OP_CHUNKINFO, OP_CONNECTION})

#: Largest record header believed. Real headers hold a few short fields (< 1 KiB); a longer
#: one means the reader is not at a record boundary any more.
MAX_HEADER_LEN = 1 << 20

#: The compressions of the ROS 1 bag format (rosbag writes these three).
ROS1_COMPRESSIONS = frozenset({"none", "bz2", "lz4"})

TRUNCATED_RECORD = "truncated record"
DAMAGED_RECORD = "damaged record"
DAMAGED_CHUNK = "damaged chunk"
UNKNOWN_COMPRESSION = "unknown compression"
OVERSIZED_CHUNK = "oversized chunk"
UNKNOWN_RECORD = "unknown record"
DAMAGED_INDEX = "damaged index record"
UNKNOWN_CONNECTION = "unknown connection"
CONFLICTING_CONNECTION = "conflicting connection"

_U32 = struct.Struct("<I")
_TIME = struct.Struct("<II")
_OTHER_MAGIC = re.compile(rb"#ROS(?:BAG|RECORD) V(\d+\.\d+)")


@dataclass(frozen=True)
class Ros1Connection:
    """One connection record of a ROS 1 bag."""

    conn_id: int
    topic: str
    msgtype: str  # as in the bag, e.g. 'sensor_msgs/LaserScan'
    md5sum: str
    msgdef: str  # message_definition text ('' if absent)


@dataclass
class SalvageReport:
    """What one sequential pass over a bag found.

    ``messages`` counts the message records recovered (of every topic, before any topic or
    time filter, only those whose connection is known), ``chunks`` the chunk records met
    (intact or not), ``damaged`` the problems met, by kind (see the module docstring).
    """

    messages: int = 0
    chunks: int = 0
    damaged: dict[str, int] = field(default_factory=dict)

    def note(self, kind: str, count: int = 1) -> None:
        """Count ``count`` problems of ``kind``."""
        self.damaged[kind] = self.damaged.get(kind, 0) + count


def _u32(raw: bytes) -> int | None:
    """A little-endian uint32 field value, None when it is not 4 bytes long."""
    return int.from_bytes(raw, "little") if len(raw) == 4 else None


def _text(raw: bytes) -> str:
    return raw.decode("utf-8", errors="replace")


def _parse_fields(raw: bytes) -> dict[bytes, bytes] | None:
    """Parse a record header (or connection header); None when it is malformed."""
    fields: dict[bytes, bytes] = {}
    pos, end = 0, len(raw)
    while pos < end:
        if end - pos < 4:
            return None
        flen = int.from_bytes(raw[pos : pos + 4], "little")
        pos += 4
        if flen > end - pos:
            return None
        item = raw[pos : pos + flen]
        pos += flen
        eq = item.find(b"=")
        if eq <= 0:
            return None
        fields[item[:eq]] = item[eq + 1 :]
    return fields


def _op(fields: dict[bytes, bytes]) -> int | None:
    raw = fields.get(b"op", b"")
    return raw[0] if len(raw) == 1 else None


@dataclass
class _Head:
    """A top-level record header read from the file."""

    fields: dict[bytes, bytes] | None  # None: malformed header
    data_pos: int
    data_len: int

    @property
    def end(self) -> int:
        return self.data_pos + self.data_len


class Ros1SalvageReader:
    """Sequential, index-free reader of a ROS 1 bag (format 2.0).

    Opening checks the magic line only. The first use of :attr:`connections`,
    :meth:`counts` or :meth:`messages` makes one sequential pass over the whole file to find
    every connection (those inside chunks and those of the index section, which may be the
    only ones left when a chunk is damaged) and to count messages; :meth:`messages` then
    makes a second pass. Each pass replaces :attr:`report` with its own.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.report = SalvageReport()
        self._conns: dict[int, Ros1Connection] | None = None
        self._counts: dict[int, int] = {}
        with self._open() as f:
            self._check_magic(f)

    # -- public API ---------------------------------------------------------------------

    @property
    def connections(self) -> list[Ros1Connection]:
        """Every connection found, by connection id."""
        conns = self._first_pass()
        return [conns[cid] for cid in sorted(conns)]

    def counts(self) -> dict[int, int]:
        """conn_id -> number of messages found (0 for a connection without messages)."""
        self._first_pass()
        return dict(self._counts)

    def messages(
        self,
        topics: Collection[str] | None = None,
        start: int | None = None,
        stop: int | None = None,
    ) -> Iterator[tuple[Ros1Connection, int, memoryview | bytes]]:
        """Yield ``(connection, time_ns, raw ROS 1 serialized message)`` in file order.

        ``topics`` keeps only those topics (a single string is taken as one topic);
        ``start``/``stop`` keep the half-open time window ``[start, stop)`` in integer ns.
        A yielded memoryview points into the current chunk; copy it to keep it past the
        next message if memory matters.
        """
        conns = dict(self._first_pass())
        wanted: frozenset[str] | None
        if topics is None:
            wanted = None
        elif isinstance(topics, str):
            wanted = frozenset([topics])
        else:
            wanted = frozenset(topics)
        report = SalvageReport()
        self.report = report
        for cid, time_ns, data in self._scan(report, conns):
            conn = conns.get(cid)
            if conn is None:
                report.note(UNKNOWN_CONNECTION)
                continue
            report.messages += 1
            if wanted is not None and conn.topic not in wanted:
                continue
            if (start is not None and time_ns < start) or (stop is not None and time_ns >= stop):
                continue
            yield conn, time_ns, data

    # -- passes -------------------------------------------------------------------------

    def _first_pass(self) -> dict[int, Ros1Connection]:
        if self._conns is not None:
            return self._conns
        report = SalvageReport()
        conns: dict[int, Ros1Connection] = {}
        tally: dict[int, int] = {}
        for cid, _time_ns, _data in self._scan(report, conns):
            tally[cid] = tally.get(cid, 0) + 1
        unknown = sum(n for cid, n in tally.items() if cid not in conns)
        if unknown:
            report.note(UNKNOWN_CONNECTION, unknown)
        report.messages = sum(n for cid, n in tally.items() if cid in conns)
        self._counts = {cid: tally.get(cid, 0) for cid in sorted(conns)}
        self._conns = conns
        self.report = report
        return conns

    def _scan(
        self, report: SalvageReport, conns: dict[int, Ros1Connection]
    ) -> Iterator[tuple[int, int, memoryview | bytes]]:
        """Yield ``(conn_id, time_ns, data)`` of every message record, in file order.

        Connection records met are added to ``conns``; problems are counted in ``report``.
        """
        with self._open() as f:
            try:
                size = os.fstat(f.fileno()).st_size
            except OSError as exc:
                raise self._read_error(exc) from None
            self._check_magic(f)
            pos = len(MAGIC)
            while pos < size:
                head, kind = self._read_head(f, pos, size)
                if head is None:
                    report.note(kind)
                    return
                pos = head.end
                if head.fields is None:
                    report.note(DAMAGED_RECORD)
                    continue
                op = _op(head.fields)
                if op == OP_CHUNK:
                    report.chunks += 1
                    declared = _u32(head.fields.get(b"size", b""))
                    if (declared is not None and declared > MAX_CHUNK_BYTES) or (
                        head.data_len > MAX_CHUNK_BYTES + (1 << 20)
                    ):
                        report.note(OVERSIZED_CHUNK)  # not read: its size is past the limit
                        continue
                    data = self._read(f, head.data_pos, head.data_len)
                    if data is None:
                        report.note(TRUNCATED_RECORD)
                        return
                    yield from self._chunk(head.fields, data, report, conns)
                elif op in (OP_MSGDATA, OP_CONNECTION):
                    # Top-level connections form the index section; top-level messages are
                    # left by an unchunked writer or an interrupted recording.
                    data = self._read(f, head.data_pos, head.data_len)
                    if data is None:
                        report.note(TRUNCATED_RECORD)
                        return
                    msg = self._record(op, head.fields, data, report, conns)
                    if msg is not None:
                        yield msg
                elif op in (OP_IDXDATA, OP_CHUNKINFO):
                    pos = self._index_end(f, head, op, size, report)
                elif op != OP_BAGHEADER:
                    report.note(DAMAGED_RECORD if op is None else UNKNOWN_RECORD)

    def _chunk(
        self,
        fields: dict[bytes, bytes],
        data: bytes,
        report: SalvageReport,
        conns: dict[int, Ros1Connection],
    ) -> Iterator[tuple[int, int, memoryview | bytes]]:
        size = _u32(fields.get(b"size", b""))
        if size is None:
            report.note(DAMAGED_CHUNK)
            return
        compression = _text(fields.get(b"compression", b"none"))
        if compression not in ROS1_COMPRESSIONS:
            report.note(UNKNOWN_COMPRESSION)
            return
        try:
            raw = decompress(compression, data, size)
        except DecompressError:
            report.note(DAMAGED_CHUNK)
            return
        buf = memoryview(raw)
        pos, end = 0, len(buf)
        while pos < end:
            if end - pos < 4:
                report.note(DAMAGED_CHUNK)
                return
            hlen = int(_U32.unpack_from(buf, pos)[0])
            pos += 4
            if hlen > end - pos - 4:
                report.note(DAMAGED_CHUNK)
                return
            header = bytes(buf[pos : pos + hlen])
            pos += hlen
            dlen = int(_U32.unpack_from(buf, pos)[0])
            pos += 4
            if dlen > end - pos:
                report.note(DAMAGED_CHUNK)
                return
            rec_data = buf[pos : pos + dlen]
            pos += dlen
            rec_fields = _parse_fields(header)
            if rec_fields is None:
                report.note(DAMAGED_RECORD)
                continue
            op = _op(rec_fields)
            if op in (OP_MSGDATA, OP_CONNECTION):
                msg = self._record(op, rec_fields, rec_data, report, conns)
                if msg is not None:
                    yield msg
            else:
                report.note(DAMAGED_RECORD if op is None else UNKNOWN_RECORD)

    @staticmethod
    def _record(
        op: int,
        fields: dict[bytes, bytes],
        data: memoryview | bytes,
        report: SalvageReport,
        conns: dict[int, Ros1Connection],
    ) -> tuple[int, int, memoryview | bytes] | None:
        """Handle a message or connection record; the message, if it is one."""
        cid = _u32(fields.get(b"conn", b""))
        if cid is None:
            report.note(DAMAGED_RECORD)
            return None
        if op == OP_MSGDATA:
            raw_time = fields.get(b"time", b"")
            if len(raw_time) != 8:
                report.note(DAMAGED_RECORD)
                return None
            secs, nsecs = _TIME.unpack(raw_time)
            return cid, int(secs) * 1_000_000_000 + int(nsecs), data
        conn_fields = _parse_fields(bytes(data))
        if conn_fields is None:
            report.note(DAMAGED_RECORD)
            return None
        topic = fields.get(b"topic", conn_fields.get(b"topic"))
        msgtype = conn_fields.get(b"type")
        if not topic or not msgtype:
            report.note(DAMAGED_RECORD)
            return None
        conn = Ros1Connection(
            conn_id=cid,
            topic=_text(topic),
            msgtype=_text(msgtype),
            md5sum=_text(conn_fields.get(b"md5sum", b"")),
            msgdef=_text(conn_fields.get(b"message_definition", b"")),
        )
        known = conns.setdefault(cid, conn)
        if known != conn:
            report.note(CONFLICTING_CONNECTION)
        return None

    def _index_end(self, f: BinaryIO, head: _Head, op: int, size: int, report: SalvageReport) -> int:
        """Where the record after an index-data or chunk-info record starts.

        Some writers declare a ``data_len`` that disagrees with the ``count`` entries they
        wrote. When the declared length does not lead to a record (or the end of the file)
        but the written one does, step over what was written.
        """
        assert head.fields is not None
        ver = _u32(head.fields.get(b"ver", b""))
        count = _u32(head.fields.get(b"count", b""))
        if ver != 1 or count is None:
            return head.end
        written = count * (12 if op == OP_IDXDATA else 8)
        if written == head.data_len:
            return head.end
        report.note(DAMAGED_INDEX)
        if self._plausible(f, head.end, size) or not self._plausible(f, head.data_pos + written, size):
            return head.end
        return head.data_pos + written

    # -- low-level file access ----------------------------------------------------------

    def _plausible(self, f: BinaryIO, pos: int, size: int) -> bool:
        """Whether a well-formed record (or the end of the file) starts at ``pos``."""
        if pos == size:
            return True
        head, _kind = self._read_head(f, pos, size)
        return head is not None and head.fields is not None and _op(head.fields) in _KNOWN_OPS

    def _read_head(self, f: BinaryIO, pos: int, size: int) -> tuple[_Head | None, str]:
        """The record header at ``pos``; None and the damage kind when reading must stop."""
        raw = self._read(f, pos, 4) if size - pos >= 4 else None
        if raw is None:
            return None, TRUNCATED_RECORD
        hlen = int.from_bytes(raw, "little")
        if hlen > size - pos - 8:
            return None, TRUNCATED_RECORD
        if hlen > MAX_HEADER_LEN:
            return None, DAMAGED_RECORD
        raw = self._read(f, pos + 4, hlen + 4)
        if raw is None:
            return None, TRUNCATED_RECORD
        data_pos = pos + 8 + hlen
        dlen = int.from_bytes(raw[hlen:], "little")
        if dlen > size - data_pos:
            return None, TRUNCATED_RECORD
        return _Head(_parse_fields(raw[:hlen]), data_pos, dlen), ""

    def _read(self, f: BinaryIO, pos: int, n: int) -> bytes | None:
        """``n`` bytes at ``pos``; None when the file ends before."""
        try:
            f.seek(pos)
            raw = f.read(n)
        except OSError as exc:
            raise self._read_error(exc) from None
        return raw if len(raw) == n else None

    def _open(self) -> BinaryIO:
        try:
            return self.path.open("rb")
        except OSError as exc:
            reason = exc.strerror or str(exc)
            raise LogError(f"Cannot open {self.path}: {reason}.") from None

    def _read_error(self, exc: OSError) -> LogError:
        reason = exc.strerror or str(exc)
        return LogError(f"Cannot read {self.path}: {reason}.")

    def _check_magic(self, f: BinaryIO) -> None:
        head = self._read(f, 0, len(MAGIC))
        if head == MAGIC:
            return
        try:
            f.seek(0)
            start = f.read(64)
        except OSError as exc:
            raise self._read_error(exc) from None
        if not start:
            msg = f"{self.path} is empty, not a ROS 1 bag."
        elif match := _OTHER_MAGIC.match(start):
            line = _text(match.group(0))
            msg = (
                f"{self.path} is a ROS 1 bag of format version {_text(match.group(1))} "
                f"(magic '{line}'); only format 2.0 ('#ROSBAG V2.0') can be read."
            )
        elif start.startswith(b"\x89MCAP"):
            msg = f"{self.path} is an MCAP file, not a ROS 1 bag."
        elif start.startswith(b"SQLite format 3\x00"):
            msg = f"{self.path} is an SQLite database (a ROS 2 bag?), not a ROS 1 bag."
        else:
            msg = f"{self.path} is not a ROS 1 bag: it does not start with '#ROSBAG V2.0'."
        raise LogError(msg)
