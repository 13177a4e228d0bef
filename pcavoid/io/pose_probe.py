"""What pose sources a log offers (:func:`pose_sources`), cheaply: from its topic summary, a few
messages of each pose topic, and the first part of ``/tf`` (enough to see its frame tree).

The kinds, best first, are :data:`POSE_KINDS` (see :mod:`pcavoid.io.poses`, which reads them).
A fixed frame is ``map`` (a localiser's) or an odometry frame (``odom``, ``odom_combined``...,
any frame whose last name part holds ``odom``); the base frame is the one given, else
``base_link`` or ``base_footprint`` when TF has them, else the child of the odometry frame.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from pcavoid.errors import DecodeError
from pcavoid.io.laserscan import make_message_decoder
from pcavoid.io.names import normalize_frame_id
from pcavoid.io.occupancy import map_topic
from pcavoid.io.reader import Channel, LogReader, TopicInfo
from pcavoid.io.tf_time import tf_topics_of

#: The pose sources, best first: localised (TF from map, AMCL's pose), then odometry (TF, messages).
POSE_KINDS: Final = ("map+tf", "amcl", "tf", "odometry")
ODOMETRY_TYPES: Final = frozenset({"nav_msgs/msg/Odometry"})
POSE_COVARIANCE_TYPES: Final = frozenset({"geometry_msgs/msg/PoseWithCovarianceStamped"})
#: Dynamic ``/tf`` messages read to see the frame tree, at most; and at most this much log time.
PROBE_TF_MESSAGES: Final = 3000
PROBE_TF_NS: Final = 30_000_000_000
#: Messages of a pose topic read for its frames and rate.
PROBE_MESSAGES: Final = 50
BASE_FRAMES: Final = ("base_link", "base_footprint")


@dataclass(frozen=True)
class PoseSourceInfo:
    """One pose source of a log: ``kind`` (of :data:`POSE_KINDS`), its ``topics``, the fixed
    ``frame`` and base ``child`` frame, and for TF the ``chain`` of frames from the fixed frame
    down to the base (``("map", "odom", "base_link")``).

    ``count`` is the poses it holds (transforms of the base's edge, or messages; ``None``
    unknown), ``estimated`` when extrapolated from the part of ``/tf`` read; ``rate_hz`` is
    NaN when unknown.
    """

    kind: str
    topics: tuple[str, ...]
    frame: str
    child: str
    count: int | None = None
    rate_hz: float = math.nan
    estimated: bool = False
    chain: tuple[str, ...] = ()

    @property
    def label(self) -> str:
        """``map -> odom -> base_link`` for TF, the topic for messages."""
        return " -> ".join(self.chain) if self.chain else self.topics[0]

    def describe(self, counts: bool = True) -> str:
        """``tf odom -> base_link (2,341 transforms, 10.0 Hz)``, for ``pcavoid info``."""
        head = f"{self.kind} {self.label}"
        if self.kind in ("odometry", "amcl"):
            head += f" ({self.frame} -> {self.child})" if self.kind == "odometry" else f" in {self.frame}"
        if not counts:
            return head
        what = "transforms" if self.chain else "messages"
        parts = []
        if self.count is not None:
            parts.append(f"{'about ' if self.estimated else ''}{self.count:,} {what}")
        if math.isfinite(self.rate_hz):
            parts.append(f"{self.rate_hz:.1f} Hz")
        return f"{head} ({', '.join(parts)})" if parts else head


def quaternion_yaw(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Yaw (radians) of quaternions ``x y z w``, shape (n, 4), of any scale; NaN for a zero
    or non-finite one."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    with np.errstate(invalid="ignore"):
        norm = np.einsum("ij,ij->i", q, q)
        yaw = np.arctan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)
    out: NDArray[np.float64] = np.where(np.isfinite(norm) & (norm > 0), yaw, np.nan)
    return out


@dataclass
class TfTree:
    """What the first part of the log's ``/tf`` shows: each frame's parent, the static frames,
    and per dynamic frame its transforms' count and stamp range."""

    topics: tuple[str, ...] = ()
    parents: dict[str, str] = field(default_factory=dict)
    static: set[str] = field(default_factory=set)
    samples: Counter[str] = field(default_factory=Counter)
    first: dict[str, int] = field(default_factory=dict)
    last: dict[str, int] = field(default_factory=dict)
    read: int = 0  # dynamic messages read
    total: int | None = 0  # dynamic messages in the log
    complete: bool = True  # the whole dynamic TF was read

    def chain(self, frame: str) -> list[str]:
        """``frame`` and its ancestors (a loop ends the walk)."""
        out = [frame]
        while (up := self.parents.get(out[-1])) is not None and up not in out:
            out.append(up)
        return out

    def count(self, child: str) -> tuple[int, bool]:
        """Transforms of ``child``'s edge in the log, and whether estimated from the part read."""
        n = self.samples[child]
        if self.complete or self.total is None or self.read == 0:
            return n, not self.complete
        return round(n * self.total / self.read), True

    def rate(self, child: str) -> float:
        n, span = self.samples[child], self.last.get(child, 0) - self.first.get(child, 0)
        return (n - 1) / (span * 1e-9) if n > 1 and span > 0 else math.nan


def channel_decoders(channels: Iterable[Channel]) -> dict[int, Any]:
    """A message decoder per channel key; a channel whose definition is refused has none."""
    out: dict[int, Any] = {}
    for c in channels:
        try:
            out[c.key] = make_message_decoder(c.msgtype, c.msgdef, c.encoding)
        except DecodeError:
            continue  # the reading itself says so; the probe only looks
    return out


def _messages(reader: LogReader, topic: TopicInfo, limit: int) -> Iterable[tuple[int, Any]]:
    """``(log time, message)`` of the first ``limit`` messages of ``topic`` that decode."""
    decoders = channel_decoders(topic.channels)
    n = 0
    for raw in reader.messages([topic.name]):
        n += 1
        if n > limit:
            return
        decode = decoders.get(raw.channel.key)
        try:
            msg = None if decode is None else decode(raw.data)
        except DecodeError:
            continue
        if msg is not None:
            yield raw.time_ns, msg


def read_tf_tree(reader: LogReader) -> TfTree:
    """The frame tree of the log's ``/tf_static`` and of the first :data:`PROBE_TF_MESSAGES`
    messages (or :data:`PROBE_TF_NS` of log time) of ``/tf``."""
    topics = tf_topics_of(reader, None)
    dynamic = [t for t in topics if not t.name.endswith("_static")]
    tree = TfTree(topics=tuple(t.name for t in dynamic))
    counts = [t.count for t in dynamic]
    tree.total = None if None in counts else sum(c or 0 for c in counts)
    for topic in topics:
        is_static = topic.name.endswith("_static")
        first_ns: int | None = None
        read = 0
        for time_ns, msg in _messages(reader, topic, PROBE_TF_MESSAGES + 1):
            read += 1
            first_ns = time_ns if first_ns is None else first_ns
            if not is_static and (read > PROBE_TF_MESSAGES or time_ns - first_ns > PROBE_TF_NS):
                tree.complete = False
                break
            if not is_static:
                tree.read += 1
            for tr in getattr(msg, "transforms", []):
                parent = normalize_frame_id(str(tr.header.frame_id))
                child = normalize_frame_id(str(tr.child_frame_id))
                if (
                    not parent
                    or not child
                    or parent == child
                    or tree.parents.setdefault(child, parent) != parent
                ):
                    continue
                if is_static:
                    tree.static.add(child)
                    continue
                stamp = int(tr.header.stamp.sec) * 1_000_000_000 + int(tr.header.stamp.nanosec) or time_ns
                tree.samples[child] += 1
                tree.first[child] = min(tree.first.get(child, stamp), stamp)
                tree.last[child] = max(tree.last.get(child, stamp), stamp)
    return tree


def _is_odom(frame: str) -> bool:
    return "odom" in frame.rsplit("/", 1)[-1]


def _is_map(frame: str) -> bool:
    return frame.rsplit("/", 1)[-1] == "map"


def _tf_sources(tree: TfTree, base_frame: str | None) -> list[PoseSourceInfo]:
    """``map+tf`` and ``tf`` sources of the first base frame whose TF chain reaches a fixed frame
    through at least one dynamic edge."""
    if base_frame is not None:
        bases = [normalize_frame_id(base_frame)]
    else:
        under_odom = [c for c, p in tree.parents.items() if _is_odom(p) and c not in tree.static]
        bases = [*BASE_FRAMES, *sorted(under_odom)]
    for base in bases:
        up = tree.chain(base)
        out: list[PoseSourceInfo] = []
        for i, frame in enumerate(up[1:], start=1):
            kind = "map+tf" if _is_map(frame) else "tf" if _is_odom(frame) else None
            below = up[:i]
            lowest = next((f for f in below if f not in tree.static and tree.samples[f]), None)
            if kind is None or lowest is None or any(o.kind == kind for o in out):
                continue
            count, estimated = tree.count(lowest)
            chain = tuple(reversed(up[: i + 1]))
            out.append(
                PoseSourceInfo(kind, tree.topics, frame, base, count, tree.rate(lowest), estimated, chain)
            )
        if out:
            return sorted(out, key=lambda s: POSE_KINDS.index(s.kind))
    return []


def _rate(times: list[int]) -> float:
    span = max(times) - min(times) if times else 0
    return (len(times) - 1) / (span * 1e-9) if len(times) > 1 and span > 0 else math.nan


def _message_source(
    reader: LogReader, topic: TopicInfo, kind: str, base: str | None
) -> PoseSourceInfo | None:
    """An ``amcl`` or ``odometry`` source from the first messages of ``topic`` (their frames and
    rate); ``None`` when none of them decodes."""
    times, frames, children = [], Counter[str](), Counter[str]()
    for time_ns, msg in _messages(reader, topic, PROBE_MESSAGES):
        header = getattr(msg, "header", None)
        if header is None:
            continue
        times.append(time_ns)
        frames[normalize_frame_id(str(header.frame_id))] += 1
        children[normalize_frame_id(str(getattr(msg, "child_frame_id", "")))] += 1
    if not times:
        return None
    frame = frames.most_common(1)[0][0] or ("map" if kind == "amcl" else "odom")
    child = children.most_common(1)[0][0] if kind == "odometry" else ""
    child = child or (normalize_frame_id(base) if base else "base_link")
    return PoseSourceInfo(kind, (topic.name,), frame, child, topic.count, _rate(times))


def pose_sources(reader: LogReader, *, base_frame: str | None = None) -> list[PoseSourceInfo]:
    """The pose sources the log offers, best first (:data:`POSE_KINDS`; several Odometry
    topics: ``odom`` first, then the busiest). Empty when it has none: its poses are to be
    made by registering the scans."""
    tree = read_tf_tree(reader)
    tf = _tf_sources(tree, base_frame)
    base = base_frame or (tf[0].child if tf else None)
    out = list(tf)
    amcl = [t for t in reader.topics if t.msgtype in POSE_COVARIANCE_TYPES and t.name.endswith("amcl_pose")]
    odometry = [t for t in reader.topics if t.msgtype in ODOMETRY_TYPES]
    odometry.sort(key=lambda t: (t.name.strip("/") != "odom", -(t.count or 0)))
    for kind, topics in (("amcl", amcl), ("odometry", odometry)):
        for topic in topics:
            src = _message_source(reader, topic, kind, base)
            if src is not None:
                out.append(src)
    return sorted(out, key=lambda s: POSE_KINDS.index(s.kind))


def pose_summary(reader: LogReader, base_frame: str | None = None) -> str:
    """One line on the log's poses for ``pcavoid info``: the best source (and the others'
    kinds), then whether the log records a map; ``none (...)`` when it offers no poses.

    A ``base_frame`` with no pose source falls back to the frames found on their own (the line
    names the base frame it found)."""
    found = pose_sources(reader, base_frame=base_frame)
    if not found and base_frame is not None:
        found = pose_sources(reader)
    grid = map_topic(reader)
    if grid is None:
        recorded = "no /map"
    else:
        n = "?" if grid.count is None else f"{grid.count:,}"
        recorded = f"map recorded on {grid.name} ({n} message{'' if grid.count == 1 else 's'})"
    if not found:
        return "none (the map command will register the scans)" + ("" if grid is None else f"; {recorded}")
    best, rest = found[0], found[1:]
    also = f"; also {', '.join(f'{s.kind} {s.label}' for s in rest)}" if rest else ""
    return f"{best.describe()}{also}; {recorded}"
