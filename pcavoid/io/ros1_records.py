"""The records of a ROS 1 bag (format 2.0) as the salvage reader (:mod:`pcavoid.io.ros1_salvage`)
meets them: ops, the kinds of damage it counts, record headers, connections, and the message
and connection records of a chunk. Nothing here touches the file.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass, field

from pcavoid.io.decompress import DecompressError, decompress

OP_MSGDATA = 0x02
OP_BAGHEADER = 0x03
OP_IDXDATA = 0x04
OP_CHUNK = 0x05
OP_CHUNKINFO = 0x06
OP_CONNECTION = 0x07
KNOWN_OPS = frozenset({OP_MSGDATA, OP_BAGHEADER, OP_IDXDATA, OP_CHUNK, OP_CHUNKINFO, OP_CONNECTION})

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
    (intact or not), ``damaged`` the problems met, by kind (see :mod:`pcavoid.io.ros1_salvage`).
    """

    messages: int = 0
    chunks: int = 0
    damaged: dict[str, int] = field(default_factory=dict)

    def note(self, kind: str, count: int = 1) -> None:
        """Count ``count`` problems of ``kind``."""
        self.damaged[kind] = self.damaged.get(kind, 0) + count


def u32_field(raw: bytes) -> int | None:
    """A little-endian uint32 field value, None when it is not 4 bytes long."""
    return int.from_bytes(raw, "little") if len(raw) == 4 else None


def as_text(raw: bytes) -> str:
    return raw.decode("utf-8", errors="replace")


def parse_fields(raw: bytes) -> dict[bytes, bytes] | None:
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


def op_of(fields: dict[bytes, bytes]) -> int | None:
    raw = fields.get(b"op", b"")
    return raw[0] if len(raw) == 1 else None


@dataclass
class RecordHead:
    """A top-level record header read from the file."""

    fields: dict[bytes, bytes] | None  # None: malformed header
    data_pos: int
    data_len: int

    @property
    def end(self) -> int:
        return self.data_pos + self.data_len


def chunk_messages(
    fields: dict[bytes, bytes],
    data: bytes,
    report: SalvageReport,
    conns: dict[int, Ros1Connection],
) -> Iterator[tuple[int, int, memoryview | bytes]]:
    """Yield ``(conn_id, time_ns, data)`` of the message records of a chunk, in order; the
    connection records met are added to ``conns``, problems counted in ``report``."""
    size = u32_field(fields.get(b"size", b""))
    if size is None:
        report.note(DAMAGED_CHUNK)
        return
    compression = as_text(fields.get(b"compression", b"none"))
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
        rec_fields = parse_fields(header)
        if rec_fields is None:
            report.note(DAMAGED_RECORD)
            continue
        op = op_of(rec_fields)
        if op in (OP_MSGDATA, OP_CONNECTION):
            msg = record_message(op, rec_fields, rec_data, report, conns)
            if msg is not None:
                yield msg
        else:
            report.note(DAMAGED_RECORD if op is None else UNKNOWN_RECORD)


def record_message(
    op: int,
    fields: dict[bytes, bytes],
    data: memoryview | bytes,
    report: SalvageReport,
    conns: dict[int, Ros1Connection],
) -> tuple[int, int, memoryview | bytes] | None:
    """Handle a message or connection record; the message, if it is one."""
    cid = u32_field(fields.get(b"conn", b""))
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
    conn_fields = parse_fields(bytes(data))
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
        topic=as_text(topic),
        msgtype=as_text(msgtype),
        md5sum=as_text(conn_fields.get(b"md5sum", b"")),
        msgdef=as_text(conn_fields.get(b"message_definition", b"")),
    )
    known = conns.setdefault(cid, conn)
    if known != conn:
        report.note(CONFLICTING_CONNECTION)
    return None
