"""Fusing a robot's sensors into one frame per clock tick (``--fuse``).

Every LaserScan (and PointCloud2 band, and foxglove scan) topic is a source; every Range
sensor (a frame id on a Range topic) is one too. Messages are read in log-time order. Each
source's latest reading is kept, as its beams' directions and its sensor's position in the base
frame (its mount: TF or ``--layout``); a sonar reading becomes an arc of readings across its
cone. At each message of the clock source (the fastest sensor, or ``--clock``) one frame is
made of every source's latest reading that is not older than ``stale`` times its period (the
median of its recent intervals). Older ones are stale and sources not heard from yet are
silent: both are counted and reported (their sectors are then what the others see, or unknown).

Readings inside the robot's body (``--body``), or nearer their sensor than ``min_range``, are
the robot's own returns: they are dropped and counted, before any sector sees them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.fused import Body, FusedBatch
from pcavoid.core.records import Mount
from pcavoid.core.sectors import beam_angles
from pcavoid.errors import DecodeError, LogError, TopicError
from pcavoid.io.laserscan import make_message_decoder
from pcavoid.io.limits import DEFAULT_MAX_BEAMS, cone_problem, geometry_problem
from pcavoid.io.names import normalize_frame_id
from pcavoid.io.reader import RawBlock, RawMessage, ReadProblems, TopicInfo
from pcavoid.io.tf_time import TfBuffer

#: Readings per radian of a sonar cone's arc (one every 0.25 deg).
ARC_DENSITY = 4 * 180 / math.pi


@dataclass
class _Reading:
    """A source's latest reading, ready to be put in a frame."""

    time_ns: int
    stamp_ns: int
    phi: NDArray[np.float64]
    raw: NDArray[np.float32]
    rmin: float
    rmax: float
    x: float
    y: float
    keep: NDArray[np.bool_]  # False: the robot's own body (dropped)


@dataclass
class _Source:
    name: str
    latest: _Reading | None = None
    first_ns: int = 0
    count: int = 0
    stale: int = 0

    def heard(self, time_ns: int) -> None:
        if self.count == 0:
            self.first_ns = time_ns
        self.count += 1

    def period_ns(self) -> float | None:
        """The mean interval of its readings so far (a burst of messages logged together does
        not make it 0, as a median of recent intervals would); ``None`` before two."""
        if self.count < 2 or self.latest is None:
            return None
        return max((self.latest.time_ns - self.first_ns) / (self.count - 1), 1.0)


class FusionFramer:
    """Fused frames from the raw messages of several sources' topics, in log-time order."""

    def __init__(
        self,
        scans: Sequence[TopicInfo],
        rings: Sequence[TopicInfo],
        problems: ReadProblems,
        mounts: Mapping[str, Mount],
        *,
        clock: str | None = None,
        stale: float = 1.5,
        body: Body | None = None,
        min_range: float = 0.0,
        z_band: tuple[float, float] = (-math.inf, math.inf),
        source: str = "",
        base_frame: str = "base_link",
        max_frames: int = 128,
        max_beams: int = DEFAULT_MAX_BEAMS,
        reference_point: tuple[float, float] = (0.0, 0.0),
        tf: TfBuffer | None = None,
        layout: Sequence[str] = (),
    ) -> None:
        from pcavoid.io.decoders import scan_decoding

        self.problems = problems
        self.mounts = {normalize_frame_id(k): v for k, v in mounts.items()}
        self.stale = stale
        self.body = body
        self.min_range = min_range
        self.path = source
        self.base_frame = normalize_frame_id(base_frame)
        self.max_frames = max_frames
        self.max_beams = max_beams
        self.reference_point = reference_point
        self.tf = tf
        self.layout = {normalize_frame_id(f) for f in layout}  # frames whose mount the layout fixes
        self._scan: dict[int, Callable[[bytes | memoryview], Any]] = {}
        self._ring: dict[int, Callable[[bytes | memoryview], Any]] = {}
        for ch in (c for t in scans for c in t.channels):
            try:
                self._scan[ch.key] = scan_decoding(ch.msgtype).decoder(ch, z_band)
            except DecodeError as err:
                raise DecodeError(f"{source}: topic {ch.topic}: {err}") from err
        for ch in (c for t in rings for c in t.channels):
            self._ring[ch.key] = make_message_decoder(ch.msgtype, ch.msgdef, ch.encoding)
        self.topics = [t.name for t in (*scans, *rings)]
        counts = {t.name: t.count or 0 for t in (*scans, *rings)}
        if clock is not None and clock not in counts:
            raise TopicError(f"{source}: the clock topic {clock!r} is not one of the fused sources")
        # the fastest sensor: a ring's topic carries each of its sensors' readings
        self.clock = clock or max(self.topics, key=lambda name: counts[name], default="")
        self.sources: dict[str, _Source] = {}
        self.dropped_self = 0
        self.silent: dict[str, int] = {}  # topic -> frames made before it first published
        self.frames = 0
        self._rows: list[tuple[int, int, list[_Reading]]] = []
        self._unmounted: set[str] = set()

    @property
    def topic_names(self) -> list[str]:
        return list(self.topics)

    @property
    def label(self) -> str:
        """What the frames are labelled by: the one topic fused, or ``fused``."""
        return self.topics[0] if len(self.topics) == 1 else "fused"

    def run(self, messages: Iterable[RawMessage | RawBlock]) -> Iterator[FusedBatch]:
        for item in messages:
            if isinstance(item, RawBlock):  # read per message: fusion needs log-time order
                pairs: Iterable[tuple[Any, int, Any]] = (
                    (item.channel, int(t), bytes(row)) for t, row in zip(item.time_ns, item.rows, strict=True)
                )
            else:
                pairs = [(item.channel, item.time_ns, item.data)]
            for channel, time_ns, data in pairs:
                name = self._update(channel, time_ns, data)
                if name is not None and channel.topic == self.clock:
                    self._tick(time_ns)
                    if len(self._rows) >= self.max_frames:
                        yield self._flush()
        if self._rows:
            yield self._flush()
        self._report()

    # -- reading ---------------------------------------------------------------------------------

    def _moving(self, frame: str) -> bool:
        """Whether ``frame``'s chain to the base frame has a dynamic (/tf) edge."""
        if self.tf is None or frame in self.layout:
            return False
        chain = self.tf.chain(frame)
        if self.base_frame not in chain:
            return False
        below = chain[: chain.index(self.base_frame)]  # the edges from the sensor up to the base
        return any(f in self.tf.dynamic for f in below)

    def _mount(self, topic: str, frame_id: str, stamp_ns: int = 0) -> Mount | None:
        """The mount of a reading: TF's at the reading's stamp for a moving frame (interpolated;
        ``None`` where the chain breaks: a counted note), else TF's or the layout's."""
        frame = normalize_frame_id(frame_id)
        if self.tf is not None and self._moving(frame):
            p = self.tf.planar(self.base_frame, frame, stamp_ns)
            if not bool(p.valid):
                return None
            return Mount(yaw=float(p.yaw), flipped=bool(p.flipped), x=float(p.x), y=float(p.y))
        mount = self.mounts.get(frame)
        if mount is None:
            if self.mounts and frame != self.base_frame and frame not in self._unmounted:
                self._unmounted.add(frame)
                self.problems.note(
                    f"readings on {topic} in frame {frame_id!r}, with no mount in TF or the layout "
                    "(read as at the base frame's origin, facing ahead)"
                )
            return Mount()
        return mount

    def _update(self, channel: Any, time_ns: int, data: bytes | memoryview) -> str | None:
        if channel.key in self._scan:
            return self._update_scan(channel, time_ns, data)
        if channel.key in self._ring:
            return self._update_range(channel, time_ns, data)
        return None

    def _update_scan(self, channel: Any, time_ns: int, data: bytes | memoryview) -> str | None:
        try:
            stamp, frame_id, amin, ainc, rmin, rmax, ranges = self._scan[channel.key](data)
        except DecodeError:
            self.problems.add(f"messages on {channel.topic} that do not decode as a scan")
            return None
        if int(ranges.shape[0]) > self.max_beams:
            self.problems.add(
                f"scans on {channel.topic} with more than {self.max_beams} beams skipped "
                "(--max-beams raises the limit)"
            )
            return None
        problem = geometry_problem(int(ranges.shape[0]), amin, ainc, rmin, rmax)
        if problem is not None:
            self.problems.add(f"scans on {channel.topic} with unusable geometry ({problem})")
            return None
        mount = self._mount(channel.topic, str(frame_id), int(stamp) or time_ns)
        if mount is None:
            return None
        a0, inc, yaw = mount.apply(float(amin), float(ainc))
        phi = beam_angles(a0, inc, int(ranges.shape[0]), yaw)  # as an unfused scan's angles
        raw = np.asarray(ranges, dtype=np.float32)
        return self._keep(channel.topic, time_ns, int(stamp), phi, raw, float(rmin), float(rmax), mount)

    def _update_range(self, channel: Any, time_ns: int, data: bytes | memoryview) -> str | None:
        try:
            msg = self._ring[channel.key](data)
            frame_id = str(msg.header.frame_id)
            value = float(msg.range)
            stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            fov, lo, hi = float(msg.field_of_view), float(msg.min_range), float(msg.max_range)
        except (DecodeError, AttributeError, TypeError, ValueError):
            self.problems.add(f"messages on {channel.topic} that do not decode as Range")
            return None
        problem = cone_problem(fov, lo, hi)
        if problem is not None:
            self.problems.add(
                f"readings on {channel.topic} with an unusable field of view or limits ({problem})"
            )
            return None
        frame = normalize_frame_id(frame_id)
        if frame not in self.mounts and not (self.tf is not None and self._moving(frame)):  # not ahead
            raise LogError(
                f"{self.path}: no mounting pose for the range sensor frame {frame_id!r} (no TF chain to "
                "the base frame); pass --layout FILE with a yaw_deg (and x, y) for each sensor frame"
            )
        mount = self._mount(channel.topic, frame_id, stamp or time_ns)
        if mount is None:
            return None
        n = max(3, math.ceil(fov * ARC_DENSITY) + 1)
        phi = mount.yaw + np.linspace(-fov / 2, fov / 2, n)
        raw = np.full(n, value, dtype=np.float32)
        name = f"{channel.topic}:{normalize_frame_id(frame_id)}"
        return self._keep(name, time_ns, stamp, phi, raw, lo, hi, mount)

    def _keep(
        self,
        name: str,
        time_ns: int,
        stamp: int,
        phi: NDArray[np.float64],
        raw: NDArray[np.float32],
        rmin: float,
        rmax: float,
        mount: Mount,
    ) -> str:
        keep = self._self_filter(phi, raw, mount)
        src = self.sources.get(name)
        if src is None:
            src = self.sources[name] = _Source(name)
        src.latest = _Reading(time_ns, stamp, phi, raw, rmin, rmax, mount.x, mount.y, keep)
        src.heard(time_ns)
        return name

    def _self_filter(
        self, phi: NDArray[np.float64], raw: NDArray[np.float32], mount: Mount
    ) -> NDArray[np.bool_]:
        """False for the robot's own returns: echoes inside the body or below min_range."""
        keep = np.ones(raw.shape, dtype=bool)
        if self.body is None and self.min_range <= 0:
            return keep
        d = raw.astype(np.float64)
        echo = np.isfinite(d) & (d > 0)
        own = echo & (d < self.min_range)
        # "too close" (-inf): at the sensor; the robot's own body when the sensor is inside it
        near = np.isneginf(d)
        if self.min_range > 0:
            own |= near
        if self.body is not None:
            at = np.where(echo, d, 0.0)
            inside = self.body.contains(mount.x + at * np.cos(phi), mount.y + at * np.sin(phi))
            own |= echo & inside
            if bool(self.body.contains(np.array([mount.x]), np.array([mount.y]))[0]):
                own |= near
        self.dropped_self += int(np.count_nonzero(own))
        keep[own] = False
        return keep

    # -- framing ---------------------------------------------------------------------------------

    def _tick(self, time_ns: int) -> None:
        fresh: list[_Reading] = []
        clock = self.sources.get(self._clock_source())
        clock_period = clock.period_ns() if clock is not None else None
        for src in self.sources.values():
            r = src.latest
            if r is None:
                continue
            # a source heard once has no period yet: the clock's bounds it meanwhile
            period = src.period_ns() or clock_period
            if period is not None and time_ns - r.time_ns > self.stale * period:
                src.stale += 1
                continue
            fresh.append(r)
        heard = {n.split(":", 1)[0] for n in self.sources}
        for topic in self.topics:
            if topic not in heard:
                self.silent[topic] = self.silent.get(topic, 0) + 1
        stamp = clock.latest.stamp_ns if clock is not None and clock.latest is not None else 0
        self._rows.append((time_ns, stamp, fresh))

    def _clock_source(self) -> str:
        return next(
            (n for n in self.sources if n == self.clock or n.startswith(self.clock + ":")), self.clock
        )

    def _flush(self) -> FusedBatch:
        rows = self._rows
        self._rows = []
        keeps = [[r.keep for r in row] for _t, _s, row in rows]
        widths = [sum(int(k.sum()) for k in ks) for ks in keeps]
        p = max(widths) if widths else 0
        f = len(rows)
        rx, ry = self.reference_point
        phi = np.zeros((f, p))
        ox = np.zeros((f, p))
        oy = np.zeros((f, p))
        raw = np.full((f, p), np.nan, dtype=np.float32)
        rmin = np.zeros((f, p), dtype=np.float32)
        rmax = np.zeros((f, p), dtype=np.float32)
        present = np.zeros((f, p), dtype=bool)
        for i, ((_t, _s, row), ks) in enumerate(zip(rows, keeps, strict=True)):
            at = 0
            for r, k in zip(row, ks, strict=True):
                m = int(k.sum())
                sl = slice(at, at + m)
                phi[i, sl] = r.phi[k]
                ox[i, sl] = r.x - rx  # sensors about the reference point
                oy[i, sl] = r.y - ry
                raw[i, sl] = r.raw[k]
                rmin[i, sl] = r.rmin
                rmax[i, sl] = r.rmax
                present[i, sl] = True
                at += m
        batch = FusedBatch(
            topic=self.label,
            frame_id=self.base_frame,
            sources=tuple(sorted(self.sources)),
            phi=phi,
            ox=ox,
            oy=oy,
            raw=raw,
            rmin=rmin,
            rmax=rmax,
            present=present,
            time_ns=np.array([t for t, _s, _r in rows], dtype=np.int64),
            stamp_ns=np.array([s for _t, s, _r in rows], dtype=np.int64),
            frame=np.arange(self.frames, self.frames + f, dtype=np.int64),
        )
        self.frames += f
        return batch

    def _report(self) -> None:
        if self.dropped_self:
            self.problems.note(
                "readings inside the robot's --body or below --min-range (dropped)", self.dropped_self
            )
        for src in self.sources.values():
            if src.stale:
                self.problems.note(
                    f"fused frames without {src.name}: its latest reading older than {self.stale:g}"
                    " of its periods",
                    src.stale,
                )
        heard = {n.split(":", 1)[0] for n in self.sources}
        for topic in self.topics:
            if topic not in heard:
                self.problems.note(f"fused source {topic} never published")
            elif self.silent.get(topic):
                self.problems.note(f"fused frames made before {topic} first published", self.silent[topic])
