"""Where a log's robot poses come from, and the poses themselves as a small track over time.

A log offers poses in one of these ways, best first (:data:`POSE_KINDS`):

- ``map+tf``: TF from ``map`` down to the base frame (``map -> odom -> base_link``, the
  localiser's correction on top of odometry), composed at each odometry stamp;
- ``amcl``: ``geometry_msgs/PoseWithCovarianceStamped`` on ``amcl_pose``, in ``map``;
- ``tf``: TF from an odometry frame (``odom``) down to the base frame;
- ``odometry``: ``nav_msgs/Odometry`` (``odom -> base_link`` in its header and child frame).

A localised pose comes first whether or not the log also holds its map (``/map``: see
:mod:`pcavoid.io.occupancy`); with none of these the poses are to be made by registering the
scans (:mod:`pcavoid.mapping.registration`). :func:`pose_sources` says what a log offers from
its topic summary and the first part of ``/tf`` (:mod:`pcavoid.io.pose_probe`);
:func:`read_pose_track` reads the best one (or the one preferred) into a :class:`PoseTrack`,
keeping only the transforms of the chain it needs: a busy ``/tf`` is not held whole.

Times are header stamps (the log time where a stamp is 0), as TF is looked up: look poses up
at the scans' ``stamp_ns``. Poses are planar: ``x``, ``y`` (metres) and ``yaw`` (radians) of
the base frame in the fixed frame.
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass
from itertools import pairwise
from typing import Any, Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pcavoid.errors import ConfigError, DecodeError, LogError
from pcavoid.io.names import normalize_frame_id
from pcavoid.io.pose_probe import (
    POSE_KINDS,
    PoseSourceInfo,
    channel_decoders,
    pose_sources,
    quaternion_yaw,
)
from pcavoid.io.reader import LogReader, ReadProblems
from pcavoid.io.tf_time import StaticEdge, TfBuffer, _parse, _series, quaternion_matrices, tf_topics_of

__all__ = [
    "POSE_KINDS",
    "PREFER",
    "PoseSourceInfo",
    "PoseTrack",
    "pose_sources",
    "read_pose_track",
]

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]

#: ``prefer`` of :func:`read_pose_track` -> the kinds it takes, best first.
PREFER: Final = {
    "auto": POSE_KINDS,
    "map": ("map+tf", "amcl"),
    "tf": ("tf",),
    "odometry": ("odometry",),
}
#: How far past the first and last pose (ns) :meth:`PoseTrack.at` holds the end pose.
END_TOLERANCE_NS: Final = 200_000_000
#: A gap between poses longer than this (ns) is a break in TF or odometry (not interpolated).
MAX_GAP_NS: Final = 1_000_000_000
#: How long a localiser's ``map -> odom`` correction is held past its samples (it changes slowly
#: and some localisers publish it only when the robot moves).
MAP_TOLERANCE_NS: Final = 2_000_000_000
#: Messages read before ``start_ns`` and after ``end_ns``, so that the window's ends interpolate.
WINDOW_PAD_NS: Final = 2_000_000_000
#: Most pose samples held (transforms of the chain, or messages): about 70 MB; beyond it the
#: track ends there, with a note.
MAX_POSE_SAMPLES: Final = 1_000_000


def _wrap(a: FloatArray) -> FloatArray:
    out: FloatArray = np.mod(a + np.pi, 2 * np.pi) - np.pi
    return out


@dataclass(frozen=True)
class PoseTrack:
    """The base frame ``child``'s planar pose in the fixed ``frame`` over time.

    ``time_ns`` shape (n,), int64, strictly increasing (n >= 1); ``x``, ``y`` (metres) and
    ``yaw`` (radians, in [-pi, pi)) shape (n,), float64, finite. ``max_gap_ns``: consecutive
    poses further apart are a break (``None``: always interpolated, as for a localiser that
    publishes only when the robot moves). ``source`` is one of :data:`POSE_KINDS`.
    """

    source: str
    frame: str
    child: str
    time_ns: IntArray
    x: FloatArray
    y: FloatArray
    yaw: FloatArray
    max_gap_ns: int | None = MAX_GAP_NS
    tolerance_ns: int = END_TOLERANCE_NS

    def __post_init__(self) -> None:
        n = self.time_ns.shape
        if len(n) != 1 or n[0] == 0 or any(a.shape != n for a in (self.x, self.y, self.yaw)):
            raise ValueError(f"a pose track needs equal (n,) arrays, n >= 1; got {n}")
        if n[0] > 1 and not bool(np.all(np.diff(self.time_ns) > 0)):
            raise ValueError("a pose track's times must increase")
        if not all(bool(np.isfinite(a).all()) for a in (self.x, self.y, self.yaw)):
            raise ValueError("a pose track's poses must be finite")

    def __len__(self) -> int:
        return int(self.time_ns.shape[0])

    def at(self, time_ns: ArrayLike) -> FloatArray:
        """``(m, 3)`` x, y, yaw at times ``time_ns`` (m,): interpolated linearly (yaw along the
        shorter way round the circle), the end pose held up to ``tolerance_ns`` beyond the
        ends; NaN further out, and inside a break (a gap longer than ``max_gap_ns``)."""
        t = np.asarray(time_ns, dtype=np.int64).reshape(-1)
        stamps = self.time_ns
        n = stamps.shape[0]
        i1 = np.clip(np.searchsorted(stamps, t, side="left"), 1, max(n - 1, 1)) if n > 1 else None
        out = np.full((t.shape[0], 3), np.nan)
        if i1 is None:  # one pose: held within the tolerance
            near = np.abs(t - stamps[0]) <= self.tolerance_ns
            out[near] = (self.x[0], self.y[0], self.yaw[0])
            return out
        i0 = i1 - 1
        span = (stamps[i1] - stamps[i0]).astype(np.float64)
        u = np.clip((t - stamps[i0]).astype(np.float64) / span, 0.0, 1.0)
        ok = (t >= stamps[0] - self.tolerance_ns) & (t <= stamps[-1] + self.tolerance_ns)
        if self.max_gap_ns is not None:
            inside = (t > stamps[i0]) & (t < stamps[i1])
            ok &= ~(inside & (span > self.max_gap_ns))
        out[:, 0] = self.x[i0] + u * (self.x[i1] - self.x[i0])
        out[:, 1] = self.y[i0] + u * (self.y[i1] - self.y[i0])
        out[:, 2] = _wrap(self.yaw[i0] + u * _wrap(self.yaw[i1] - self.yaw[i0]))
        out[~ok] = np.nan
        return out


def read_pose_track(
    reader: LogReader,
    *,
    start_ns: int | None = None,
    end_ns: int | None = None,
    base_frame: str | None = None,
    prefer: str = "auto",
) -> PoseTrack | None:
    """The poses of the best source the log offers (of the kinds ``prefer`` names: ``auto``,
    ``map``, ``tf`` or ``odometry``), in ``[start_ns, end_ns]`` (stamps, ns) and a little
    beyond; ``None`` when the log offers none (with ``auto``).

    A source whose poses cannot be used (none in the window, none finite) is skipped with a
    note in ``reader.problems``, and the next one read.

    Raises:
        ConfigError: ``prefer`` is none of :data:`PREFER`.
        LogError: the preferred kind is not in the log, or none of its sources can be used.
    """
    if prefer not in PREFER:
        raise ConfigError(f"pose source {prefer!r}: expected one of {', '.join(PREFER)}")
    offered = pose_sources(reader, base_frame=base_frame)
    sources = [s for s in offered if s.kind in PREFER[prefer]]
    if not sources and prefer != "auto":
        has = "; ".join(s.describe() for s in offered) or "none"
        raise LogError(f"{reader.path}: no {prefer} poses in the log (it offers: {has})")
    lo = None if start_ns is None else start_ns - WINDOW_PAD_NS
    hi = None if end_ns is None else end_ns + WINDOW_PAD_NS + 1  # log times, half-open
    why = ""
    for src in sources:
        track = (
            _read_tf(reader, src, lo, hi) if src.kind in ("map+tf", "tf") else _read_msgs(reader, src, lo, hi)
        )
        if isinstance(track, PoseTrack):
            return track
        why = f"pose source {src.describe(counts=False)}: {track} (skipped)"
        reader.problems.note(why)
    if why and prefer != "auto":
        raise LogError(f"{reader.path}: {why.removesuffix(' (skipped)')}")
    return None


def _make_track(
    src: PoseSourceInfo, t: IntArray, x: FloatArray, y: FloatArray, yaw: FloatArray, problems: ReadProblems
) -> PoseTrack | str:
    """A track from samples in any order: non-finite ones dropped and counted, sorted by time
    (the last logged of equal stamps kept); or why there is none."""
    if t.shape[0] == 0:
        return "no poses in the time window"
    finite = np.isfinite(x) & np.isfinite(y) & np.isfinite(yaw)
    bad = int(np.count_nonzero(~finite))
    if bad:
        problems.note(f"poses of {src.label} that are not finite (ignored)", bad)
    t, x, y, yaw = t[finite], x[finite], y[finite], yaw[finite]
    if t.shape[0] == 0:
        return "no finite pose"
    if t.shape[0] > 1 and not bool(np.all(np.diff(t) >= 0)):
        problems.note(f"poses of {src.label} out of time order (sorted)")
    order = np.argsort(t, kind="stable")
    t, x, y, yaw = t[order], x[order], y[order], yaw[order]
    last = np.r_[t[1:] != t[:-1], True]
    arrays = [a[last].copy() for a in (t, x, y, _wrap(yaw))]
    for a in arrays:
        a.flags.writeable = False
    gap = None if src.kind == "amcl" else MAX_GAP_NS
    return PoseTrack(src.kind, src.frame, src.child, arrays[0], arrays[1], arrays[2], arrays[3], gap)


def _read_tf(reader: LogReader, src: PoseSourceInfo, lo: int | None, hi: int | None) -> PoseTrack | str:
    """The chain ``src.chain`` (fixed frame first) from TF, composed at the stamps of its
    lowest dynamic edge; only the chain's transforms are held."""
    chain = src.chain
    wanted = {child: parent for parent, child in pairwise(chain)}
    static: dict[str, StaticEdge] = {}
    stamps, edges, values = array("q"), array("q"), array("d")
    edge_ids: dict[str, int] = {}
    problems = reader.problems
    for topic in tf_topics_of(reader, None):
        is_static = topic.name.endswith("_static")
        decoders = channel_decoders(topic.channels)
        window = (None, None) if is_static else (lo, hi)
        for raw in reader.messages([topic.name], *window):
            msg = _decode(decoders, raw.channel.key, raw.data, raw.channel.topic, problems)
            for tr in getattr(msg, "transforms", []):
                child = normalize_frame_id(str(tr.child_frame_id))
                if child not in wanted:
                    continue
                parsed = _parse(tr, raw.time_ns)
                if isinstance(parsed, str):
                    problems.note(f"transforms on {raw.channel.topic} {parsed} (ignored)")
                    continue
                parent, child, stamp, vals = parsed
                if wanted[child] != parent:
                    continue
                if is_static:
                    q = np.array(vals[3:])[None, :]
                    static[child] = StaticEdge(parent, child, quaternion_matrices(q)[0], np.array(vals[:3]))
                elif child not in static:
                    stamps.append(stamp)
                    edges.append(edge_ids.setdefault(child, len(edge_ids)))
                    values.extend(vals)
            if len(stamps) >= MAX_POSE_SAMPLES:
                problems.note(f"TF past the first {MAX_POSE_SAMPLES} transforms of {src.label} (ignored)")
                break
    dynamic = _series(stamps, edges, values, edge_ids, {c: wanted[c] for c in edge_ids})
    lowest = next((f for f in reversed(chain) if f in dynamic), None)
    if lowest is None:
        return "no transforms in the time window"
    buffer = TfBuffer(static, dynamic, ReadProblems())  # its notes: the NaN poses, counted below
    times = dynamic[lowest].stamps_ns
    base = chain[-1]
    if src.kind == "map+tf":  # the localiser's correction held longer than odometry
        up = buffer.lookup(chain[0], chain[1], times, tolerance_ns=MAP_TOLERANCE_NS)
        low = buffer.lookup(chain[1], base, times)
        rotation = up.rotation @ low.rotation
        translation = np.einsum("nij,nj->ni", up.rotation, low.translation) + up.translation
        valid = up.valid & low.valid
    else:
        pose = buffer.lookup(chain[0], base, times)
        rotation, translation, valid = pose.rotation, pose.translation, pose.valid
    if not valid.any():
        return f"no time at which the whole chain {' -> '.join(chain)} is known"
    t = times[valid]
    yaw = np.arctan2(rotation[valid, 1, 0], rotation[valid, 0, 0])
    return _make_track(src, t, translation[valid, 0], translation[valid, 1], yaw, ReadProblems())


def _read_msgs(reader: LogReader, src: PoseSourceInfo, lo: int | None, hi: int | None) -> PoseTrack | str:
    """Poses from ``amcl_pose`` or Odometry messages in ``src.frame`` (and, for Odometry, of
    ``src.child``); messages in other frames are counted and ignored."""
    topic = next(t for t in reader.topics if t.name == src.topics[0])
    decoders = channel_decoders(topic.channels)
    problems = reader.problems
    stamps, values = array("q"), array("d")
    elsewhere = 0
    for raw in reader.messages([topic.name], lo, hi):
        msg = _decode(decoders, raw.channel.key, raw.data, topic.name, problems)
        if msg is None:
            continue
        try:
            frame = normalize_frame_id(str(msg.header.frame_id))
            child = normalize_frame_id(str(getattr(msg, "child_frame_id", src.child)))
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            vals = [float(v) for v in (p.x, p.y, q.x, q.y, q.z, q.w)]
        except (AttributeError, TypeError, ValueError):
            problems.note(f"messages on {topic.name} that are not poses (ignored)")
            continue
        if frame != src.frame or child != src.child:
            elsewhere += 1
            continue
        stamps.append(stamp or raw.time_ns)
        values.extend(vals)
        if len(stamps) >= MAX_POSE_SAMPLES:
            problems.note(f"messages on {topic.name} past the first {MAX_POSE_SAMPLES} (ignored)")
            break
    if elsewhere:
        problems.note(f"messages on {topic.name} not of {src.frame} -> {src.child} (ignored)", elsewhere)
    t = np.frombuffer(stamps, dtype=np.int64) if stamps else np.zeros(0, np.int64)
    v = (np.frombuffer(values, dtype=np.float64) if values else np.zeros(0)).reshape(-1, 6)
    yaw = quaternion_yaw(v[:, 2:6])
    return _make_track(src, t, v[:, 0].copy(), v[:, 1].copy(), yaw, problems)


def _decode(
    decoders: dict[int, Any], key: int, data: bytes | memoryview, topic: str, problems: ReadProblems
) -> Any:
    """The decoded message, or ``None`` (counted in a note) when it does not decode."""
    decode = decoders.get(key)
    try:
        if decode is None:
            raise DecodeError("no decoder")
        return decode(data)
    except DecodeError:
        problems.note(f"messages on {topic} that do not decode (ignored)")
        return None
