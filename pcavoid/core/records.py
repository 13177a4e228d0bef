"""Frozen records that cross layers: scans from the readers, batches for the core."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, fields, replace
from typing import Any, NamedTuple, TypeVar

import numpy as np
from numpy.typing import NDArray

A = TypeVar("A", bound="np.ndarray[Any, Any]")


def read_only(array: A) -> A:
    """``array`` with ``flags.writeable`` False, and whose memory nothing else can write either.

    An array that owns its memory is frozen in place (whoever made it gets it frozen too). A
    view of read-only memory (``np.frombuffer`` of ``bytes``, a view of a frozen array) is kept
    as it is. A view of memory that is writable elsewhere (a slice of a writable array, a
    ``bytearray``) is copied first: freezing the view would not stop its owner from writing,
    and freezing the owner would take it away from whoever holds it.
    """
    if array.base is not None and _writable_elsewhere(array):
        array = array.copy()
    if array.flags.writeable:
        array.setflags(write=False)
    return array


def _writable_elsewhere(array: np.ndarray[Any, Any]) -> bool:
    """Whether the memory under a view can be written through its base (an array or a buffer)."""
    base: object = array.base
    while isinstance(base, np.ndarray):
        if base.flags.writeable:
            return True
        base = base.base
    if base is None:
        return False
    try:
        return not memoryview(base).readonly  # type: ignore[arg-type]
    except TypeError:  # not a buffer: nothing says it is read-only
        return True


def _freeze(record: object) -> None:
    """Every array field of a frozen dataclass made :func:`read_only` (in ``__post_init__``)."""
    for f in fields(record):  # type: ignore[arg-type]
        value = getattr(record, f.name)
        if isinstance(value, np.ndarray):
            object.__setattr__(record, f.name, read_only(value))


class Mount(NamedTuple):
    """How a planar sensor sits on the robot: its yaw (radians, positive = left) and whether it
    is rolled by pi (mounted upside down, which mirrors its angles)."""

    yaw: float = 0.0
    flipped: bool = False

    def apply(self, angle_min: float, angle_increment: float) -> tuple[float, float, float]:
        """``(angle_min, angle_increment, yaw)`` of the scan as seen in the robot frame."""
        if self.flipped:
            return -angle_min, -angle_increment, self.yaw
        return angle_min, angle_increment, self.yaw


class Scan(NamedTuple):
    """One planar range scan (a NamedTuple: immutable, and cheap to make per message).

    Attributes:
        topic: where it was recorded.
        time_ns: log (receive) time, integer nanoseconds since the epoch.
        stamp_ns: the message header's stamp, integer nanoseconds.
        frame_id: the sensor frame.
        angle_min: angle of beam 0 in the sensor frame, radians.
        angle_increment: angle between beams, radians (may be negative).
        range_min, range_max: the driver's valid range limits, metres.
        ranges: shape (B,), metres, read-only; REP 117 special values as recorded.
        yaw: mounting yaw of the sensor frame in the robot frame, radians.
    """

    topic: str
    time_ns: int
    stamp_ns: int
    frame_id: str
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: NDArray[np.float32]
    yaw: float = 0.0

    @property
    def geometry(self) -> tuple[int, float, float, float, float, float]:
        """Scans with equal geometry share one beam layout and stack into one batch."""
        return (
            int(self.ranges.shape[0]),
            self.angle_min,
            self.angle_increment,
            self.range_min,
            self.range_max,
            self.yaw,
        )


@dataclass(frozen=True)
class ScanBatch:
    """Consecutive scans of one topic with one geometry, stacked for vectorised evaluation.

    ``ranges`` has shape (F, B); ``time_ns``, ``stamp_ns`` and ``frame`` shape (F,) int64
    (``frame`` counts the topic's scans from 0). Every array is read-only (:func:`read_only`).
    """

    topic: str
    frame_id: str
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    yaw: float
    ranges: NDArray[np.float32]
    time_ns: NDArray[np.int64]
    stamp_ns: NDArray[np.int64]
    frame: NDArray[np.int64]

    def __post_init__(self) -> None:
        _freeze(self)

    def __len__(self) -> int:
        return int(self.ranges.shape[0])

    def take(self, rows: slice | list[int]) -> ScanBatch:
        """A batch of some of the rows, with copied arrays (safe to keep after the stream moves on)."""
        return replace(
            self,
            ranges=np.array(self.ranges[rows], dtype=np.float32),
            time_ns=np.array(self.time_ns[rows]),
            stamp_ns=np.array(self.stamp_ns[rows]),
            frame=np.array(self.frame[rows]),
        )


@dataclass(frozen=True)
class ConeBatch:
    """Frames of a ring of range sensors (sonar, infrared): each reading covers a cone.

    ``values`` has shape (F, S) for S sensors, metres, NaN where a sensor did not report in
    the frame; ``center`` and ``half_width`` (S,) are each sensor's axis in the robot frame and
    half its field of view, radians; ``range_min``/``range_max`` (S,) its limits. Every array
    is read-only (:func:`read_only`).
    """

    topic: str
    sensors: tuple[str, ...]
    center: NDArray[np.float64]
    half_width: NDArray[np.float64]
    range_min: NDArray[np.float64]
    range_max: NDArray[np.float64]
    values: NDArray[np.float64]
    time_ns: NDArray[np.int64]
    stamp_ns: NDArray[np.int64]
    frame: NDArray[np.int64]
    reported: NDArray[np.bool_]  # (F, S): the sensor reported in the frame (its value may be NaN)

    def __post_init__(self) -> None:
        _freeze(self)

    def __len__(self) -> int:
        return int(self.values.shape[0])

    @property
    def frame_id(self) -> str:
        return ",".join(self.sensors)

    def take(self, rows: slice | list[int]) -> ConeBatch:
        """A batch of some of the frames, with copied arrays."""
        return replace(
            self,
            values=np.array(self.values[rows]),
            reported=np.array(self.reported[rows]),
            time_ns=np.array(self.time_ns[rows]),
            stamp_ns=np.array(self.stamp_ns[rows]),
            frame=np.array(self.frame[rows]),
        )

    def points(
        self, cleaned: NDArray[np.float64], per_cone: int = 9
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        """Each reading as an arc of ``per_cone`` points across its cone (robot frame).

        ``cleaned`` are the readings after :func:`pcavoid.core.cones.clean_readings`, (F, S).
        Returns ``angles`` (S * per_cone,), ``ranges`` (F, S * per_cone) with NaN where there
        is no valid reading, and ``obstacle``: an echo nearer than ``max_range`` (a ``max_range``
        reading is no echo; a too-close reading is an obstacle at 0).
        """
        spread = np.linspace(-1.0, 1.0, per_cone)
        angles = (self.center[:, None] + self.half_width[:, None] * spread[None, :]).ravel()
        ranges = np.repeat(cleaned, per_cone, axis=1)
        hi = np.repeat(self.range_max, per_cone)[None, :]
        obstacle = np.isfinite(ranges) & (ranges < hi)
        return angles, ranges, obstacle


def batch_scans(scans: Iterable[Scan], max_frames: int = 512) -> Iterator[ScanBatch]:
    """Group a stream of scans into batches of one topic and one geometry, in stream order.

    A batch closes when it holds ``max_frames`` scans or the next scan of its topic has another
    geometry (beam counts may change between messages). Memory is bounded by the open batches:
    one per topic.
    """
    open_: dict[str, list[Scan]] = {}
    counters: dict[str, int] = {}

    def close(topic: str) -> ScanBatch:
        items = open_.pop(topic)
        first = items[0]
        start = counters.get(topic, 0)
        counters[topic] = start + len(items)
        ranges = np.stack([s.ranges for s in items]).astype(np.float32, copy=False)
        return ScanBatch(
            topic=topic,
            frame_id=first.frame_id,
            angle_min=first.angle_min,
            angle_increment=first.angle_increment,
            range_min=first.range_min,
            range_max=first.range_max,
            yaw=first.yaw,
            ranges=ranges,
            time_ns=np.fromiter((s.time_ns for s in items), np.int64, len(items)),
            stamp_ns=np.fromiter((s.stamp_ns for s in items), np.int64, len(items)),
            frame=np.arange(start, start + len(items), dtype=np.int64),
        )

    for scan in scans:
        items = open_.get(scan.topic)
        if items is not None and items[0].geometry != scan.geometry:
            yield close(scan.topic)
            items = None
        if items is None:
            items = open_[scan.topic] = []
        items.append(scan)
        if len(items) >= max_frames:
            yield close(scan.topic)
    for topic in list(open_):
        yield close(topic)
