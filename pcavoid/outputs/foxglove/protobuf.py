"""Protobuf wire pieces, a batch at a time: varints, field keys, and messages as segments.

Protobuf fields concatenate: a message is the bytes of its fields in any order, and a nested
message is a key, a length and its bytes. So the fields that a batch's messages share are
serialized once (by the protobuf classes), and what differs per frame (a timestamp, an
orientation) is added as rows of a numpy array (:class:`Pieces`). Also the schemas' data
(:func:`file_descriptor_set`).
"""

from __future__ import annotations

import math
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from pcavoid.outputs.foxglove.json_fields import SPACE


def varint(value: int) -> bytes:
    """``value`` (>= 0) as a protobuf varint."""
    out = bytearray()
    while value > 0x7F:
        out.append(value & 0x7F | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def varint_rows(values: NDArray[Any], size: int = 10) -> tuple[NDArray[np.uint8], NDArray[np.int64]]:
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
    out[at < 0] = SPACE
    return out, lengths


def field_key(number: int, wire: int) -> bytes:
    return varint(number << 3 | wire)


def nested_field(number: int, payload: bytes) -> bytes:
    return field_key(number, 2) + varint(len(payload)) + payload


def set_timestamp(msg_time: Any, ns: int) -> None:
    msg_time.seconds, msg_time.nanos = divmod(int(ns), 1_000_000_000)


def set_yaw(quaternion: Any, yaw: float) -> None:
    quaternion.x, quaternion.y = 0.0, 0.0
    quaternion.z, quaternion.w = math.sin(yaw / 2), math.cos(yaw / 2)


def field_number(cls: Any, field: str) -> int:
    return int(cls.DESCRIPTOR.fields_by_name[field].number)


_SMALL_SEGMENT: Final = 64  # bytes: wider segments are copied row by row, narrower ones byte by byte


class Pieces:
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

    def const(self, data: bytes, present: NDArray[np.bool_] | None = None) -> Pieces:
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

    def rows(self, data: NDArray[np.uint8], present: NDArray[np.bool_] | None = None) -> Pieces:
        self.segments.append((data, self._widths(data.shape[1], present), False))
        return self

    def varint(self, values: NDArray[Any], present: NDArray[np.bool_] | None = None) -> Pieces:
        data, widths = varint_rows(values)
        if present is None:
            self.segments.append((data, widths, True))
        else:  # absent: the data is still there
            self.segments.append((data, np.where(present, widths, 0), False))
        return self

    def nested(self, key: bytes, inner: Pieces, present: NDArray[np.bool_] | None = None) -> Pieces:
        """``inner`` as a length-delimited field (``key``, varint length, the bytes)."""
        self.const(key, present).varint(inner.width(), present)
        self.segments += [
            (d, w, padded) if present is None else (d, np.where(present, w, 0), False)
            for d, w, padded in inner.segments
        ]
        return self

    def extend(self, other: Pieces) -> Pieces:
        self.segments += other.segments
        return self

    def width(self) -> NDArray[np.int64]:
        total = np.zeros(self.frames, np.int64)
        for _, widths, _ in self.segments:
            total += widths
        return total

    def compact(self) -> Pieces:
        """The same bytes as one ragged segment."""
        width = self.width()
        data = np.full((self.frames, int(width.max(initial=0))), SPACE, np.uint8)
        self.put(data, data.shape[1])
        out = Pieces(self.frames)
        out.segments.append((data, width, True))
        return out

    def shifted(self, step: int) -> Pieces:
        """Frame f holding frame f - ``step``'s bytes (step 1 or -1; none where that is outside)."""
        out = Pieces(self.frames)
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

    def first(self) -> Pieces:
        """The first frame's bytes alone."""
        out = Pieces(1)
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


def stamp_pieces(stamps: NDArray[np.int64]) -> Pieces:
    """Each frame's ``google.protobuf.Timestamp``'s fields (zeros left out, as protobuf leaves
    them out), as one ragged segment."""
    seconds, nanos = np.divmod(stamps, 1_000_000_000)
    fields = Pieces(len(stamps))
    fields.const(b"\x08", seconds != 0).varint(seconds, seconds != 0)
    fields.const(b"\x10", nanos != 0).varint(nanos, nanos != 0)
    return fields.compact()


def file_descriptor_set(cls: Any) -> bytes:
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
