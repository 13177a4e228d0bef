"""Read the message records of ROS 1 bag chunks in bulk (for healthy, indexed bags).

rosbags yields one message at a time from its index, which costs microseconds a message. For
replay, pcavoid reads each chunk once (at the positions of the bag's chunk-info records, as
rosbags read them) and, when the chunk's messages of a connection are records of one layout
one after another (what a recorder writes for one sensor), turns them into one 2D numpy view.
Anything else is walked record by record. Format: http://wiki.ros.org/Bags/Format/2.0
"""

from __future__ import annotations

import struct
from collections.abc import Collection, Iterator, Sequence
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from pcavoid.errors import LogError
from pcavoid.io.decompress import decompress, too_large
from pcavoid.io.limits import MAX_CHUNK_BYTES
from pcavoid.io.mcap_chunks import Block, Single, in_time_order, uniform_blocks

_U32 = struct.Struct("<I")
OP_MSG_DATA = 2
OP_CHUNK = 5


def _fields(header: bytes | memoryview) -> dict[bytes, tuple[int, int]]:
    """Field name -> (offset, length) of its value, within ``header``."""
    out: dict[bytes, tuple[int, int]] = {}
    pos = 0
    n = len(header)
    while pos + 4 <= n:
        (flen,) = _U32.unpack_from(header, pos)
        start = pos + 4
        end = start + flen
        if end > n:
            raise LogError("a record header field runs past the header")
        field = bytes(header[start:end])
        eq = field.find(b"=")
        if eq < 0:
            raise LogError("a record header field has no '='")
        out[field[:eq]] = (start + eq + 1, flen - eq - 1)
        pos = end
    return out


def chunks_in_order(chunk_infos: Sequence[Any]) -> list[Any] | None:
    """ROS 1 chunk infos in time order (see :func:`pcavoid.io.mcap_chunks.in_time_order`)."""
    return in_time_order(chunk_infos, lambda c: c.start_time, lambda c: c.end_time, lambda c: c.pos)


def read_chunk(f: IO[bytes], pos: int, file_size: int) -> bytes | memoryview:
    """The decompressed records of the chunk record at ``pos``.

    Raises :class:`ValueError` with the reason when the chunk is damaged.
    """
    f.seek(pos)
    head = f.read(4)
    if len(head) < 4:
        raise ValueError("it lies past the end of the file (truncated)")
    (hlen,) = _U32.unpack(head)
    if pos + 8 + hlen > file_size:
        raise ValueError("its header runs past the end of the file")
    header = f.read(hlen)
    try:
        fields = _fields(header)
    except LogError as err:
        raise ValueError(str(err)) from None
    op = fields.get(b"op")
    if op is None or header[op[0]] != OP_CHUNK:
        raise ValueError("the index points at no chunk (stale index)")
    comp_at = fields.get(b"compression")
    size_at = fields.get(b"size")
    if comp_at is None or size_at is None or size_at[1] < 4:
        raise ValueError("its header has no compression or size field")
    compression = bytes(header[comp_at[0] : comp_at[0] + comp_at[1]]).decode("ascii", "replace")
    (size,) = _U32.unpack_from(header, size_at[0])
    if size > MAX_CHUNK_BYTES:
        raise ValueError(too_large(size))
    tail = f.read(4)
    if len(tail) < 4:
        raise ValueError("it is cut off (truncated)")
    (dlen,) = _U32.unpack(tail)
    if pos + 8 + hlen + dlen > file_size:
        raise ValueError("it runs past the end of the file (truncated)")
    if dlen > MAX_CHUNK_BYTES + (1 << 20):
        raise ValueError(f"it is {dlen} bytes long (more than the {MAX_CHUNK_BYTES >> 20} MiB limit)")
    data = f.read(dlen)
    return decompress(compression, data, size)


def _record(data: bytes | memoryview, pos: int) -> tuple[int, int, int, dict[bytes, tuple[int, int]]]:
    """(header start, data start, record end, header fields) of the record at ``pos``."""
    n = len(data)
    if pos + 4 > n:
        raise LogError("a record inside a chunk is cut off")
    (hlen,) = _U32.unpack_from(data, pos)
    hstart = pos + 4
    if hstart + hlen + 4 > n:
        raise LogError("a record header inside a chunk runs past the chunk's end")
    fields = _fields(memoryview(data)[hstart : hstart + hlen])
    (dlen,) = _U32.unpack_from(data, hstart + hlen)
    dstart = hstart + hlen + 4
    if dstart + dlen > n:
        raise LogError("a record inside a chunk runs past the chunk's end")
    return hstart, dstart, dstart + dlen, fields


def chunk_messages(
    data: bytes | memoryview, connections: Collection[int], start: int | None, stop: int | None
) -> Iterator[Block | Single]:
    """Messages of ``connections`` in one chunk's records, time-ordered per connection."""
    view = memoryview(data)
    n = len(view)
    pos = 0
    # skip the connection records that open the chunk
    while pos < n:
        hstart, dstart, end, fields = _record(view, pos)
        op = fields.get(b"op")
        if op is not None and view[hstart + op[0]] == OP_MSG_DATA:
            break
        pos = end
    if pos >= n:
        return
    stride = end - pos
    rest = n - pos
    conn_at, time_at = fields.get(b"conn"), fields.get(b"time")
    op_at = fields.get(b"op")
    if conn_at is not None and time_at is not None and op_at is not None and rest % stride == 0:
        rows = np.frombuffer(view[pos:], dtype=np.uint8).reshape(rest // stride, stride)
        hoff = hstart - pos
        hlen_ok = (rows[:, 0:4] == rows[0, 0:4]).all()
        # every record must have the first one's header but for the conn and time values
        same = np.ones(dstart - pos, dtype=bool)
        same[hoff + conn_at[0] : hoff + conn_at[0] + 4] = False
        same[hoff + time_at[0] : hoff + time_at[0] + 8] = False
        cols = np.flatnonzero(same)
        if (
            hlen_ok
            and (rows[:, hoff + op_at[0]] == OP_MSG_DATA).all()
            and (rows[:, cols] == rows[0, cols]).all()
        ):
            yield from _uniform(rows, hoff, conn_at[0], time_at[0], dstart - pos, connections, start, stop)
            return
    yield from _walk(view, pos, connections, start, stop)


def _uniform(
    rows: NDArray[np.uint8],
    hoff: int,
    conn_off: int,
    time_off: int,
    data_off: int,
    connections: Collection[int],
    start: int | None,
    stop: int | None,
) -> Iterator[Block]:
    cids = rows[:, hoff + conn_off : hoff + conn_off + 4].view("<u4")[:, 0]
    secs = rows[:, hoff + time_off : hoff + time_off + 4].view("<u4")[:, 0].astype(np.uint64)
    nsecs = rows[:, hoff + time_off + 4 : hoff + time_off + 8].view("<u4")[:, 0].astype(np.uint64)
    times = secs * np.uint64(1_000_000_000) + nsecs
    yield from uniform_blocks(rows, cids, times, data_off, connections, start, stop)


def _walk(
    view: memoryview, pos: int, connections: Collection[int], start: int | None, stop: int | None
) -> Iterator[Single]:
    n = len(view)
    found: list[Single] = []
    damaged: LogError | None = None
    while pos < n:
        try:
            hstart, dstart, end, fields = _record(view, pos)
        except LogError as err:
            damaged = err  # keep what came before it
            break
        op = fields.get(b"op")
        if op is not None and view[hstart + op[0]] == OP_MSG_DATA:
            conn_at, time_at = fields.get(b"conn"), fields.get(b"time")
            if conn_at is None or time_at is None:
                raise LogError("a message record has no conn or time field")
            (cid,) = _U32.unpack_from(view, hstart + conn_at[0])
            secs, nsecs = struct.unpack_from("<II", view, hstart + time_at[0])
            t = secs * 1_000_000_000 + nsecs
            if cid in connections and (start is None or t >= start) and (stop is None or t < stop):
                found.append(Single(cid, t, view[dstart:end]))
        pos = end
    found.sort(key=lambda m: m.time_ns)
    yield from found
    if damaged is not None:
        raise damaged
