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
from collections.abc import Collection, Iterator
from pathlib import Path
from typing import BinaryIO

from pcavoid.errors import LogError
from pcavoid.io.limits import MAX_CHUNK_BYTES
from pcavoid.io.magic import MCAP_ANY_VERSION, ROS1_ANY_VERSION, ROS1_MAGIC, SQLITE_MAGIC
from pcavoid.io.ros1_records import (
    DAMAGED_INDEX,
    DAMAGED_RECORD,
    KNOWN_OPS,
    MAX_HEADER_LEN,
    OP_BAGHEADER,
    OP_CHUNK,
    OP_CHUNKINFO,
    OP_CONNECTION,
    OP_IDXDATA,
    OP_MSGDATA,
    OVERSIZED_CHUNK,
    TRUNCATED_RECORD,
    UNKNOWN_CONNECTION,
    UNKNOWN_RECORD,
    RecordHead,
    Ros1Connection,
    SalvageReport,
    as_text,
    chunk_messages,
    op_of,
    parse_fields,
    record_message,
    u32_field,
)

__all__ = ["MAX_HEADER_LEN", "Ros1Connection", "Ros1SalvageReader", "SalvageReport"]

#: The magic line of another version of the format, and its version.
_OTHER_MAGIC = re.compile(b"(?:%s)" % b"|".join(map(re.escape, ROS1_ANY_VERSION)) + rb"(\d+\.\d+)")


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
            pos = len(ROS1_MAGIC)
            while pos < size:
                head, kind = self._read_head(f, pos, size)
                if head is None:
                    report.note(kind)
                    return
                pos = head.end
                if head.fields is None:
                    report.note(DAMAGED_RECORD)
                    continue
                op = op_of(head.fields)
                if op == OP_CHUNK:
                    report.chunks += 1
                    declared = u32_field(head.fields.get(b"size", b""))
                    if (declared is not None and declared > MAX_CHUNK_BYTES) or (
                        head.data_len > MAX_CHUNK_BYTES + (1 << 20)
                    ):
                        report.note(OVERSIZED_CHUNK)  # not read: its size is past the limit
                        continue
                    data = self._read(f, head.data_pos, head.data_len)
                    if data is None:
                        report.note(TRUNCATED_RECORD)
                        return
                    yield from chunk_messages(head.fields, data, report, conns)
                elif op in (OP_MSGDATA, OP_CONNECTION):
                    # Top-level connections form the index section; top-level messages are
                    # left by an unchunked writer or an interrupted recording.
                    data = self._read(f, head.data_pos, head.data_len)
                    if data is None:
                        report.note(TRUNCATED_RECORD)
                        return
                    msg = record_message(op, head.fields, data, report, conns)
                    if msg is not None:
                        yield msg
                elif op in (OP_IDXDATA, OP_CHUNKINFO):
                    pos = self._index_end(f, head, op, size, report)
                elif op != OP_BAGHEADER:
                    report.note(DAMAGED_RECORD if op is None else UNKNOWN_RECORD)

    def _index_end(self, f: BinaryIO, head: RecordHead, op: int, size: int, report: SalvageReport) -> int:
        """Where the record after an index-data or chunk-info record starts.

        Some writers declare a ``data_len`` that disagrees with the ``count`` entries they
        wrote. When the declared length does not lead to a record (or the end of the file)
        but the written one does, step over what was written.
        """
        assert head.fields is not None
        ver = u32_field(head.fields.get(b"ver", b""))
        count = u32_field(head.fields.get(b"count", b""))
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
        return head is not None and head.fields is not None and op_of(head.fields) in KNOWN_OPS

    def _read_head(self, f: BinaryIO, pos: int, size: int) -> tuple[RecordHead | None, str]:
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
        return RecordHead(parse_fields(raw[:hlen]), data_pos, dlen), ""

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
        head = self._read(f, 0, len(ROS1_MAGIC))
        if head == ROS1_MAGIC:
            return
        try:
            f.seek(0)
            start = f.read(64)
        except OSError as exc:
            raise self._read_error(exc) from None
        if not start:
            msg = f"{self.path} is empty, not a ROS 1 bag."
        elif match := _OTHER_MAGIC.match(start):
            line = as_text(match.group(0))
            msg = (
                f"{self.path} is a ROS 1 bag of format version {as_text(match.group(1))} "
                f"(magic '{line}'); only format 2.0 ('#ROSBAG V2.0') can be read."
            )
        elif start.startswith(MCAP_ANY_VERSION):
            msg = f"{self.path} is an MCAP file, not a ROS 1 bag."
        elif start.startswith(SQLITE_MAGIC):
            msg = f"{self.path} is an SQLite database (a ROS 2 bag?), not a ROS 1 bag."
        else:
            msg = f"{self.path} is not a ROS 1 bag: it does not start with '#ROSBAG V2.0'."
        raise LogError(msg)
