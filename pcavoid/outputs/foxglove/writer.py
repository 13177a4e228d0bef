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
Numbers in the JSON records are fixed point: ``p``, ``q``, ``q_max`` and ``margin`` (all in
[0, 1]) to :data:`PQ_DECIMALS` decimals, ``r`` and ``r_m`` (metres) to :data:`R_DECIMALS`,
``heading_deg`` to :data:`HEADING_DECIMALS` (a number too large for 64-bit fixed point is
written exactly, 17 significant digits); the scan's ranges and the scene's poses are the
doubles themselves (protobuf).

Speed: the file is written here, not message by message through the ``mcap`` writer. Each batch
becomes one zstd chunk (level :data:`ZSTD_LEVEL`): its messages are serialized from precomputed
protobuf pieces (protobuf fields concatenate), numbers are formatted a whole batch at a time
from lookup tables (:func:`_json_arrays`, :func:`_fixed_fields`), and the chunk is compressed
and written by a worker thread while the next batch is evaluated. A chunk's MCAP CRC is 0 (not
checked, as the format allows); the zstd frame's own checksum (xxHash64, checked by every zstd
decompressor) covers the same bytes at less cost. Each chunk is followed by its message
indexes; the summary repeats the schemas and channels and holds the statistics and the chunk
indexes, as the ``mcap`` writer's do. One batch is held at a time (at most two more waiting to
be compressed: memory stays flat), in a hidden temporary file beside the target that is renamed
over it only when the replay succeeds.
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
from numpy.typing import NDArray

from pcavoid.core.engine import BatchResult, Config, GroupWork
from pcavoid.core.records import ScanBatch
from pcavoid.io.decompress import zstd_compressor
from pcavoid.io.magic import MCAP_MAGIC
from pcavoid.io.reader import ReadProblems
from pcavoid.outputs.files import atomic_binary
from pcavoid.outputs.registry import SinkContext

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
#: The chunks' zstd level: -2 compresses faster than 1 or -1 here and the file is 2 % larger
#: (183 MB against 179 MB on the benchmark log); -3 to -5 compress 1.3 to 1.7 times faster but
#: the file grows by a third to a half, and the command is no faster (docs/decisions.md).
ZSTD_LEVEL: Final = -2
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
#
# Every number is a fixed-width field (right-aligned: JSON allows spaces before a value), so that
# a configuration's records of one batch all have one width and are filled as one uint8 array.

_WIDTH: Final = 24  # sign, 17 digits with the point, "e", the exponent's sign and 3 digits
_EXACT: Final = np.finfo(np.longdouble).nmant >= 63  # x86's 80-bit long double: the fast path
_POW_BIAS: Final = 400
_POW10: Final = np.power(np.longdouble(10), np.arange(-_POW_BIAS, _POW_BIAS, dtype=np.longdouble))
R_DECIMALS: Final = 4  # the records' ranges ``r``: metres to 0.1 mm
PQ_DECIMALS: Final = 9  # the records' ``p`` and ``q`` (in [0, 1]): to 1e-9
HEADING_DECIMALS: Final = 3  # ``heading_deg``: to 0.001 degree
_SPACE: Final = 32
_NULL: Final = np.frombuffer(b"null", np.uint8)
_OK: Final = np.frombuffer(b'     "ok"', np.uint8)
_BLOCKED: Final = np.frombuffer(b'"blocked"', np.uint8)


def _words(texts: list[str]) -> NDArray[np.uint32]:
    words: NDArray[np.uint32] = np.frombuffer("".join(texts).encode(), np.uint32).copy()
    return words


_GROUP4: Final = _words([f"{i:04d}" for i in range(10_000)])
_GROUP3E: Final = _words([f"{i:03d}e" for i in range(1000)])
_LEAD: Final = _words([f"{sign}{i // 10}.{i % 10}" for sign in " -" for i in range(100)])
_EXPONENT: Final = _words([f"{'-' if i < 0 else '+'}{abs(i):03d}" for i in range(-999, 1000)])
_NULL_WORDS: Final = _words(["null".rjust(_WIDTH)])


def _number_fields(values: NDArray[np.float64]) -> NDArray[np.uint8]:
    """Each number of ``values`` (any shape) as a JSON number of :data:`_WIDTH` characters (uint8,
    shape (..., width)), e.g. `` 1.2345678901234567e-005``: 17 significant digits, correctly
    rounded (in 64-bit long double arithmetic, whose error is far below the last digit), so the
    text reads back as the same double. NaN and infinities are a right-aligned ``null``."""
    v = np.asarray(values, dtype=np.float64)
    if not _EXACT:  # a platform without an extended long double: the slow, plain way
        texts = [(repr(x) if math.isfinite(x) else "null").rjust(_WIDTH) for x in v.reshape(-1).tolist()]
        return np.frombuffer("".join(texts).encode(), np.uint8).reshape(*v.shape, _WIDTH)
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


_PAIRS: Final = np.frombuffer("".join(f"{i:02d}" for i in range(100)).encode(), np.uint16)


def _digits(n: NDArray[np.int64], count: int) -> NDArray[np.uint8]:
    """The last ``count`` decimal digits of each of ``n`` (>= 0) as ASCII: uint8 (..., count)."""
    pairs = np.empty((*n.shape, (count + 1) // 2), np.uint16)
    rest: NDArray[Any] = n.astype(np.uint32) if count <= 9 else n  # 32-bit division: faster
    for k in range(pairs.shape[-1] - 1, -1, -1):  # two digits at a time, from the right
        rest, low = np.divmod(rest, 100)
        pairs[..., k] = _PAIRS[low]
    text: NDArray[np.uint8] = pairs.view(np.uint8)
    return text[..., text.shape[-1] - count :]


def _decimal_fields(scaled: NDArray[np.int64], null: NDArray[np.bool_], decimals: int) -> NDArray[np.uint8]:
    """``scaled / 10**decimals`` as right-aligned JSON numbers with exactly ``decimals`` decimals
    (an integer when 0), all of one width, e.g. `` 0.012345679``; ``null`` where ``null``."""
    null = np.asarray(null, np.bool_)
    n = np.abs(np.where(null, 0, scaled)).astype(np.int64)
    neg = (scaled < 0) & ~null
    unit = 10**decimals
    whole = n // unit
    kdig = len(str(int(whole.max(initial=0))))
    nd = np.ones(n.shape, np.int64)  # digits of the integer part
    for k in range(1, kdig):
        nd += whole >= 10**k
    sign = int(neg.any())
    point = 1 if decimals else 0
    width = max(4 if null.any() else 1, sign + kdig + point + decimals)
    digits = _digits(n, kdig + decimals)
    out = np.full((*n.shape, width), _SPACE, np.uint8)
    end = width - decimals - point  # just after the integer part
    out[..., end - kdig : end] = digits[..., :kdig]
    if decimals:
        out[..., end] = ord(".")
        out[..., end + 1 :] = digits[..., kdig:]
    if kdig > 1:  # leading zeros of the integer part as spaces
        lead = out[..., end - kdig : end - 1]
        lead[np.arange(kdig - 1) < (kdig - nd)[..., None]] = _SPACE
    if sign:
        at = [*np.nonzero(neg), end - nd[neg] - 1]
        out[tuple(at)] = ord("-")
    if null.any():
        out[null] = _SPACE  # the zero written there, its point and decimals
        out[null, width - 4 :] = _NULL
    return out


def _fixed_fields(values: NDArray[np.float64], decimals: int) -> NDArray[np.uint8]:
    """Each number of ``values`` (any shape) rounded to ``decimals`` decimals, as right-aligned
    JSON numbers of one width (uint8, shape (..., width)); NaN and infinities are ``null``. Numbers
    too large for 64-bit fixed point are written exactly instead (:func:`_number_fields`)."""
    v = np.asarray(values, np.float64)
    finite = np.isfinite(v)
    with np.errstate(over="ignore"):  # too large: written exactly, below
        scaled = np.rint(np.where(finite, v, 0.0) * 10.0**decimals)
    if np.abs(scaled).max(initial=0.0) >= 9e18:
        return _number_fields(v)
    return _decimal_fields(scaled.astype(np.int64), ~finite, decimals)


def _int_fields(values: NDArray[np.int64], null: NDArray[np.bool_] | None = None) -> NDArray[np.uint8]:
    """Integers as right-aligned JSON numbers of one width (``null`` where ``null``)."""
    v = np.asarray(values, np.int64)
    return _decimal_fields(v, np.zeros(v.shape, np.bool_) if null is None else null, 0)


def _array_rows(fields: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """Fields (F, n, width) as one JSON array per row: uint8 (F, 1 + n * (width + 1))."""
    frames, n, width = fields.shape
    if n == 0:
        return np.broadcast_to(np.frombuffer(b"[]", np.uint8), (frames, 2))
    line = np.empty((frames, 1 + n * (width + 1)), np.uint8)
    line[:, 0] = ord("[")
    cells = line[:, 1:].reshape(frames, n, width + 1)
    cells[..., :width] = fields
    cells[..., width] = ord(",")
    line[:, -1] = ord("]")
    return line


_GROUP3C: Final = _words([f"{i:03d}," for i in range(1000)])
#: The first four bytes of a number in [0, 10) to 9 decimals (``0.12``), in [0, 100) to 4 (`` 7.1``).
_LEAD_FIXED: Final = {
    9: _words([f"{i // 100}.{i % 100:02d}" for i in range(1000)]),
    4: _words([f"{i // 10:2d}.{i % 10}" for i in range(1000)]),
}
_NULL_FIXED: Final = {9: _words(["null,".rjust(12)]), 4: _words(["null,".rjust(8)])}


def _json_arrays(values: NDArray[np.float64], decimals: int) -> NDArray[np.uint8]:
    """Each row of ``values`` (F, n) as a JSON array of its numbers rounded to ``decimals``
    decimals (NaN and infinities ``null``): uint8 (F, width), one width; the same text as
    ``_array_rows(_fixed_fields(values, decimals))`` but for where the spaces are. P and Q (in
    [0, 10) to 9 decimals) and ranges (in [0, 100) to 4) take a fast path, three or two uint32
    words per number from lookup tables."""
    v = np.asarray(values, np.float64)
    frames, n = v.shape
    lead = _LEAD_FIXED.get(decimals)
    finite = np.isfinite(v)
    unit = 10**decimals
    with np.errstate(over="ignore", invalid="ignore"):
        scaled = np.rint(np.where(finite, v, 0.0) * float(unit))
    top = 10 if decimals == 9 else 100
    if lead is None or n == 0 or not (scaled.min() >= 0.0 and scaled.max() < top * unit):
        return _array_rows(_fixed_fields(v, decimals))
    whole, frac = np.divmod(scaled.astype(np.int64), unit)
    frac32 = frac.astype(np.uint32)
    words = np.empty((frames, 1 + n * (3 if decimals == 9 else 2)), np.uint32)
    cells = words[:, 1:].reshape(frames, n, -1)
    if decimals == 9:
        high, low = np.divmod(frac32, np.uint32(10**7))
        cells[..., 0] = lead[whole * 100 + high]
        mid, last = np.divmod(low, np.uint32(1000))
        cells[..., 1] = _GROUP4[mid]
        cells[..., 2] = _GROUP3C[last]
    else:
        high, last = np.divmod(frac32, np.uint32(1000))
        cells[..., 0] = lead[whole * 10 + high]
        cells[..., 1] = _GROUP3C[last]
    if not finite.all():
        cells[~finite] = _NULL_FIXED[decimals]
    out: NDArray[np.uint8] = words.view(np.uint8).reshape(frames, -1)[:, 3:]
    out[:, 0] = ord("[")
    out[:, -1] = ord("]")
    return out


def _text(rows: NDArray[np.uint8]) -> list[str]:
    """Rows of a uint8 array as text (for tests)."""
    return [bytes(r).decode() for r in rows]


class _Row:
    """Fixed-width JSON records of one batch, built field by field: (F, width) uint8."""

    def __init__(self, frames: int) -> None:
        self.frames = frames
        self.parts: list[NDArray[np.uint8]] = []

    def text(self, data: bytes) -> None:
        self.parts.append(np.broadcast_to(np.frombuffer(data, np.uint8), (self.frames, len(data))))

    def field(self, rows: NDArray[np.uint8]) -> None:
        self.parts.append(rows.reshape(self.frames, -1))

    def build(self) -> NDArray[np.uint8]:
        out = np.empty((self.frames, sum(p.shape[1] for p in self.parts)), np.uint8)
        col = 0
        for part in self.parts:
            out[:, col : col + part.shape[1]] = part
            col += part.shape[1]
        return out


# -- protobuf and MCAP records, a batch at a time ----------------------------------------------------


def _encode_varint(value: int) -> bytes:
    out = bytearray()
    while value > 0x7F:
        out.append(value & 0x7F | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _varint(value: int) -> bytes:
    return _encode_varint(value)


def _varints(values: NDArray[Any], size: int = 10) -> tuple[NDArray[np.uint8], NDArray[np.int64]]:
    """Each of ``values`` (uint64, or int64 taken modulo 2**64 as protobuf does) as a varint,
    right-aligned in ``size`` bytes after spaces (at most 10): bytes (F, size) and lengths (F,)."""
    v = np.asarray(values).astype(np.uint64)
    groups = v[:, None] >> (np.arange(10, dtype=np.uint64) * np.uint64(7))
    more = groups[:, 1:] != 0
    lengths = 1 + more.sum(axis=1)
    size = min(size, int(lengths.max(initial=1)))
    data = (groups & np.uint64(0x7F)).astype(np.uint8)
    data[:, :9] |= more.astype(np.uint8) << 7
    at = np.arange(size)[None, :] - (size - lengths)[:, None]  # the byte of the varint at each place
    out = np.take_along_axis(data, np.maximum(at, 0), axis=1)
    out[at < 0] = _SPACE
    return out, lengths


def _key(number: int, wire: int) -> bytes:
    return _varint(number << 3 | wire)


def _nested(number: int, payload: bytes) -> bytes:
    return _key(number, 2) + _varint(len(payload)) + payload


def _stamp(msg_time: Any, ns: int) -> None:
    msg_time.seconds, msg_time.nanos = divmod(int(ns), 1_000_000_000)


def _yaw(quaternion: Any, yaw: float) -> None:
    quaternion.x, quaternion.y = 0.0, 0.0
    quaternion.z, quaternion.w = math.sin(yaw / 2), math.cos(yaw / 2)


def _number(cls: Any, field: str) -> int:
    return int(cls.DESCRIPTOR.fields_by_name[field].number)


_SMALL_SEGMENT: Final = 64  # bytes: wider segments are copied row by row, narrower ones byte by byte


class _Pieces:
    """One message per frame of a batch, as a sequence of segments (protobuf fields concatenate):
    each segment is constant bytes or one row per frame, in every frame or in some, of one width
    or ragged (varints: right-aligned after spaces). The frames' byte strings differ in length;
    :meth:`put` writes them right-aligned into the rows of a 2-D array."""

    def __init__(self, frames: int) -> None:
        self.frames = frames
        #: data (F or 1, k), widths (F,): k or 0 (absent), or less where ``padded``: ragged data,
        #: right-aligned after spaces
        self.segments: list[tuple[NDArray[np.uint8], NDArray[np.int64], bool]] = []

    def _widths(self, size: int, present: NDArray[np.bool_] | None) -> NDArray[np.int64]:
        if present is None:
            return np.full(self.frames, size, np.int64)
        return np.where(present, size, 0).astype(np.int64)

    def const(self, data: bytes, present: NDArray[np.bool_] | None = None) -> _Pieces:
        if not data:
            return self
        widths = self._widths(len(data), present)
        if self.segments and present is None:  # after constant bytes in every frame: one segment
            last, last_widths, _ = self.segments[-1]
            if last.shape[0] == 1 and bool((last_widths == last.shape[1]).all()):
                joined = np.concatenate([last[0], np.frombuffer(data, np.uint8)])[None, :]
                self.segments[-1] = (joined, widths + last_widths, False)
                return self
        self.segments.append((np.frombuffer(data, np.uint8)[None, :], widths, False))
        return self

    def rows(self, data: NDArray[np.uint8], present: NDArray[np.bool_] | None = None) -> _Pieces:
        self.segments.append((data, self._widths(data.shape[1], present), False))
        return self

    def varint(self, values: NDArray[Any], present: NDArray[np.bool_] | None = None) -> _Pieces:
        data, widths = _varints(values)
        if present is None:
            self.segments.append((data, widths, True))
        else:  # absent: the data is still there
            self.segments.append((data, np.where(present, widths, 0), False))
        return self

    def nested(self, key: bytes, inner: _Pieces, present: NDArray[np.bool_] | None = None) -> _Pieces:
        """``inner`` as a length-delimited field (``key``, varint length, the bytes)."""
        self.const(key, present).varint(inner.width(), present)
        self.segments += [
            (d, w, padded) if present is None else (d, np.where(present, w, 0), False)
            for d, w, padded in inner.segments
        ]
        return self

    def extend(self, other: _Pieces) -> _Pieces:
        self.segments += other.segments
        return self

    def width(self) -> NDArray[np.int64]:
        total = np.zeros(self.frames, np.int64)
        for _, widths, _ in self.segments:
            total += widths
        return total

    def compact(self) -> _Pieces:
        """The same bytes as one ragged segment."""
        width = self.width()
        data = np.full((self.frames, int(width.max(initial=0))), _SPACE, np.uint8)
        self.put(data, data.shape[1])
        out = _Pieces(self.frames)
        out.segments.append((data, width, True))
        return out

    def shifted(self, step: int) -> _Pieces:
        """Frame f holding frame f - ``step``'s bytes (step 1 or -1; none where that is outside)."""
        out = _Pieces(self.frames)
        for data, widths, padded in self.segments:
            moved = np.zeros_like(widths)
            if step > 0:
                moved[1:] = widths[:-1]
            else:
                moved[:-1] = widths[1:]
            if data.shape[0] > 1:
                data = np.roll(data, step, axis=0)
            out.segments.append((data, moved, padded))
        return out

    def first(self) -> _Pieces:
        """The first frame's bytes alone."""
        out = _Pieces(1)
        out.segments = [(data[:1], widths[:1], padded) for data, widths, padded in self.segments]
        return out

    def put(self, out: NDArray[np.uint8], end: NDArray[np.int64] | int) -> None:
        """Writes each frame's bytes into its row of ``out`` (F, width), ending at column ``end``
        (right-aligned), the last segment first. A segment ending at one column in every frame
        is copied as one block: ragged data's spaces, and absent data, may land left of the
        frame's bytes (where what is written later covers them, or spaces are harmless); the
        others are copied byte by byte, or for wide ones row by row."""
        ends = np.broadcast_to(np.asarray(end, np.int64), (self.frames,)).copy()
        flat = out.reshape(-1)  # a view: out is C-contiguous
        starts = np.arange(self.frames, dtype=np.int64) * out.shape[1]
        for data, widths, padded in reversed(self.segments):
            size = data.shape[1]
            at = int(ends[0]) if self.frames else 0
            whole = bool((widths == size).all())
            if (whole or padded) and at >= size and bool((ends == at).all()):
                out[:, at - size : at] = data
            elif bool((ends >= size).all()):  # a block per distinct column (a few: ragged stamps)
                present = widths > 0
                for stop in np.unique(ends[present]).tolist():
                    rows = present & (ends == stop)
                    np.copyto(out[:, stop - size : stop], data, where=rows[:, None])
            else:  # byte by byte: the data's last ``width`` bytes of each frame
                r, j = np.nonzero(np.arange(size)[None, :] >= (size - widths)[:, None])
                flat[starts[r] + ends[r] - size + j] = data[r, j] if data.shape[0] > 1 else data[0, j]
            ends -= widths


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


def _stamp_pieces(stamps: NDArray[np.int64]) -> _Pieces:
    """Each frame's ``google.protobuf.Timestamp``'s fields (zeros left out, as protobuf leaves
    them out), as one ragged segment."""
    seconds, nanos = np.divmod(stamps, 1_000_000_000)
    fields = _Pieces(len(stamps))
    fields.const(b"\x08", seconds != 0).varint(seconds, seconds != 0)
    fields.const(b"\x10", nanos != 0).varint(nanos, nanos != 0)
    return fields.compact()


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
        self.shaft_key = _key(_number(ArrowPrimitive, "shaft_length"), 1)
        sphere = SpherePrimitive()
        sphere.pose.position.SetInParent()
        sphere.pose.orientation.w = 1.0
        sphere.size.x = sphere.size.y = sphere.size.z = 0.3
        sphere.color.r, sphere.color.g, sphere.color.b, sphere.color.a = BLOCKED_RGBA
        self.sphere = _nested(_number(SceneEntity, "spheres"), sphere.SerializeToString())
        self.entity_key = _key(_number(SceneUpdate, "entities"), 2)

    def messages(
        self,
        stamps: _Pieces,
        heading: NDArray[np.float64],
        r_chosen: NDArray[np.float64],
        sector: NDArray[np.intp],
        blocked: NDArray[np.bool_],
    ) -> _Pieces:
        """One serialized ``SceneUpdate`` per frame (``stamps``: each frame's timestamp fields)."""
        frames = len(heading)
        length = np.where(np.isfinite(r_chosen) & (r_chosen > 0), np.minimum(r_chosen, MAX_ARROW_M), 1.0)
        doubles = np.empty((frames, 3), "<f8")
        doubles[:, 0] = np.sin(heading / 2)
        doubles[:, 1] = np.cos(heading / 2)
        doubles[:, 2] = np.maximum(length - 0.15, 0.05)
        raw = doubles.view(np.uint8)
        chosen = sector >= 0
        entity = _Pieces(frames)
        entity.extend(stamps).const(self.fixed)  # stamps: the field (key, length, fields), or none
        entity.const(self.arrow_head + self.pose_head + b"\x19", chosen).rows(raw[:, 0:8], chosen)
        entity.const(b"\x21", chosen).rows(raw[:, 8:16], chosen)
        entity.const(self.shaft_key, chosen).rows(raw[:, 16:24], chosen).const(self.arrow_rest, chosen)
        entity.const(self.sphere, blocked)
        return _Pieces(frames).nested(self.entity_key, entity)


# -- the MCAP file ------------------------------------------------------------------------------------

_MAGIC: Final = MCAP_MAGIC
_INDEX_ENTRY: Final = np.dtype([("time", "<u8"), ("offset", "<u8")])


def _file_descriptor_set(cls: Any) -> bytes:
    """A protobuf message class's ``FileDescriptorSet`` (its file and every dependency, each once,
    dependencies first), serialized: a Protobuf schema's data, as Foxglove decodes it. What
    ``mcap_protobuf.schema.build_file_descriptor_set`` makes, without importing ``mcap.writer``
    (and ``importlib.metadata`` with it: 30 ms of every ``-o d.mcap``)."""
    from google.protobuf.descriptor_pb2 import FileDescriptorSet

    out = FileDescriptorSet()
    seen: set[str] = set()

    def add(file: Any) -> None:
        for dep in file.dependencies:
            if dep.name not in seen:
                seen.add(dep.name)
                add(dep)
        file.CopyToProto(out.file.add())

    add(cls.DESCRIPTOR.file)
    data: bytes = out.SerializeToString()
    return data


def _built(builder: RecordBuilder) -> bytes:
    data: bytes = builder.end()  # type: ignore[no-untyped-call]
    return data


class _Indexed:
    """One channel's messages of one chunk: log times and offsets in the chunk's data."""

    def __init__(self, channel: int, log: NDArray[np.int64], offsets: NDArray[np.int64]) -> None:
        self.channel, self.log, self.offsets = channel, log, offsets


def _frames_layout(
    log: NDArray[np.int64],
    publish: NDArray[np.int64],
    scan: tuple[int, _Pieces, NDArray[Any]] | None,
    configs: Sequence[tuple[int, NDArray[np.uint8], int, _Pieces]],
) -> tuple[NDArray[np.uint8], list[_Indexed], Callable[[], None] | None]:
    """A batch's messages as a chunk's data, frame by frame: the scan, then per configuration its
    decision record and its scene (``scan``: its channel, each message but its ranges, the
    ranges (F, beams); ``configs``: decision channel, the records (F, W) uint8, scene channel,
    the scenes' protobuf).

    Every frame takes one row of one width, in which the big parts have fixed columns: the
    scan's ranges (its last field) start the row, and each decision record's JSON (a
    configuration's records have one width) follows at a fixed column. What lies between (a
    record's head, the scene before it; after the last record: the last scene, the next frame's
    scan up to its ranges) ends at a fixed column, and spaces after a record's JSON take up the
    difference. The first frame's scan up to its ranges comes before the rows. The ranges
    themselves are left to the returned ``fill``, which the writer's thread calls before it
    compresses the chunk."""
    frames = len(log)
    head = _MESSAGE_DTYPE.itemsize
    scenes = [
        _Pieces(frames).rows(_message_heads(ch, log, publish, scene.width())).extend(scene)
        for _, _, ch, scene in configs
    ]
    between: list[_Pieces] = [_Pieces(frames), *scenes]  # each before a record's head; the last after all
    lead = np.empty(0, np.uint8)
    beams = 0
    if scan is not None:
        channel, pieces, ranges = scan
        beams = 8 * ranges.shape[1]
        start = _Pieces(frames).rows(_message_heads(channel, log, publish, pieces.width() + beams))
        start.extend(pieces)
        first = start.first()
        lead_row = np.empty((1, int(first.width()[0])), np.uint8)
        first.put(lead_row, lead_row.shape[1])
        lead = lead_row[0]
        last_scene = between[-1].width()
        between[-1].extend(start.shifted(-1))
    widths = [p.width() + (head if c < len(configs) else 0) for c, p in enumerate(between)]
    ends, col = [], beams
    for c, width in enumerate(widths):
        col += int(width.max(initial=0))
        ends.append(col)  # where what lies before record c (c < C) ends
        if c < len(configs):
            col += configs[c][1].shape[1]
    row = ends[-1] = -(-col // 8) * 8  # whole doubles: the rows of ranges aligned (faster)
    raw = np.empty(8 + len(lead) + frames * row, np.uint8)
    skip = -(raw.ctypes.data + len(lead)) % 8
    data = raw[skip : skip + len(lead) + frames * row]
    data[: len(lead)] = lead
    out = data[len(lead) :].reshape(frames, row)
    fill = None
    if scan is not None:
        ranges_at, ranges = out[:, :beams], scan[2]

        def fill() -> None:  # the scans' ranges, the bulk of the bytes: on the writer's thread
            try:
                np.copyto(ranges_at.view("<f8"), ranges)
            except ValueError:  # a view of the rows as doubles is not possible here
                ranges_at[:] = ranges.astype("<f8").view(np.uint8).reshape(frames, beams)

    base = len(lead) + np.arange(frames, dtype=np.int64) * row
    indexes: list[_Indexed] = []
    if scan is not None:
        at = np.concatenate([[0], (base + row - widths[-1] + last_scene)[:-1]])
        indexes.append(_Indexed(scan[0], log, at.astype(np.int64)))
    for c, piece in enumerate(between):
        if c < len(configs):
            channel, records, _, _ = configs[c]
            json_end = ends[c] + records.shape[1]
            next_start = ends[c + 1] - widths[c + 1]
            piece.rows(_message_heads(channel, log, publish, next_start - ends[c]))
            out[:, json_end : ends[c + 1]] = _SPACE
        piece.put(out, ends[c])
        if c > 0:
            indexes.append(_Indexed(configs[c - 1][2], log, base + ends[c] - widths[c]))
        if c < len(configs):
            indexes.append(_Indexed(configs[c][0], log, base + ends[c] - head))
    for c, (_, records, _, _) in enumerate(configs):  # after the pieces: spaces they spilt are covered
        out[:, ends[c] : ends[c] + records.shape[1]] = records
    return data, indexes, fill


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
        from pcavoid._version import __version__

        self.configs = list(configs)
        self.rows = 0
        self.skipped_scans = 0  # frames of batches that are not laser scans: no scan re-logged
        self.scan_topics: list[str] = []  # the topics re-logged as foxglove.LaserScan, in order
        self.copied = 0  # messages of the source copied through (--with-source)
        self.source_problems = ReadProblems()  # what that copy lost (damaged chunks, on every topic)
        # a source copied through brings its own TF tree: /tf_static is then not written twice
        self._own_tf = not ({"/tf", TF_TOPIC} & set(source_topics))
        self._mcap = _ChunkedMcap(stream, f"pcavoid {__version__}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._tf_frames: set[str] = set()
        self._slots = _slots(self.configs)
        self._p: dict[tuple[int, int], NDArray[np.uint8]] = {}  # (group, ab index) -> P rows as JSON
        self._q: dict[tuple[int, int, int], NDArray[np.uint8]] = {}  # (group, ab, kernel) -> Q rows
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
                data = _file_descriptor_set(cls)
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
                self._p[gi, ai] = _json_arrays(work.p[ai], PQ_DECIMALS)
            if (gi, ai, ki) not in self._q:
                self._q[gi, ai, ki] = _json_arrays(work.q[ki, ai], PQ_DECIMALS)

    def write(self, result: BatchResult) -> None:
        b = result.batch
        times = b.time_ns.astype(np.int64)
        stamps = b.stamp_ns.astype(np.int64)
        stamp_fields = _stamp_pieces(stamps)
        scene_stamps = _Pieces(len(stamps)).nested(b"\x0a", stamp_fields, stamp_fields.width() > 0).compact()
        scan = b if isinstance(b, ScanBatch) else None
        scan_column: tuple[int, _Pieces, NDArray[Any]] | None = None
        if scan is not None:
            tf = self._tf(scan)
            if tf is not None:
                self._mcap.chunk(*_single(self._proto_channel(TF_TOPIC, FrameTransforms), int(times[0]), tf))
            scan_column = (
                self._proto_channel(scan.topic, LaserScan),
                self._scans(scan, stamp_fields),
                scan.ranges,
            )
        else:
            self.skipped_scans += len(times)
        fields = _batch_fields(result)
        r_json: dict[int, NDArray[np.uint8]] = {}  # R of each frame as JSON, once per width group
        columns = []
        for c in range(len(self.configs)):
            g, ai, ki = self._slots[c]
            if g not in r_json:
                r_json[g] = _json_arrays(result.ranges[g], R_DECIMALS)
            p, q = self._p.get((g, ai)), self._q.get((g, ai, ki))
            records = self._records(c, result, fields, r_json[g], p, q)
            scenes = self._scenes[c].messages(
                scene_stamps, result.heading[c], result.r_chosen[c], result.sector[c], result.blocked[c]
            )
            columns.append((self._decision_ch[c], records, self._scene_ch[c], scenes))
        self._p.clear()
        self._q.clear()
        if len(times):
            self._mcap.chunk(*_frames_layout(times, stamps, scan_column, columns))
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

    def _scans(self, scan: ScanBatch, stamp_fields: _Pieces) -> _Pieces:
        """Each scan as ``foxglove.LaserScan`` up to its ranges (the last field, packed doubles:
        :func:`_frames_layout` writes them): the fields shared by the batch are serialized once,
        and each frame's stamp added (protobuf messages concatenate)."""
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
        stamp = _Pieces(len(scan.ranges)).nested(ts_key, stamp_fields).compact()
        return stamp.const(fixed + ranges_key)

    def _records(
        self,
        c: int,
        result: BatchResult,
        fields: dict[str, NDArray[np.uint8]],
        r_json: NDArray[np.uint8],
        p: NDArray[np.uint8] | None,
        q: NDArray[np.uint8] | None,
    ) -> NDArray[np.uint8]:
        """The batch's JSON decision records of configuration ``c``: (F, W) uint8, one width
        (``fields``: the batch's numbers as text, :func:`_batch_fields`)."""
        row = _Row(len(result.batch.frame))
        row.text(self._heads[c] + json.dumps(result.batch.topic).encode() + b', "frame": ')
        row.field(fields["frame"])
        row.text(b', "stamp_ns": ')
        row.field(fields["stamp_ns"])
        row.text(b', "sector": ')
        row.field(fields["sector"][c])
        row.text(b', "heading_deg": ')
        row.field(fields["heading_deg"][c])
        for key in ("q_max", "margin", "r_m"):
            row.text(b', "%s": ' % key.encode())
            row.field(fields[key][c])
        row.text(b', "status": ')
        row.field(fields["status"][c])
        row.text(b', "r": ')
        row.field(r_json)
        for name, values in ((b"p", p), (b"q", q)):
            row.text(b', "%s": ' % name)
            if values is None:
                row.text(b"null")
            else:
                row.field(values)
        row.text(b"}")
        return row.build()

    def finish(self) -> None:
        self._mcap.finish()

    def abort(self) -> None:
        self._mcap.abort()


def _batch_fields(result: BatchResult) -> dict[str, NDArray[np.uint8]]:
    """The numbers of a batch's decision records as text fields, every configuration at once:
    ``frame``, ``stamp_ns`` (F, w); ``sector``, ``heading_deg``, ``q_max``, ``margin`` (to
    :data:`PQ_DECIMALS`, as ``q``), ``r_m`` (to :data:`R_DECIMALS`, as ``r``), ``status``
    (C, F, w); ``null`` where no sector."""
    b = result.batch
    none = result.sector < 0
    heading = np.rint(np.degrees(result.heading) * 10.0**HEADING_DECIMALS)
    return {
        "frame": _int_fields(b.frame.astype(np.int64)),
        "stamp_ns": _int_fields(b.stamp_ns.astype(np.int64)),
        "sector": _int_fields(result.sector.astype(np.int64), none),
        "heading_deg": _decimal_fields(np.where(none, 0, heading).astype(np.int64), none, HEADING_DECIMALS),
        "q_max": _fixed_fields(np.where(none, np.nan, result.q_max), PQ_DECIMALS),
        "margin": _fixed_fields(np.where(none, np.nan, result.margin), PQ_DECIMALS),
        "r_m": _fixed_fields(np.where(none, np.nan, result.r_chosen), R_DECIMALS),
        "status": np.where(result.blocked[..., None], _BLOCKED, _OK),
    }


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
    ``foxglove.LaserScan``), copied unchanged with its schema and channel; how many. What the
    copy lost (a damaged chunk's messages, on any topic) is in ``writer.source_problems``."""
    from pcavoid.io.passthrough import SourceLog, copy_into

    target = _SourceCopy(writer._mcap)
    with SourceLog(log) as source:
        n = copy_into(target, source.messages(skip_topics=writer.scan_topics))
        writer.source_problems = source.problems
    target.flush()
    return n


@contextlib.contextmanager
def open_foxglove(path: Path, context: SinkContext) -> Iterator[FoxgloveWriter]:
    """The ``.mcap`` sink: a :class:`FoxgloveWriter` into ``path``, atomically, with
    ``--with-source`` the log's other topics, and ``<stem>.layout.json`` beside it (a layout for
    Foxglove and Lichtblick: :mod:`pcavoid.outputs.foxglove.layout`)."""
    from pcavoid.outputs.foxglove.layout import write_layout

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
                if context.strict:
                    from pcavoid.frames.pipeline import refuse_damaged

                    refuse_damaged(context.log, writer.source_problems.counts)
        except BaseException:
            writer.abort()
            raise
        writer.finish()
    extra = [t for t in ("/world",) if t in topics]  # a kept simulated run's world
    write_layout(path, [*writer.scan_topics, *extra], [c.label for c in context.run.configs])
