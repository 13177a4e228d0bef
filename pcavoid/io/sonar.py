"""Rings of range sensors (sensor_msgs/Range: sonar, infrared) as frames of cones.

Readings arrive one sensor at a time, on one topic per sensor or on one topic for several
sensors told apart by ``frame_id``. **Frame rule:** readings collect into the current frame
until a sensor reports again; that sensor's new reading closes the frame (which then holds
each sensor's latest reading of the cycle) and opens the next. A frame's time is the log time
of its last reading. Every sensor needs a mount (from TF or ``--layout``): without one, the
replay is refused with a message that names the frames.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from typing import Any, Final

import numpy as np

from pcavoid.core.records import ConeBatch, Mount
from pcavoid.errors import DecodeError, LogError
from pcavoid.io.laserscan import make_message_decoder
from pcavoid.io.limits import cone_problem
from pcavoid.io.names import normalize_frame_id
from pcavoid.io.reader import RawBlock, RawMessage, ReadProblems, TopicInfo

RANGE_TYPES: Final = frozenset({"sensor_msgs/msg/Range", "sensor_msgs/Range"})


def ring_label(names: Sequence[str]) -> str:
    """``/sonar_base``, ``/a,/b``, or ``/sonar/* (16 topics)`` for many topics of one prefix."""
    if len(names) <= 3:
        return ",".join(names)
    prefix = names[0]
    for name in names[1:]:
        while not name.startswith(prefix):
            prefix = prefix[:-1]
    return f"{prefix}* ({len(names)} topics)"


def check_mounts(
    reader: Any, topics: Sequence[TopicInfo], mounts: Mapping[str, Mount], limit: int = 2000
) -> None:
    """Refuse a ring whose sensors lack mounts, naming every such frame among the first readings."""
    channels = [c for t in topics for c in t.channels]
    decoders = {c.key: make_message_decoder(c.msgtype, c.msgdef, c.encoding) for c in channels}
    known = {normalize_frame_id(k) for k in mounts}
    missing: list[str] = []
    for n, raw in enumerate(reader.messages([t.name for t in topics])):
        if n >= limit:
            break
        try:
            frame_id = normalize_frame_id(str(decoders[raw.channel.key](raw.data).header.frame_id))
        except (DecodeError, AttributeError, KeyError):
            continue
        if frame_id not in known and frame_id not in missing:
            missing.append(frame_id)
    if missing:
        names = ", ".join(repr(m) for m in missing)
        raise LogError(
            f"{reader.path}: no mounting pose for the range sensor frames {names} (no TF chain to the base "
            "frame); pass --layout FILE with a yaw_deg for each of them"
        )


class SonarFramer:
    """Turns the raw messages of Range topics into :class:`ConeBatch` frames."""

    def __init__(
        self,
        topics: Sequence[TopicInfo],
        problems: ReadProblems,
        mounts: Mapping[str, Mount],
        *,
        source: str = "",
        max_frames: int = 512,
    ) -> None:
        self.problems = problems
        self.mounts = {normalize_frame_id(k): v for k, v in mounts.items()}
        self.source = source
        self.max_frames = max_frames
        self.label = ring_label([t.name for t in topics])
        self._decoders: dict[int, Callable[[bytes | memoryview], Any]] = {}
        for ch in (c for t in topics for c in t.channels):
            try:
                self._decoders[ch.key] = make_message_decoder(ch.msgtype, ch.msgdef, ch.encoding)
            except DecodeError as err:
                raise DecodeError(f"{source}: topic {ch.topic}: {err}") from err
        self.sensors: list[str] = []
        self._index: dict[str, int] = {}  # frame id -> index in sensors (not a list search per reading)
        self._fov: list[float] = []
        self._lo: list[float] = []
        self._hi: list[float] = []
        self._rows: list[np.ndarray] = []
        self._seen: list[np.ndarray] = []
        self._times: list[int] = []
        self._stamps: list[int] = []
        self._frames = 0

    def run(self, messages: Iterable[RawMessage | RawBlock]) -> Iterator[ConeBatch]:
        current: dict[int, float] = {}
        stamp = 0
        last_time = 0
        for item in messages:
            if isinstance(item, RawBlock):  # sonar topics do not come in blocks, but be safe
                items: Iterable[tuple[Any, int, Any]] = (
                    (item.channel, int(t), bytes(row)) for t, row in zip(item.time_ns, item.rows, strict=True)
                )
            else:
                items = [(item.channel, item.time_ns, item.data)]
            for channel, time_ns, data in items:
                decode = self._decoders.get(channel.key)
                if decode is None:
                    continue
                try:
                    msg = decode(data)
                    frame_id = normalize_frame_id(str(msg.header.frame_id))
                    value = float(msg.range)
                    sensor_stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
                    fov, lo, hi = float(msg.field_of_view), float(msg.min_range), float(msg.max_range)
                except (DecodeError, AttributeError, TypeError, ValueError):
                    self.problems.add(f"messages on {channel.topic} that do not decode as Range")
                    continue
                problem = cone_problem(fov, lo, hi)
                if problem is not None:
                    self.problems.add(
                        f"readings on {channel.topic} with an unusable field of view or limits ({problem})"
                    )
                    continue
                index = self._sensor(frame_id, fov, lo, hi)
                if index in current:
                    yield from self._close(current, last_time, stamp)
                    current = {}
                    stamp = 0
                if (fov, lo, hi) != (self._fov[index], self._lo[index], self._hi[index]):
                    # the frames before keep the cone they were read with; this reading and the
                    # next ones use their own (a ConeBatch has one cone per sensor)
                    yield from self._flush()
                    self._fov[index], self._lo[index], self._hi[index] = fov, lo, hi
                    self.problems.note(
                        f"readings on {channel.topic} whose field of view or limits differ from the "
                        "sensor's earlier ones (each reading's own used)"
                    )
                current[index] = value
                stamp = max(stamp, sensor_stamp)
                last_time = time_ns
        if current:
            yield from self._close(current, last_time, stamp)
        yield from self._flush()

    def _sensor(self, frame_id: str, fov: float, lo: float, hi: float) -> int:
        index = self._index.get(frame_id)
        if index is not None:
            return index
        if frame_id not in self.mounts:
            raise LogError(
                f"{self.source}: no mounting pose for the range sensor frame {frame_id!r} (no TF chain to "
                "the base frame); pass --layout FILE with a yaw_deg for each sensor frame"
            )
        self._index[frame_id] = len(self.sensors)
        self.sensors.append(frame_id)
        self._fov.append(fov)
        self._lo.append(lo)
        self._hi.append(hi)
        return len(self.sensors) - 1

    def _close(self, current: dict[int, float], time_ns: int, stamp: int) -> Iterator[ConeBatch]:
        if self._rows and len(self._rows[0]) != len(self.sensors):  # a new sensor joined the ring
            yield from self._flush()
        row = np.full(len(self.sensors), np.nan)
        seen = np.zeros(len(self.sensors), dtype=bool)
        for i, v in current.items():
            row[i] = v
            seen[i] = True
        self._rows.append(row)
        self._seen.append(seen)
        self._times.append(time_ns)
        self._stamps.append(stamp)
        if len(self._rows) >= self.max_frames:
            yield from self._flush()

    def _flush(self) -> Iterator[ConeBatch]:
        if not self._rows:
            return
        s = len(self._rows[0])
        values = np.vstack([np.pad(r, (0, s - len(r)), constant_values=np.nan) for r in self._rows])
        reported = np.vstack([np.pad(r, (0, s - len(r)), constant_values=False) for r in self._seen])
        n = values.shape[0]
        mounts = [self.mounts[name] for name in self.sensors[:s]]
        batch = ConeBatch(
            topic=self.label,
            sensors=tuple(self.sensors[:s]),
            center=np.array([m.yaw for m in mounts]),
            half_width=np.array(self._fov[:s]) / 2,
            range_min=np.array(self._lo[:s]),
            range_max=np.array(self._hi[:s]),
            values=values,
            time_ns=np.array(self._times, dtype=np.int64),
            stamp_ns=np.array(self._stamps, dtype=np.int64),
            frame=np.arange(self._frames, self._frames + n, dtype=np.int64),
            reported=reported,
        )
        self._frames += n
        self._rows, self._times, self._stamps, self._seen = [], [], [], []
        yield batch
