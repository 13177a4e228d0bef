"""Read the message records of indexed MCAP chunks in bulk.

The ``mcap`` library yields one record object per message through a heap merge, which costs
several microseconds a message. For replay, pcavoid reads chunks itself, with the offsets from
the file's chunk index (read by ``mcap``): one decompression per chunk, and when every record of
a chunk is a message of the same length (a chunk of one sensor's scans), the whole chunk is one
2D numpy view, one row per message. Mixed chunks are walked record by record.

Chunk record layout (MCAP spec): opcode 0x06, u64 length, u64 message_start_time,
u64 message_end_time, u64 uncompressed_size, u32 uncompressed_crc, string compression
(u32 length + bytes), u64 records length, records. Message record: opcode 0x05, u64 length,
u16 channel_id, u32 sequence, u64 log_time, u64 publish_time, data.
"""

from __future__ import annotations

import heapq
import itertools
import struct
import zlib
from collections import Counter
from collections.abc import Callable, Collection, Iterable, Iterator, Sequence
from typing import IO, Any, Final, NamedTuple, TypeVar

import numpy as np
from numpy.typing import NDArray

from pcavoid.errors import LogError
from pcavoid.io.decompress import decompress, too_large
from pcavoid.io.limits import MAX_CHUNK_BYTES

CHUNK = 0x06
MESSAGE = 0x05
_CHUNK_HEAD = struct.Struct("<BQQQQIL")
_REC_HEAD = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<HIQQ")
MSG_PREFIX = 9 + 22  # record opcode + length, then channel_id, sequence, log_time, publish_time


class Block(NamedTuple):
    """Consecutive messages of one channel with payloads of one length: ``rows`` (N, L) bytes."""

    channel_id: int
    time_ns: NDArray[np.int64]
    rows: NDArray[np.uint8]


class Single(NamedTuple):
    channel_id: int
    time_ns: int
    data: memoryview


T = TypeVar("T")


def in_time_order(
    items: Sequence[T], start: Callable[[T], int], end: Callable[[T], int], offset: Callable[[T], int]
) -> list[T] | None:
    """Chunks sorted by their first message time, or ``None`` when any two overlap in time.

    Reading non-overlapping chunks in this order gives messages in log-time order; overlapping
    ones need a merge (the libraries' own iterators do that).
    """
    chunks = sorted(items, key=lambda c: (start(c), offset(c)))
    for a, b in itertools.pairwise(chunks):
        if start(b) < end(a):
            return None
    return chunks


def merge_chunks(
    chunks: Sequence[T], start: Callable[[T], int], load: Callable[[T], Iterable[tuple[int, int, bytes]]]
) -> Iterator[tuple[int, int, bytes]]:
    """``(log_time, channel, payload)`` of every chunk's messages, merged in log-time order.

    ``load`` reads one chunk (its messages in any order; copies, so that the chunk's buffer can
    go). A chunk is read only when it may hold the earliest message not yet given: when it
    starts no later than the earliest waiting one. Memory holds the messages of the chunks that
    overlap in time, not the log; non-overlapping chunks are held one at a time.
    """
    ordered = sorted(chunks, key=start)  # stable: file order among equal start times
    heap: list[tuple[int, int, int, bytes]] = []
    seq = i = 0
    while i < len(ordered) or heap:
        while i < len(ordered) and (not heap or start(ordered[i]) <= heap[0][0]):
            for t, cid, data in load(ordered[i]):
                heapq.heappush(heap, (t, seq, cid, data))
                seq += 1
            i += 1
        if heap:
            t, _seq, cid, data = heapq.heappop(heap)
            yield t, cid, data


def copied(items: Iterable[Block | Single]) -> tuple[list[tuple[int, int, bytes]], bool]:
    """The messages of a chunk (from :func:`chunk_messages`) as ``(log_time, channel, payload)``
    copies, and whether a damaged record cut the chunk short (what came before it is kept)."""
    out: list[tuple[int, int, bytes]] = []
    try:
        for item in items:
            if isinstance(item, Block):
                rows = zip(item.time_ns.tolist(), item.rows, strict=True)
                out.extend((t, item.channel_id, row.tobytes()) for t, row in rows)
            else:
                out.append((item.time_ns, item.channel_id, bytes(item.data)))
    except LogError:
        return out, True
    return out, False


def message_records(
    data: bytes | memoryview, channels: Collection[int], problems: Counter[str] | None = None
) -> tuple[list[tuple[int, int, bytes]], bool]:
    """The message records of ``channels`` in one chunk's records, in record order, as
    ``(log_time, channel, body)`` copies: ``body`` is the record after its opcode and length
    (channel, sequence, log and publish time, then the payload: :data:`MSG_PREFIX` - 9 bytes,
    then data), for a copy that keeps every field. Also whether a damaged record cut the chunk
    short (what came before it is kept)."""
    view = memoryview(data)
    n_bytes = len(view)
    out: list[tuple[int, int, bytes]] = []
    pos = 0
    while pos + 9 <= n_bytes:
        opcode, length = _REC_HEAD.unpack_from(view, pos)
        body, end = pos + 9, pos + 9 + length
        if end > n_bytes:
            return out, True
        if opcode == MESSAGE and length >= 22:
            cid, _seq, log_time, _pub = _MSG_HEAD.unpack_from(view, body)
            if log_time > MAX_TIME_NS:
                if problems is not None:
                    problems[BAD_TIME] += 1
            elif cid in channels:
                out.append((log_time, cid, bytes(view[body:end])))
        pos = end
    return out, False


def chunks_in_order(chunk_indexes: Sequence[Any]) -> list[Any] | None:
    """MCAP chunk indexes in time order (see :func:`in_time_order`)."""
    return in_time_order(
        chunk_indexes,
        lambda c: c.message_start_time,
        lambda c: c.message_end_time,
        lambda c: c.chunk_start_offset,
    )


def read_chunk(f: IO[bytes], index: Any, file_size: int, check_crc: bool = True) -> bytes | memoryview:
    """The decompressed records of the chunk at ``index`` (an mcap ``ChunkIndex``).

    Raises :class:`ValueError` with the reason when the chunk is damaged (past the end of the
    file, stale index, bad sizes, decompression or CRC failure).
    """
    if index.chunk_start_offset + index.chunk_length > file_size or index.chunk_length < _CHUNK_HEAD.size:
        raise ValueError("it lies past the end of the file (truncated)")
    if index.uncompressed_size > MAX_CHUNK_BYTES:  # the index says so: do not even read it
        raise ValueError(too_large(index.uncompressed_size))
    if index.chunk_length > MAX_CHUNK_BYTES + (1 << 20):
        limit = MAX_CHUNK_BYTES >> 20
        raise ValueError(f"it is {index.chunk_length} bytes long (more than the {limit} MiB limit)")
    f.seek(index.chunk_start_offset)
    raw = memoryview(f.read(index.chunk_length))
    opcode, _length, _t0, _t1, size, crc, clen = _CHUNK_HEAD.unpack_from(raw, 0)
    if opcode != CHUNK:
        raise ValueError("the index points at no chunk (stale index)")
    pos = _CHUNK_HEAD.size
    if pos + clen + 8 > len(raw):
        raise ValueError("its header is damaged")
    compression = bytes(raw[pos : pos + clen]).decode("ascii", "replace")
    pos += clen
    (rec_len,) = struct.unpack_from("<Q", raw, pos)
    pos += 8
    if pos + rec_len > len(raw):
        raise ValueError("it declares more record bytes than it holds")
    data = decompress(compression, raw[pos : pos + rec_len], size)
    if check_crc and crc != 0 and zlib.crc32(data) != crc:
        raise ValueError("it fails its CRC check")
    return data


#: Log times at or past this (int64's limit, the year 2262) can only come from damage.
MAX_TIME_NS: Final = 2**63 - 1
BAD_TIME = "messages with an impossible log time (past the year 2262: damaged) skipped"


def chunk_messages(
    data: bytes | memoryview,
    channels: Collection[int],
    start: int | None,
    stop: int | None,
    problems: Counter[str] | None = None,
) -> Iterator[Block | Single]:
    """The messages of ``channels`` in one chunk's records, in log-time order.

    Records with log time outside ``[start, stop)`` are left out. Raises :class:`LogError`
    when a record runs past the chunk's end (what came before it has been yielded).
    """
    n_bytes = len(data)
    if n_bytes < 9:
        return
    opcode, length = _REC_HEAD.unpack_from(data, 0)
    stride = 9 + length
    if opcode == MESSAGE and length >= 22 and n_bytes % stride == 0:
        rows = np.frombuffer(data, dtype=np.uint8).reshape(n_bytes // stride, stride)
        lengths = rows[:, 1:9].view("<u8")[:, 0]
        if (rows[:, 0] == MESSAGE).all() and (lengths == length).all():
            cids = rows[:, 9:11].view("<u2")[:, 0]
            times = rows[:, 15:23].view("<u8")[:, 0]
            yield from uniform_blocks(rows, cids, times, MSG_PREFIX, channels, start, stop, problems)
            return
    yield from _walk(data, channels, start, stop, problems)


def uniform_blocks(
    rows: NDArray[np.uint8],
    cids: NDArray[np.integer],
    times_u64: NDArray[np.unsignedinteger],
    data_offset: int,
    channels: Collection[int],
    start: int | None,
    stop: int | None,
    problems: Counter[str] | None = None,
) -> Iterator[Block]:
    """Rows of one record layout as blocks: the wanted channels' messages in log-time order.

    Consecutive messages of one channel make one block, so messages of several channels of one
    topic interleave in time as they should (a chunk of one channel is one block, a view).
    """
    bad = times_u64 > np.uint64(MAX_TIME_NS)
    if problems is not None and bad.any():
        problems[BAD_TIME] += int(np.count_nonzero(bad))
    times = np.where(bad, 0, times_u64).astype(np.int64)
    keep = ~bad & np.isin(cids, np.fromiter(channels, dtype=np.int64, count=len(channels)))
    if start is not None:
        keep &= times >= start
    if stop is not None:
        keep &= times < stop
    sel = np.flatnonzero(keep)
    if sel.size == 0:
        return
    t = times[sel]
    if (np.diff(t) < 0).any():
        order = np.argsort(t, kind="stable")
        sel, t = sel[order], t[order]
    c = cids[sel]
    cuts = np.flatnonzero(c[1:] != c[:-1]) + 1
    bounds = [0, *cuts.tolist(), sel.size]
    whole = sel.size == rows.shape[0] and len(bounds) == 2 and bool((np.diff(sel) == 1).all())
    for lo, hi in itertools.pairwise(bounds):
        cid = int(c[lo])
        if whole:
            yield Block(cid, t, rows[:, data_offset:])  # the whole chunk, in order: a view
        else:
            yield Block(cid, t[lo:hi], rows[sel[lo:hi], data_offset:])


def _walk(
    data: bytes | memoryview,
    channels: Collection[int],
    start: int | None,
    stop: int | None,
    problems: Counter[str] | None = None,
) -> Iterator[Single]:
    view = memoryview(data)
    n_bytes = len(view)
    pos = 0
    found: list[Single] = []
    damaged: LogError | None = None
    try:
        while pos + 9 <= n_bytes:
            opcode, length = _REC_HEAD.unpack_from(view, pos)
            body = pos + 9
            end = body + length
            if end > n_bytes:
                raise LogError(f"a record inside a chunk runs past the chunk's end ({end} > {n_bytes} bytes)")
            if opcode == MESSAGE and length >= 22:
                cid, _seq, log_time, _pub = _MSG_HEAD.unpack_from(view, body)
                if log_time > MAX_TIME_NS:
                    if problems is not None:
                        problems[BAD_TIME] += 1
                elif (
                    cid in channels
                    and (start is None or log_time >= start)
                    and (stop is None or log_time < stop)
                ):
                    found.append(Single(cid, log_time, view[body + 22 : end]))
            pos = end
    except LogError as err:
        damaged = err  # keep what came before it
    found.sort(key=lambda m: m.time_ns)  # stable: equal times keep record order
    yield from found
    if damaged is not None:
        raise damaged
