"""Raw LaserScan payloads straight to :class:`ScanBatch` arrays, without a Python object per scan.

Consecutive messages of a standard LaserScan connection with the same payload length and the
same geometry (frame, beam count, angles, limits) sit at the same offsets. Joined, they form a
2D byte array whose columns *are* the fields: the ranges of a whole batch are one strided numpy
view. Anything else (another definition, a geometry change) goes through the per-message
decoder, so the result is the same either way; the tests compare the two.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.records import Mount, Scan, ScanBatch, batch_scans
from pcavoid.errors import DecodeError
from pcavoid.io.decoders import scan_decoding
from pcavoid.io.laserscan import Fields, decode_cdr_fast, decode_ros1_fast
from pcavoid.io.limits import DEFAULT_MAX_BEAMS, geometry_problem
from pcavoid.io.mcap_chunks import BAD_TIME, MAX_TIME_NS
from pcavoid.io.names import normalize_frame_id
from pcavoid.io.reader import Channel, RawBlock, RawMessage, ReadProblems, TopicInfo

#: Beams in one batch at most (frames x beams): what the evaluation allocates per batch stays
#: tens of MB whatever the beam count (512 frames of up to 8,192 beams; fewer frames of more).
BATCH_BEAMS = 1 << 22

#: Payload bytes waiting for a batch, over all topics; beyond it every pending batch is flushed.
PENDING_BYTES = 64 << 20


@dataclass(frozen=True)
class _Layout:
    """Byte offsets of one payload layout (from decoding its first message)."""

    length: int
    stamp: tuple[int, int]  # offsets of sec, nanosec
    key: np.ndarray  # byte offsets that must match for one geometry: frame_id, angles, limits, beams
    geo: tuple[int, int, int, int]  # offsets of angle_min, angle_increment, range_min, range_max
    ranges: int  # offset of the first range
    beams: int
    little: bool
    ros1: bool


def _layout(data: bytes | memoryview, ros1: bool) -> _Layout:
    if ros1:
        flen = int.from_bytes(data[12:16], "little")
        body = 16 + flen
        return _Layout(
            len(data), (4, 8), _key(body), _geo(body), body + 32, _beams(data, body, True), True, True
        )
    little = data[1] == 1
    flen = int.from_bytes(data[12:16], "little" if little else "big")
    body = 4 + ((16 + flen - 4 + 3) & ~3)
    return _Layout(
        len(data), (4, 8), _key(body), _geo(body), body + 32, _beams(data, body, little), little, False
    )


def _key(body: int) -> np.ndarray:
    # frame_id (length and text), angle_min, angle_increment, range_min, range_max, beam count;
    # not angle_max, time_increment or scan_time, which drivers may jitter.
    parts = [np.arange(12, body), np.arange(body, body + 4), np.arange(body + 8, body + 12)]
    parts.append(np.arange(body + 20, body + 32))
    return np.concatenate(parts)


def _geo(body: int) -> tuple[int, int, int, int]:
    return (body, body + 8, body + 20, body + 24)


def _beams(data: bytes | memoryview, body: int, little: bool) -> int:
    return int.from_bytes(data[body + 28 : body + 32], "little" if little else "big")


@dataclass
class _Pending:
    channel: Channel
    length: int
    times: list[int] = field(default_factory=list)
    payloads: list[bytes | memoryview] = field(default_factory=list)
    nbytes: int = 0


class Batcher:
    """Turns the raw messages of LaserScan topics into batches of one topic and one geometry.

    ``frame`` numbers count the scans of each topic from 0, in log-time order. Messages that do
    not decode, whose geometry is unusable or that hold more than ``max_beams`` beams are
    skipped and counted in ``problems`` (a message too large for ``max_beams`` is not decoded
    at all); empty scans (no beams) are kept and noted. Memory is bounded whatever the log
    says: payloads are copied out of their chunks, at most :data:`PENDING_BYTES` wait, and a
    batch holds at most :data:`BATCH_BEAMS` beams.
    """

    def __init__(
        self,
        topics: Sequence[TopicInfo],
        problems: ReadProblems,
        max_frames: int = 512,
        source: str = "",
        mounts: Mapping[str, Mount] | None = None,
        z_band: tuple[float, float] = (-math.inf, math.inf),
        max_beams: int = DEFAULT_MAX_BEAMS,
    ) -> None:
        self.mounts = {normalize_frame_id(k): v for k, v in (mounts or {}).items()}
        self.max_frames = max_frames
        self.max_beams = max_beams
        self.problems = problems
        self._fast: dict[int, bool] = {}
        self._decoders: dict[int, Callable[[bytes | memoryview], Fields]] = {}
        self._limits: dict[int, int | None] = {}  # largest payload decoded, by channel
        for ch in (c for t in topics for c in t.channels):
            decoding = scan_decoding(ch.msgtype)
            try:
                decoder = decoding.decoder(ch, z_band)
            except DecodeError as err:
                where = f"{source}: " if source else ""
                raise DecodeError(f"{where}topic {ch.topic}: {err}") from err
            self._decoders[ch.key] = decoder
            self._fast[ch.key] = decoder in (decode_cdr_fast, decode_ros1_fast)
            self._limits[ch.key] = decoding.payload_limit(ch, self._fast[ch.key], max_beams)
        self._pending: dict[str, _Pending] = {}
        self._pending_bytes = 0
        self._frames: dict[str, int] = {}
        self._last_stamp: dict[str, int] = {}

    def run(self, messages: Iterable[RawMessage | RawBlock]) -> Iterator[ScanBatch]:
        pending = self._pending
        fast = self._fast
        for item in messages:
            if isinstance(item, RawBlock):
                yield from self._block(item)
                continue
            channel, time_ns, data = item
            if not 0 <= time_ns <= MAX_TIME_NS:
                self.problems.add(BAD_TIME)
                continue
            key = channel.key
            if key not in fast:
                continue
            size = len(data)
            limit = self._limits[key]
            if limit is not None and size > limit:
                self._too_many(channel, 1)
                continue
            p = pending.get(channel.topic)
            if p is not None and (p.channel.key != key or size != p.length):
                yield from self._flush(p)
                p = None
            if p is None:
                p = pending[channel.topic] = _Pending(channel, size)
            p.times.append(time_ns)
            # a view would keep its whole chunk (up to MAX_CHUNK_BYTES) alive while it waits
            p.payloads.append(bytes(data) if isinstance(data, memoryview) else data)
            p.nbytes += size
            self._pending_bytes += size
            if len(p.payloads) >= self.max_frames or p.nbytes >= BATCH_BEAMS * 4:
                yield from self._flush(p)
            elif self._pending_bytes > PENDING_BYTES:
                for q in list(pending.values()):
                    yield from self._flush(q)
        for p in list(pending.values()):
            yield from self._flush(p)

    def _block(self, block: RawBlock) -> Iterator[ScanBatch]:
        channel = block.channel
        if channel.key not in self._fast:
            return
        p = self._pending.get(channel.topic)
        if p is not None:  # keep the topic's order: what came before the block goes first
            yield from self._flush(p)
        limit = self._limits[channel.key]
        length = block.rows.shape[1]
        if limit is not None and length > limit:
            self._too_many(channel, block.rows.shape[0])
            return
        step = max(1, min(self.max_frames, BATCH_BEAMS * 4 // max(length, 1)))
        for lo in range(0, block.rows.shape[0], step):
            rows = block.rows[lo : lo + step]
            times = block.time_ns[lo : lo + step]
            if self._fast[channel.key]:
                yield from self._rows(channel, times, rows)
            else:
                yield from self._flush_slow(channel, times.tolist(), [r.tobytes() for r in rows])

    def _flush(self, p: _Pending) -> Iterator[ScanBatch]:
        self._pending.pop(p.channel.topic, None)
        self._pending_bytes -= p.nbytes
        if not p.payloads:
            return
        if self._fast[p.channel.key]:
            yield from self._flush_fast(p.channel, p.times, p.payloads)
        else:
            yield from self._flush_slow(p.channel, p.times, p.payloads)

    def _flush_slow(
        self, channel: Channel, times: list[int], payloads: list[bytes | memoryview]
    ) -> Iterator[ScanBatch]:
        decode = self._decoders[channel.key]
        scans: list[Scan] = []
        for t, data in zip(times, payloads, strict=True):
            try:
                fields = decode(data)
            except DecodeError:
                self.problems.add(f"messages on {channel.topic} that do not decode as LaserScan")
                continue
            if not self._check(channel, 1, fields):
                continue
            amin, ainc, yaw = self._mount(channel.topic, fields.frame_id).apply(
                fields.angle_min, fields.angle_increment
            )
            scans.append(
                Scan(channel.topic, t, *fields)._replace(angle_min=amin, angle_increment=ainc, yaw=yaw)
            )
        widest = max((s.ranges.shape[0] for s in scans), default=1)
        for batch in batch_scans(scans, max(1, min(self.max_frames, BATCH_BEAMS // max(widest, 1)))):
            yield self._renumber(batch)

    def _flush_fast(
        self, channel: Channel, times: list[int], payloads: list[bytes | memoryview]
    ) -> Iterator[ScanBatch]:
        length = len(payloads[0])
        rows = np.frombuffer(b"".join(payloads), dtype=np.uint8).reshape(len(payloads), length)
        yield from self._rows(channel, np.array(times, dtype=np.int64), rows)

    def _rows(
        self, channel: Channel, times: NDArray[np.int64], rows: NDArray[np.uint8]
    ) -> Iterator[ScanBatch]:
        """Payloads of one length as rows; splits where the geometry changes."""
        n = rows.shape[0]
        if n == 0:
            return
        first_payload = rows[0].tobytes()
        try:
            first = self._decoders[channel.key](first_payload)
        except DecodeError:
            first = None
        lay = _layout(first_payload, channel.encoding == "ros1") if first is not None else None
        if first is None or lay is None or lay.ranges + 4 * lay.beams > lay.length:
            yield from self._flush_slow(channel, times.tolist(), [r.tobytes() for r in rows])
            return
        same = (rows[:, lay.key] == rows[0, lay.key]).all(axis=1)
        if not same.all():  # the geometry changes inside the run: split where it does
            cut = int(np.argmin(same))
            yield from self._rows(channel, times[:cut], rows[:cut])
            yield from self._rows(channel, times[cut:], rows[cut:])
            return
        if not self._check(channel, n, first):
            return
        end = "<" if lay.little else ">"
        sec = rows[:, lay.stamp[0] : lay.stamp[0] + 4].view(f"{end}{'u4' if lay.ros1 else 'i4'}")[:, 0]
        nsec = rows[:, lay.stamp[1] : lay.stamp[1] + 4].view(f"{end}u4")[:, 0]
        stamps = sec.astype(np.int64) * 1_000_000_000 + nsec.astype(np.int64)
        ranges = rows[:, lay.ranges : lay.ranges + 4 * lay.beams].view(f"{end}f4")
        tail = lay.ranges + 4 * lay.beams
        if tail + 4 <= lay.length:  # the intensities count follows the ranges (no padding: both 4-byte)
            counts = rows[:, tail : tail + 4].view(f"{end}u4")[:, 0]
            odd = int(np.count_nonzero((counts != 0) & (counts != lay.beams)))
            if odd:
                kind = f"scans on {channel.topic} whose intensities length differs from ranges"
                self.problems.note(f"{kind} (intensities unused)", odd)
        self._check_stamps(channel.topic, stamps)
        if not ranges.flags.aligned:  # ROS 1 has no alignment: one copy beats slow unaligned loops
            ranges = np.ascontiguousarray(ranges, dtype=np.float32)
        start = self._frames.get(channel.topic, 0)
        self._frames[channel.topic] = start + n
        amin, ainc, yaw = self._mount(channel.topic, first.frame_id).apply(
            first.angle_min, first.angle_increment
        )
        times = np.asarray(times, dtype=np.int64)
        step = max(1, min(n, BATCH_BEAMS // max(lay.beams, 1)))
        for lo in range(0, n, step):
            yield ScanBatch(
                topic=channel.topic,
                frame_id=first.frame_id,
                angle_min=amin,
                angle_increment=ainc,
                range_min=first.range_min,
                range_max=first.range_max,
                yaw=yaw,
                ranges=ranges[lo : lo + step],
                time_ns=times[lo : lo + step],
                stamp_ns=stamps[lo : lo + step],
                frame=np.arange(start + lo, start + min(n, lo + step), dtype=np.int64),
            )

    def _mount(self, topic: str, frame_id: str) -> Mount:
        mount = self.mounts.get(normalize_frame_id(frame_id))
        if mount is None:
            if self.mounts:
                unknown = f"scans on {topic} in frame {frame_id!r}, with no mount in TF or the layout"
                self.problems.note(f"{unknown} (read as facing ahead)")
            return Mount()
        return mount

    def _check_stamps(self, topic: str, stamps: NDArray[np.int64]) -> None:
        if stamps.size == 0:
            return
        prev = self._last_stamp.get(topic)
        seq = stamps if prev is None else np.concatenate([[prev], stamps])
        back = int(np.count_nonzero(np.diff(seq) < 0))
        if back:
            self.problems.note(f"scans on {topic} whose header stamp goes backwards", back)
        self._last_stamp[topic] = int(stamps[-1])

    def _renumber(self, batch: ScanBatch) -> ScanBatch:
        self._check_stamps(batch.topic, batch.stamp_ns)
        start = self._frames.get(batch.topic, 0)
        self._frames[batch.topic] = start + len(batch)
        frame = np.arange(start, start + len(batch), dtype=np.int64)
        return ScanBatch(**{**batch.__dict__, "frame": frame})

    def _check(self, channel: Channel, n: int, fields: Fields) -> bool:
        """Whether ``n`` scans of this geometry are replayed; counts those that are not."""
        beams = int(fields.ranges.shape[0])
        if beams > self.max_beams:
            self._too_many(channel, n)
            return False
        problem = geometry_problem(
            beams, fields.angle_min, fields.angle_increment, fields.range_min, fields.range_max
        )
        if problem is not None:
            self.problems.add(f"scans on {channel.topic} with unusable geometry ({problem})", n)
            return False
        if beams == 0:
            self.problems.note(
                f"empty scans on {channel.topic} (no beams: every sector unknown, "
                "so blocked unless --unknown free)",
                n,
            )
        return True

    def _too_many(self, channel: Channel, n: int) -> None:
        self.problems.add(
            f"scans on {channel.topic} with more than {self.max_beams} beams skipped "
            "(--max-beams raises the limit)",
            n,
        )
