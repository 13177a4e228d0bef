"""Frozen records that cross layers: scans from the readers, batches for the core.

A batch is frames of one sensor (a laser scanner: :class:`ScanBatch`; a ring of range sensors:
:class:`ConeBatch`). Both answer the questions of :class:`Batch`, so that nothing outside this
module needs to know which kind it holds.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, fields, replace
from typing import Any, ClassVar, NamedTuple, Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.cones import clean_readings, cone_sector_ranges
from pcavoid.core.corridors import Corridors
from pcavoid.core.sectors import (
    BeamLayout,
    BinningPolicy,
    Reduction,
    SectorGrid,
    beam_angles,
    clean_ranges,
    layout_beams,
    sector_ranges,
)

A = TypeVar("A", bound="np.ndarray[Any, Any]")
B = TypeVar("B", bound="Batch")
R = TypeVar("R", bound="FrameRows")
FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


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


class FrameRows:
    """What every batch class does alike (a base of the frozen dataclasses :class:`ScanBatch`,
    :class:`ConeBatch` and :class:`~pcavoid.core.fused.FusedBatch`): its array fields made
    read-only, its length and :meth:`take` over the per-frame arrays it names in
    :attr:`PER_FRAME` (each with the frames on its first axis), and :meth:`horizon`."""

    #: The fields whose first axis is the frame: copied by :meth:`take`, rows picked.
    PER_FRAME: ClassVar[tuple[str, ...]]
    time_ns: NDArray[np.int64]

    def __post_init__(self) -> None:
        _freeze(self)

    def __len__(self) -> int:
        return int(self.time_ns.shape[0])

    def take(self: R, rows: slice | list[int]) -> R:
        """A batch of some of the frames, with copied arrays (safe to keep after the stream moves on)."""
        picked = {name: np.array(getattr(self, name)[rows]) for name in self.PER_FRAME}
        return replace(self, **picked)  # type: ignore[type-var]

    @property
    def max_range(self) -> float:
        """The largest ``range_max`` of the batch's sensors, metres."""
        raise NotImplementedError

    def horizon(self, policy: BinningPolicy) -> float:
        """The look-ahead cap: the policy's, or else :attr:`max_range`."""
        return self.max_range if policy.horizon is None else policy.horizon


class Binned(NamedTuple):
    """A batch's sector ranges in some grids, and what cleaning its readings found.

    ``ranges[g]`` and ``known[g]`` have shape (F, n) for grid ``g`` (R in metres after the
    unknown-sector rule; ``known``: a valid reading touched the sector). The counts are over the
    batch: ``readings`` in the field of view (of a ring: every reading), and those dropped.
    """

    ranges: list[FloatArray]
    known: list[BoolArray]
    readings: int
    dropped_nan: int  # NaN readings dropped (not read as "no return")
    dropped_out_of_range: int  # finite readings outside [range_min, range_max]


class Points(NamedTuple):
    """A batch's readings as points in the robot frame (every reading, not only the field of view).

    ``angles`` (P,) radians; ``ranges`` (F, P) metres after cleaning (NaN: no valid reading; a
    sensor's ``range_max``: no echo); ``obstacle`` (F, P): an echo nearer than ``range_max``
    (a too-close reading is an obstacle at 0).
    """

    angles: FloatArray
    ranges: NDArray[np.floating]
    obstacle: BoolArray


class Batch(Protocol):
    """What the core asks of a batch of frames, whatever the sensor.

    Every array is read-only, shape (F,) for F frames: ``time_ns`` (log time), ``stamp_ns``
    (header stamp), ``frame`` (the topic's frame count from 0).
    """

    @property
    def topic(self) -> str: ...

    @property
    def frame_id(self) -> str: ...

    @property
    def time_ns(self) -> NDArray[np.int64]: ...

    @property
    def stamp_ns(self) -> NDArray[np.int64]: ...

    @property
    def frame(self) -> NDArray[np.int64]: ...

    @property
    def size_label(self) -> str:
        """What one frame holds, for people: ``"720 beams"``, ``"16 range sensors"``."""
        ...

    @property
    def max_range(self) -> float:
        """The largest ``range_max`` of the batch's sensors, metres."""
        ...

    def __len__(self) -> int: ...

    def take(self: B, rows: slice | list[int]) -> B:
        """A batch of some of the frames, with copied arrays (safe to keep after the stream moves on)."""
        ...

    def horizon(self, policy: BinningPolicy) -> float:
        """The look-ahead cap: the policy's, or else :attr:`max_range`."""
        ...

    def sector_ranges(self, grids: Sequence[SectorGrid], policy: BinningPolicy) -> Binned:
        """R of every frame in each grid, capped at :meth:`horizon` (ALGORITHM.md section 1)."""
        ...

    def points(self, policy: BinningPolicy, per_cone: int = 9) -> Points:
        """The cleaned readings as points; a cone becomes an arc of ``per_cone`` points."""
        ...


class Mount(NamedTuple):
    """How a planar sensor sits on the robot: its yaw (radians, positive = left), whether it
    is rolled by pi (mounted upside down, which mirrors its angles), and where it is in the
    base frame (``x``, ``y``, metres: used when the sensors are fused about the robot's centre)."""

    yaw: float = 0.0
    flipped: bool = False
    x: float = 0.0
    y: float = 0.0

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
class ScanBatch(FrameRows):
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

    PER_FRAME: ClassVar[tuple[str, ...]] = ("ranges", "time_ns", "stamp_ns", "frame")

    @property
    def size_label(self) -> str:
        return f"{self.ranges.shape[1]} beams"

    @property
    def max_range(self) -> float:
        return float(self.range_max)

    def sector_ranges(self, grids: Sequence[SectorGrid], policy: BinningPolicy) -> Binned:
        """R per grid from the beams inside the field of view; the counts are those of the first
        grid's field of view (the grids of a run share one). Grids whose field of view holds the
        same beams in the same order share one cleaning. The corridor reduction: see
        :func:`corridor_binned`."""
        if policy.reduction is Reduction.CORRIDOR:
            return corridor_binned(self, grids, policy)
        horizon = self.horizon(policy)
        geometry = (self.ranges.shape[1], self.angle_min, self.angle_increment, self.yaw)
        layouts = [_beam_layout(*geometry, grid) for grid in grids]
        ranges, known, cleaned = [], [], []
        for i, layout in enumerate(layouts):
            if i == 0 or not np.array_equal(layout.order, layouts[i - 1].order):
                beams = layout.gather(self.ranges)
                cleaned.append(clean_ranges(beams, self.range_min, self.range_max, policy))
            r, k = sector_ranges(cleaned[-1].values, layout, policy, horizon)
            ranges.append(r)
            known.append(k)
        if not layouts:
            return Binned([], [], 0, 0, 0)
        first = cleaned[0]
        return Binned(
            ranges, known, layouts[0].order.size * len(self), first.dropped_nan, first.dropped_out_of_range
        )

    def points(self, policy: BinningPolicy, per_cone: int = 9) -> Points:
        """Every beam (the field of view or not) as a point; ``per_cone`` does not apply."""
        angles = beam_angles(self.angle_min, self.angle_increment, self.ranges.shape[1], self.yaw)
        values = clean_ranges(self.ranges, self.range_min, self.range_max, policy).values
        # "too close" (-inf, cleaned to 0) is an echo at the sensor's range_min along its beam,
        # not at the robot's centre (which is in every corridor)
        values = np.where(np.isneginf(self.ranges), np.float32(self.range_min), values)
        obstacle = np.isfinite(values) & (values < np.float32(self.range_max))
        return Points(angles, values, obstacle)


@functools.lru_cache(maxsize=256)
def _beam_layout(
    n_beams: int, angle_min: float, angle_increment: float, yaw: float, grid: SectorGrid
) -> BeamLayout:
    """Where the beams of one scan geometry fall in ``grid`` (computed once per geometry)."""
    return layout_beams(beam_angles(angle_min, angle_increment, n_beams, yaw), grid)


@dataclass(frozen=True)
class ConeBatch(FrameRows):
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

    PER_FRAME: ClassVar[tuple[str, ...]] = ("values", "reported", "time_ns", "stamp_ns", "frame")

    @property
    def frame_id(self) -> str:
        return ",".join(self.sensors)

    @property
    def size_label(self) -> str:
        return f"{len(self.sensors)} range sensors"

    @property
    def max_range(self) -> float:
        return float(np.max(self.range_max))

    def sector_ranges(self, grids: Sequence[SectorGrid], policy: BinningPolicy) -> Binned:
        """R per grid: each valid reading sets every sector its cone overlaps (the corridor
        reduction: see :func:`corridor_binned`)."""
        if policy.reduction is Reduction.CORRIDOR:
            return corridor_binned(self, grids, policy)
        horizon = self.horizon(policy)
        values, dropped_nan, dropped_range = self._cleaned(policy)
        binned = Binned([], [], int(np.count_nonzero(self.reported)), dropped_nan, dropped_range)
        for grid in grids:
            r, known = cone_sector_ranges(self.center, self.half_width, values, grid, policy, horizon)
            binned.ranges.append(r)
            binned.known.append(known)
        return binned

    def points(self, policy: BinningPolicy, per_cone: int = 9) -> Points:
        """Each reading as an arc of ``per_cone`` points across its cone (a ``max_range``
        reading is no echo; NaN where a sensor has no valid reading)."""
        cleaned = self._cleaned(policy)[0]
        # "too close" (-inf, cleaned to 0): an echo at range_min across the cone, not at the centre
        cleaned = np.where(np.isneginf(self.values), self.range_min[None, :], cleaned)
        spread = np.linspace(-1.0, 1.0, per_cone)
        angles = (self.center[:, None] + self.half_width[:, None] * spread[None, :]).ravel()
        ranges = np.repeat(cleaned, per_cone, axis=1)
        hi = np.repeat(self.range_max, per_cone)[None, :]
        obstacle = np.isfinite(ranges) & (ranges < hi)
        return Points(angles, ranges, obstacle)

    def _cleaned(self, policy: BinningPolicy) -> tuple[FloatArray, int, int]:
        return clean_readings(self.values, self.range_min, self.range_max, policy, self.reported)


def corridor_binned(batch: Batch, grids: Sequence[SectorGrid], policy: BinningPolicy) -> Binned:
    """The corridor reduction (``Reduction.CORRIDOR``): ``R_i`` is the free length of a corridor
    ``policy.corridor_width`` wide along sector ``i``'s centre, capped at the horizon.

    Computed as the sweep's clearance metric computes it (:class:`Corridors`), from every valid
    reading of the batch as a point (:meth:`Batch.points`: beams outside the field of view too,
    a cone as an arc), obstacles being the echoes nearer than ``range_max``: a corridor is free
    to the horizon unless an echo lies in it, so no sector is blocked by missing data (the
    unknown-sector rule does not apply). ``known`` and the counts are the ``min`` reduction's
    (whether a valid reading touched the sector: for the reports).
    """
    base = batch.sector_ranges(grids, replace(policy, reduction=Reduction.MIN))
    horizon = batch.horizon(policy)
    angles, ranges, obstacle = batch.points(policy)
    v = np.where(obstacle, ranges, 0.0).astype(np.float32)
    corridors = Corridors.of_rays(angles, v, obstacle, policy.corridor_width / 2, horizon)
    r = [corridors.clearance(grid.centers + grid.reference) for grid in grids]
    return base._replace(ranges=r)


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
