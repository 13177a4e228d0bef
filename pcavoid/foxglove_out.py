"""A replay's decisions as an MCAP that Foxglove and Lichtblick open as it is (``-o decisions.mcap``).

What the file holds, every message at the log time of the frame it comes from (the replayed
log's own ``time_ns``):

- the replayed scan, re-logged on its own topic as ``foxglove.LaserScan`` in its own frame
  (laser scans only: a sonar ring or a fused frame has no scan to re-log);
- ``/tf_static``: ``foxglove.FrameTransforms``, ``base_link`` -> each scan's frame, turned by the
  scan's mounting yaw (the only part of the mount a replay knows; fused frames are in
  ``base_link`` already);
- per configuration ``c``: ``/pcavoid/c<c>/scene``, a ``foxglove.SceneUpdate`` with an arrow
  along the chosen heading in ``base_link`` (coloured per configuration, as long as the chosen
  sector's range R, at most :data:`MAX_ARROW_M`) and a red sphere when the frame is blocked;
  and ``/pcavoid/c<c>/decision``, a JSON record (JSON schema ``pcavoid.Decision``) with the
  sector, ``heading_deg``, ``q_max``, ``margin``, ``status``, ``r_m``, ``label``, and the arrays
  per sector ``r`` (the range R), ``p`` (P) and ``q`` (Q, normalised), so that Foxglove's Plot
  panel plots e.g. ``/pcavoid/c0/decision.q[17]``. P and Q are the evaluator's own arrays, handed
  over by the replay (:meth:`FoxgloveWriter.observe_group`); a writer fed results without them
  writes ``null`` there. A number that JSON cannot hold (NaN, an infinite range) is ``null``.

Protobuf with the precompiled Foxglove schemas (each schema's data a serialized
``FileDescriptorSet`` with its dependencies, as Foxglove decodes it), JSON with its JSON schema.
Speed: the file is written here, not message by message through the ``mcap`` writer. Each batch
becomes one zstd chunk: its messages are serialized from precomputed protobuf pieces (protobuf
fields concatenate) and numbers are formatted a whole batch at a time (:func:`_number_fields`,
17 significant digits, so every number decodes to the double it was); the chunk is compressed
and written by a worker thread while the next batch is evaluated. Each chunk is followed by its
message indexes; the summary repeats the schemas and channels and holds the statistics and the
chunk indexes, as the ``mcap`` writer's do. One batch is held at a time (at most two more
waiting to be compressed: memory stays flat), in a hidden temporary file beside the target
that is renamed over it only when the replay succeeds.
"""

from __future__ import annotations

import contextlib
import json
import math
import struct
import zlib
from collections import deque
from collections.abc import Callable, Collection, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import IO, Any, Final

import numpy as np
import zstandard
from foxglove_schemas_protobuf.ArrowPrimitive_pb2 import ArrowPrimitive
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LaserScan_pb2 import LaserScan
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive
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
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap_protobuf.schema import build_file_descriptor_set
from numpy.typing import NDArray

from pcavoid.core.engine import BatchResult, Config, GroupWork
from pcavoid.core.records import ScanBatch
from pcavoid.output import atomic_binary
from pcavoid.sinks import SinkContext

BASE_FRAME: Final = "base_link"
TF_TOPIC: Final = "/tf_static"
MAX_ARROW_M: Final = 5.0  # an arrow as long as the chosen range, at most this (metres)
#: RGBA per configuration, in turn (a colour-blind-safe palette: Okabe and Ito).
PALETTE: Final = (
    (0.0, 0.447, 0.698),
    (0.902, 0.624, 0.0),
    (0.0, 0.620, 0.451),
    (0.800, 0.475, 0.655),
    (0.337, 0.706, 0.914),
    (0.835, 0.369, 0.0),
    (0.941, 0.894, 0.259),
    (0.6, 0.6, 0.6),
)
BLOCKED_RGBA: Final = (0.9, 0.1, 0.1, 0.9)
DECISION_SCHEMA_NAME: Final = "pcavoid.Decision"
ZSTD_LEVEL: Final = 1  # the chunks' zstd level (the mcap writer's default is 3: about 2.5x slower)
_NUMBER_OR_NULL: Final = {"type": ["number", "null"]}
_SECTOR_ARRAY: Final = {"type": ["array", "null"], "items": _NUMBER_OR_NULL}
#: The JSON schema of ``/pcavoid/c<c>/decision`` (every record has every property).
DECISION_SCHEMA: Final[dict[str, Any]] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": DECISION_SCHEMA_NAME,
    "description": "One configuration's decision on one frame of a pcavoid replay.",
    "type": "object",
    "properties": {
        "config": {"type": "integer", "minimum": 0, "description": "configuration index"},
        "label": {"type": "string", "description": "kernel, alpha, beta, sector width"},
        "topic": {"type": "string", "description": "the replayed topic"},
        "frame": {"type": "integer", "minimum": 0, "description": "the topic's frame count from 0"},
        "stamp_ns": {"type": "integer", "description": "the frame's header stamp, ns"},
        "sector": {"type": ["integer", "null"], "description": "chosen sector; null: none"},
        "heading_deg": {**_NUMBER_OR_NULL, "description": "chosen heading, degrees, robot frame"},
        "q_max": {**_NUMBER_OR_NULL, "description": "the chosen sector's Q"},
        "margin": {**_NUMBER_OR_NULL, "description": "Q of the chosen sector minus the runner-up's"},
        "r_m": {**_NUMBER_OR_NULL, "description": "the chosen sector's range R, metres"},
        "status": {"enum": ["ok", "blocked"]},
        "r": {"type": "array", "items": _NUMBER_OR_NULL, "description": "range R per sector, metres"},
        "p": {**_SECTOR_ARRAY, "description": "clearance P per sector (sums to 1; null: not given)"},
        "q": {**_SECTOR_ARRAY, "description": "smoothed Q per sector (sums to 1; null: not given)"},
    },
    "required": [
        "config",
        "label",
        "topic",
        "frame",
        "stamp_ns",
        "sector",
        "heading_deg",
        "q_max",
        "margin",
        "r_m",
        "status",
        "r",
        "p",
        "q",
    ],
    "additionalProperties": False,
}


def scene_topic(config: int) -> str:
    return f"/pcavoid/c{config}/scene"


def decision_topic(config: int) -> str:
    return f"/pcavoid/c{config}/decision"


# -- numbers as JSON, a batch at a time ------------------------------------------------------------

_WIDTH: Final = 24  # sign, 17 digits with the point, "e", the exponent's sign and 3 digits
_EXACT: Final = np.finfo(np.longdouble).nmant >= 63  # x86's 80-bit long double: the fast path
_POW_BIAS: Final = 400
_POW10: Final = np.power(np.longdouble(10), np.arange(-_POW_BIAS, _POW_BIAS, dtype=np.longdouble))


def _words(texts: list[str]) -> NDArray[np.uint32]:
    words: NDArray[np.uint32] = np.frombuffer("".join(texts).encode(), np.uint32).copy()
    return words


_GROUP4: Final = _words([f"{i:04d}" for i in range(10_000)])
_GROUP3E: Final = _words([f"{i:03d}e" for i in range(1000)])
_LEAD: Final = _words([f"{sign}{i // 10}.{i % 10}" for sign in " -" for i in range(100)])
_EXPONENT: Final = _words([f"{'-' if i < 0 else '+'}{abs(i):03d}" for i in range(-999, 1000)])
_NULL_WORDS: Final = _words(["null".rjust(_WIDTH)])


def _finite(values: Sequence[float]) -> list[float | None]:
    return [v if math.isfinite(v) else None for v in values]


def _number_fields(values: NDArray[np.float64]) -> NDArray[np.uint8]:
    """Each number of ``values`` (F, n) as a JSON number of :data:`_WIDTH` characters (uint8, shape
    (F, n, width)), e.g. `` 1.2345678901234567e-005``: 17 significant digits, correctly rounded
    (in 64-bit long double arithmetic, whose error is far below the last digit), so the text
    reads back as the same double. NaN and infinities are a right-aligned ``null``."""
    v = np.asarray(values, dtype=np.float64)
    finite = np.isfinite(v)
    a = np.abs(np.where(finite, v, 1.0))
    zero = a == 0
    a[zero] = 1.0
    e = np.floor(np.log10(a)).astype(np.int64)
    x = a.astype(np.longdouble)

    def digits(e: NDArray[np.int64]) -> NDArray[np.int64]:
        exact: NDArray[np.int64] = np.rint(x * _POW10[16 - e + _POW_BIAS]).astype(np.int64)
        return exact

    d = digits(e)
    for _ in range(2):  # log10's floor may be one off next to a power of ten
        off = (d >= 10**17).astype(np.int64) - (d < 10**16)
        if not off.any():
            break
        e += off
        d = digits(e)
    d[zero], e[zero] = 0, 0
    # four-byte words (uint32 lookups): [sign d0 . d1] [d2-d5] [d6-d9] [d10-d13] [d14-d16 e] [sign e]
    words = np.empty((*v.shape, _WIDTH // 4), np.uint32)
    top, rest = np.divmod(d, 10**15)
    words[..., 0] = _LEAD[top + np.where(v < 0, 100, 0)]
    words[..., 1] = _GROUP4[rest // 10**11]
    mid = rest % 10**11
    words[..., 2] = _GROUP4[mid // 10**7]
    low = mid % 10**7
    words[..., 3] = _GROUP4[low // 1000]
    words[..., 4] = _GROUP3E[low % 1000]
    words[..., 5] = _EXPONENT[e + 999]
    words[~finite] = _NULL_WORDS
    out: NDArray[np.uint8] = words.view(np.uint8)
    return out


def _json_rows(values: NDArray[np.float64]) -> list[bytes]:
    """Each row of ``values`` (F, n) as a JSON array of numbers (``null`` for NaN and infinities)."""
    frames, n = values.shape
    if not _EXACT or n == 0:  # a platform without an extended long double: the slow, plain way
        return [json.dumps(_finite(row)).encode() for row in values.tolist()]
    fields = _number_fields(values)
    line = np.empty((frames, 1 + n * (_WIDTH + 1)), np.uint8)
    line[:, 0] = ord("[")
    cells = line[:, 1:].reshape(frames, n, _WIDTH + 1)
    cells[..., :_WIDTH] = fields
    cells[..., _WIDTH] = ord(",")
    line[:, -1] = ord("]")
    blob, size = line.tobytes(), line.shape[1]
    return [blob[i * size : (i + 1) * size] for i in range(frames)]


def _json_numbers(values: NDArray[np.float64]) -> list[bytes]:
    """Each number of ``values`` (F,) as JSON (``null`` for NaN and infinities)."""
    if not _EXACT:
        return [b"%r" % v if math.isfinite(v) else b"null" for v in values.tolist()]
    blob = _number_fields(values.reshape(-1, 1)).tobytes()
    return [blob[i * _WIDTH : (i + 1) * _WIDTH] for i in range(len(values))]


# -- protobuf, from pieces ---------------------------------------------------------------------------


def _varint(value: int) -> bytes:
    if value < _SMALL:
        return _SMALL_VARINTS[value]
    return _encode_varint(value)


def _encode_varint(value: int) -> bytes:
    out = bytearray()
    while value > 0x7F:
        out.append(value & 0x7F | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


_SMALL: Final = 1 << 14
_SMALL_VARINTS: Final = [_encode_varint(i) for i in range(_SMALL)]


def _key(number: int, wire: int) -> bytes:
    return _varint(number << 3 | wire)


def _nested(number: int, payload: bytes) -> bytes:
    return _key(number, 2) + _varint(len(payload)) + payload


def _timestamp(ns: int) -> bytes:
    """A ``google.protobuf.Timestamp``'s fields (zeros left out, as protobuf leaves them out)."""
    seconds, nanos = divmod(ns, 1_000_000_000)
    out = b""
    if seconds:
        out += b"\x08" + _varint(seconds if seconds > 0 else seconds + (1 << 64))
    if nanos:
        out += b"\x10" + _varint(nanos)
    return out


def _stamp(msg_time: Any, ns: int) -> None:
    msg_time.seconds, msg_time.nanos = divmod(int(ns), 1_000_000_000)


def _yaw(quaternion: Any, yaw: float) -> None:
    quaternion.x, quaternion.y = 0.0, 0.0
    quaternion.z, quaternion.w = math.sin(yaw / 2), math.cos(yaw / 2)


def _number(cls: Any, field: str) -> int:
    return int(cls.DESCRIPTOR.fields_by_name[field].number)


class _ScenePieces:
    """One configuration's ``SceneUpdate``, serialized from bytes made once: per frame only the
    entity's timestamp, the arrow's orientation and length vary (fixed-size doubles)."""

    def __init__(self, config: int, label: str) -> None:
        entity = SceneEntity()
        entity.frame_id = BASE_FRAME
        entity.id = f"c{config}"
        entity.frame_locked = True
        entity.lifetime.SetInParent()  # zero: until the next update replaces it
        meta = entity.metadata.add()
        meta.key, meta.value = "label", label
        self.fixed = entity.SerializeToString()
        arrow = ArrowPrimitive()
        arrow.shaft_diameter = 0.04
        arrow.head_length = 0.15
        arrow.head_diameter = 0.1
        arrow.color.r, arrow.color.g, arrow.color.b = PALETTE[config % len(PALETTE)]
        arrow.color.a = 1.0
        self.arrow_rest = arrow.SerializeToString()
        # pose {position {} orientation {z w}}, then shaft_length: 4 + 2 + 2 + 18 + 9 bytes
        self.pose_head = _key(_number(ArrowPrimitive, "pose"), 2) + _varint(2 + 2 + 18)
        self.pose_head += _nested(1, b"") + _key(2, 2) + _varint(18)
        self.arrow_head = _key(_number(SceneEntity, "arrows"), 2)
        self.arrow_head += _varint(len(self.pose_head) + 18 + 9 + len(self.arrow_rest))
        sphere = SpherePrimitive()
        sphere.pose.position.SetInParent()
        sphere.pose.orientation.w = 1.0
        sphere.size.x = sphere.size.y = sphere.size.z = 0.3
        sphere.color.r, sphere.color.g, sphere.color.b, sphere.color.a = BLOCKED_RGBA
        self.sphere = _nested(_number(SceneEntity, "spheres"), sphere.SerializeToString())
        self.entity_key = _key(_number(SceneUpdate, "entities"), 2)

    def messages(
        self,
        stamps: list[bytes],
        heading: NDArray[np.float64],
        r_chosen: NDArray[np.float64],
        sector: NDArray[np.intp],
        blocked: NDArray[np.bool_],
    ) -> list[bytes]:
        """One serialized ``SceneUpdate`` per frame (``stamps``: each frame's timestamp fields)."""
        length = np.where(np.isfinite(r_chosen) & (r_chosen > 0), np.minimum(r_chosen, MAX_ARROW_M), 1.0)
        doubles = np.empty((len(stamps), 3), "<f8")
        doubles[:, 0] = np.sin(heading / 2)
        doubles[:, 1] = np.cos(heading / 2)
        doubles[:, 2] = np.maximum(length - 0.15, 0.05)
        blob = doubles.tobytes()
        z, w, shaft = b"\x19", b"\x21", _key(_number(ArrowPrimitive, "shaft_length"), 1)
        head, rest, fixed, sphere, key = (
            self.pose_head,
            self.arrow_rest,
            self.fixed,
            self.sphere,
            self.entity_key,
        )
        arrow_head = self.arrow_head
        out = []
        for f, (stamp, chosen, stop) in enumerate(
            zip(stamps, (sector >= 0).tolist(), blocked.tolist(), strict=True)
        ):
            parts = [b"\x0a", _varint(len(stamp)), stamp, fixed] if stamp else [fixed]
            if chosen:
                o = 24 * f
                parts += (arrow_head, head, z, blob[o : o + 8], w, blob[o + 8 : o + 16])
                parts += (shaft, blob[o + 16 : o + 24], rest)
            if stop:
                parts.append(sphere)
            entity = b"".join(parts)
            out.append(b"".join((key, _varint(len(entity)), entity)))
        return out


# -- the MCAP file ------------------------------------------------------------------------------------

_MAGIC: Final = b"\x89MCAP0\r\n"
_MESSAGE_HEAD: Final = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log and publish times
_INDEX_ENTRY: Final = np.dtype([("time", "<u8"), ("offset", "<u8")])


def _built(builder: RecordBuilder) -> bytes:
    data: bytes = builder.end()  # type: ignore[no-untyped-call]
    return data


class _Column:
    """One channel's messages of one batch, in frame order."""

    def __init__(self, channel: int, log: NDArray[np.int64], publish: NDArray[np.int64], data: list[bytes]):
        head = _MESSAGE_HEAD.pack
        op = Opcode.MESSAGE
        self.channel, self.log = channel, log
        self.records = [
            head(op, len(d) + 22, channel, 0, t, p) + d
            for t, p, d in zip(log.tolist(), publish.tolist(), data, strict=True)
        ]
        self.sizes = np.fromiter(map(len, self.records), np.int64, len(self.records))


class _ChunkedMcap:
    """An indexed MCAP written a chunk per batch, its chunks compressed on a worker thread."""

    def __init__(self, stream: IO[bytes], library: str) -> None:
        self._stream = stream
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="mcap-chunks")
        self._pending: deque[Future[None]] = deque()
        self._zstd = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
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

    def chunk(self, columns: Sequence[_Column]) -> None:
        """The batch's messages, frame by frame in the order of ``columns``, as one chunk."""
        columns = [c for c in columns if c.records]
        if not columns:
            return
        frames = len(columns[0].records)
        records: list[bytes] = [b""] * (frames * len(columns))
        for i, column in enumerate(columns):
            records[i :: len(columns)] = column.records
            self.counts[column.channel] += len(column.records)
        sizes = np.stack([c.sizes for c in columns], axis=1).reshape(-1)
        offsets = (np.cumsum(sizes) - sizes).reshape(frames, len(columns))
        indexes = []
        for i, column in enumerate(columns):
            entries = np.empty(frames, _INDEX_ENTRY)
            entries["time"], entries["offset"] = column.log, offsets[:, i]
            body = entries.tobytes()
            head = struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 6 + len(body), column.channel, len(body))
            indexes.append((column.channel, head + body))
        start = int(min(int(c.log.min()) for c in columns))
        end = int(max(int(c.log.max()) for c in columns))
        self._start = start if self._start is None else min(self._start, start)
        self._end = max(self._end, end)
        queued, self._queued = self._queued, b""
        self._submit(lambda: self._write_chunk(queued, b"".join(records), indexes, start, end))

    def _submit(self, job: Callable[[], None]) -> None:
        self._pending.append(self._pool.submit(job))
        while len(self._pending) > 2:  # memory stays flat: the replay waits for the writer
            self._pending.popleft().result()

    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._offset += len(data)

    def _write_chunk(
        self, queued: bytes, data: bytes, indexes: list[tuple[int, bytes]], start: int, end: int
    ) -> None:
        self._write(queued)
        compressed = self._zstd.compress(data)
        crc = zlib.crc32(data)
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


class FoxgloveWriter:
    """A replay sink writing the Foxglove MCAP described in the module's docstring to ``stream``.

    ``rows`` counts decision records (frames x configurations), as the tables count rows. A
    replay calls :meth:`observe_group` with each width group's P and Q of a batch, then
    :meth:`write` with the batch's result. Call :meth:`finish` once the replay is done (it writes
    the MCAP's index and footer), or :meth:`abort` when it failed.
    """

    def __init__(
        self, stream: IO[bytes], configs: Sequence[Config], *, source_topics: Collection[str] = ()
    ) -> None:
        from pcavoid import __version__

        self.configs = list(configs)
        self.rows = 0
        self.skipped_scans = 0  # frames of batches that are not laser scans: no scan re-logged
        self.scan_topics: list[str] = []  # the topics re-logged as foxglove.LaserScan, in order
        self.copied = 0  # messages of the source copied through (--with-source)
        # a source copied through brings its own TF tree: /tf_static is then not written twice
        self._own_tf = not ({"/tf", TF_TOPIC} & set(source_topics))
        self._mcap = _ChunkedMcap(stream, f"pcavoid {__version__}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._tf_frames: set[str] = set()
        self._slots = _slots(self.configs)
        self._p: dict[tuple[int, int], list[bytes]] = {}  # (group, ab index) -> P rows as JSON
        self._q: dict[tuple[int, int, int], list[bytes]] = {}  # (group, ab, kernel) -> Q rows
        decision = json.dumps(DECISION_SCHEMA).encode()
        self._decision_schema = self._mcap.schema(DECISION_SCHEMA_NAME, SchemaEncoding.JSONSchema, decision)
        self._scene_ch = [self._proto_channel(scene_topic(c), SceneUpdate) for c in range(len(self.configs))]
        self._decision_ch = [
            self._mcap.channel(decision_topic(c), MessageEncoding.JSON, self._decision_schema)
            for c in range(len(self.configs))
        ]
        self._scenes = [_ScenePieces(c, cfg.label) for c, cfg in enumerate(self.configs)]
        self._heads = [
            b'{"config": %d, "label": %s, "topic": ' % (c, json.dumps(cfg.label).encode())
            for c, cfg in enumerate(self.configs)
        ]

    def _proto_channel(self, topic: str, cls: Any) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            name = cls.DESCRIPTOR.full_name
            schema = self._schemas.get(name)
            if schema is None:
                data = build_file_descriptor_set(cls).SerializeToString()
                schema = self._mcap.schema(name, SchemaEncoding.Protobuf, data)
                self._schemas[name] = schema
            channel = self._mcap.channel(topic, MessageEncoding.Protobuf, schema)
            self._channels[topic] = channel
        return channel

    def observe_group(self, work: GroupWork) -> None:
        """Keeps (as JSON text) the P and Q of the configurations of one width group of the batch
        about to be written (the ``observe`` callback of :meth:`Evaluator.evaluate`)."""
        for gi, ai, ki in self._slots:
            if gi != work.index:
                continue
            if (gi, ai) not in self._p:
                self._p[gi, ai] = _json_rows(work.p[ai])
            if (gi, ai, ki) not in self._q:
                self._q[gi, ai, ki] = _json_rows(work.q[ki, ai])

    def write(self, result: BatchResult) -> None:
        b = result.batch
        times = b.time_ns.astype(np.int64)
        stamps = b.stamp_ns.astype(np.int64)
        stamp_fields = [_timestamp(s) for s in stamps.tolist()]
        columns: list[_Column] = []
        scan = b if isinstance(b, ScanBatch) else None
        if scan is not None:
            tf = self._tf(scan)
            if tf is not None:
                first = times[:1]
                self._mcap.chunk(
                    [_Column(self._proto_channel(TF_TOPIC, FrameTransforms), first, first, [tf])]
                )
            columns.append(
                _Column(
                    self._proto_channel(scan.topic, LaserScan), times, stamps, self._scans(scan, stamp_fields)
                )
            )
        else:
            self.skipped_scans += len(times)
        r_json: dict[int, list[bytes]] = {}  # R of each frame as JSON, once per width group
        for c in range(len(self.configs)):
            g, ai, ki = self._slots[c]
            if g not in r_json:
                r_json[g] = _json_rows(result.ranges[g])
            p, q = self._p.get((g, ai)), self._q.get((g, ai, ki))
            records = self._records(c, result, r_json[g], p, q)
            columns.append(_Column(self._decision_ch[c], times, stamps, records))
            scenes = self._scenes[c].messages(
                stamp_fields, result.heading[c], result.r_chosen[c], result.sector[c], result.blocked[c]
            )
            columns.append(_Column(self._scene_ch[c], times, stamps, scenes))
        self._p.clear()
        self._q.clear()
        self._mcap.chunk(columns)
        self.rows += len(times) * len(self.configs)

    def _tf(self, scan: ScanBatch) -> bytes | None:
        if scan.topic not in self.scan_topics:
            self.scan_topics.append(scan.topic)
        if not self._own_tf or scan.frame_id in self._tf_frames or scan.frame_id == BASE_FRAME:
            return None
        self._tf_frames.add(scan.frame_id)
        msg = FrameTransforms()
        tf = msg.transforms.add()
        _stamp(tf.timestamp, 0)  # static: valid at every time
        tf.parent_frame_id = BASE_FRAME
        tf.child_frame_id = scan.frame_id
        tf.translation.SetInParent()  # present (zero): readers that want every field get it
        _yaw(tf.rotation, scan.yaw)
        data: bytes = msg.SerializeToString()
        return data

    def _scans(self, scan: ScanBatch, stamp_fields: list[bytes]) -> list[bytes]:
        """Each scan as ``foxglove.LaserScan``: the fields shared by the batch are serialized
        once, and each frame's stamp and packed ranges appended (protobuf messages concatenate)."""
        beams = scan.ranges.shape[1]
        msg = LaserScan()
        msg.frame_id = scan.frame_id
        msg.pose.position.SetInParent()
        msg.pose.orientation.w = 1.0
        msg.start_angle = scan.angle_min
        msg.end_angle = scan.angle_min + scan.angle_increment * (beams - 1)
        fixed = msg.SerializeToString()
        ranges_key = _key(LaserScan.RANGES_FIELD_NUMBER, 2) + _varint(8 * beams)
        ts_key = _key(_number(LaserScan, "timestamp"), 2)
        rows = scan.ranges.astype("<f8").tobytes()
        size = 8 * beams
        return [
            b"".join((ts_key, _varint(len(s)), s, fixed, ranges_key, rows[f * size : (f + 1) * size]))
            for f, s in enumerate(stamp_fields)
        ]

    def _records(
        self, c: int, result: BatchResult, r_json: list[bytes], p: list[bytes] | None, q: list[bytes] | None
    ) -> list[bytes]:
        """The batch's JSON decision records of configuration ``c``."""
        b = result.batch
        sector = result.sector[c]
        none = sector < 0
        # JSON as json.dumps writes it before (same keys, order and separators), numbers a batch at a time
        q_max = _json_numbers(np.where(none, np.nan, result.q_max[c]))
        margin = _json_numbers(np.where(none, np.nan, result.margin[c]))
        r_m = _json_numbers(np.where(none, np.nan, result.r_chosen[c]))
        heading = [b"%r" % round(h, 3) for h in np.degrees(result.heading[c]).tolist()]
        head = self._heads[c] + json.dumps(b.topic).encode()
        null = [b"null"] * len(sector)
        p, q = p or null, q or null
        status = [b'"blocked"' if x else b'"ok"' for x in result.blocked[c].tolist()]
        fmt = (
            b'%s, "frame": %d, "stamp_ns": %d, "sector": %s, "heading_deg": %s, "q_max": %s, "margin": %s,'
            b' "r_m": %s, "status": %s, "r": %s, "p": %s, "q": %s}'
        )
        return [
            fmt
            % (
                head,
                frame,
                stamp,
                b"null" if s < 0 else b"%d" % s,
                b"null" if s < 0 else h,
                qm,
                mg,
                rm,
                st,
                r,
                pp,
                qq,
            )
            for frame, stamp, s, h, qm, mg, rm, st, r, pp, qq in zip(
                b.frame.tolist(),
                b.stamp_ns.tolist(),
                sector.tolist(),
                heading,
                q_max,
                margin,
                r_m,
                status,
                r_json,
                p,
                q,
                strict=True,
            )
        ]

    def finish(self) -> None:
        self._mcap.finish()

    def abort(self) -> None:
        self._mcap.abort()


def _slots(configs: Sequence[Config]) -> list[tuple[int, int, int]]:
    """(width group, (alpha, beta) index, kernel index) of each configuration, as the Evaluator
    groups them (:attr:`Evaluator.slots`: groups, pairs and kernels in order of appearance)."""
    widths: list[float] = []
    pairs: list[list[tuple[float, float]]] = []
    kernels: list[list[Any]] = []
    slots = []
    for cfg in configs:
        if cfg.sector_width_deg not in widths:
            widths.append(cfg.sector_width_deg)
            pairs.append([])
            kernels.append([])
        g = widths.index(cfg.sector_width_deg)
        if (cfg.alpha, cfg.beta) not in pairs[g]:
            pairs[g].append((cfg.alpha, cfg.beta))
        if cfg.kernel not in kernels[g]:
            kernels[g].append(cfg.kernel)
        slots.append((g, pairs[g].index((cfg.alpha, cfg.beta)), kernels[g].index(cfg.kernel)))
    return slots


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


def copy_source(writer: FoxgloveWriter, log: Path) -> int:
    """``--with-source``: every message of ``log`` but the scan topics re-logged (as
    ``foxglove.LaserScan``), copied unchanged with its schema and channel; how many."""
    from pcavoid.io.passthrough import copy_into, source_messages

    target = _SourceCopy(writer._mcap)
    n = copy_into(target, source_messages(log, skip_topics=writer.scan_topics))
    target.flush()
    return n


@contextlib.contextmanager
def open_foxglove(path: Path, context: SinkContext) -> Iterator[FoxgloveWriter]:
    """The ``.mcap`` sink: a :class:`FoxgloveWriter` into ``path``, atomically, with
    ``--with-source`` the log's other topics, and ``<stem>.layout.json`` beside it (a layout for
    Foxglove and Lichtblick: :mod:`pcavoid.foxglove_layout`)."""
    from pcavoid.foxglove_layout import write_layout

    topics: list[str] = []
    if context.with_source:
        from pcavoid.io.passthrough import SourceLog

        with SourceLog(context.log) as source:
            topics = source.topics()
    with atomic_binary(path) as stream:
        writer = FoxgloveWriter(stream, context.run.configs, source_topics=topics)
        try:
            yield writer
            if context.with_source:
                writer.copied = copy_source(writer, context.log)
        except BaseException:
            writer.abort()
            raise
        writer.finish()
    extra = [t for t in ("/world",) if t in topics]  # a kept simulated run's world
    write_layout(path, [*writer.scan_topics, *extra], [c.label for c in context.run.configs])
