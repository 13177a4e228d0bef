"""TF over time: a buffer of the log's transforms, looked up at any stamp.

:func:`read_tf_buffer` reads a log's TF topics (``/tf`` and ``/tf_static`` unless told others)
into a :class:`TfBuffer`. Static transforms are held once per frame (the latest one); dynamic
ones as a time series per edge, sorted by the header stamp of each transform (the log time when
the stamp is 0). :meth:`TfBuffer.lookup` composes the chain between two frames at an array of
times: each dynamic edge is interpolated (linearly in translation, by slerp in rotation, along
the shortest path) and held at its nearest sample up to ``tolerance_ns`` outside its samples
(and inside a gap between samples longer than twice that, which is a break).

A chain that breaks (no path between the frames, or times too far from every sample) is not an
exception: the result carries a mask of valid times, and the buffer counts a note for the
readings it could not place (:class:`~pcavoid.io.reader.ReadProblems`; a note loses nothing).

Every transform is ``p_parent = R @ p_child + t``; a pose of ``source`` in ``target`` maps
points of ``source`` into ``target``. Times are integer nanoseconds. Frame ids are compared
without a leading ``/``.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pcavoid.errors import DecodeError, TopicError
from pcavoid.io.laserscan import make_message_decoder
from pcavoid.io.names import normalize_frame_id
from pcavoid.io.reader import LogReader, ReadProblems, TopicInfo
from pcavoid.io.tf import DEFAULT_TF_TOPICS, TF_TYPES

#: Dynamic transforms a buffer holds at most (about 15 MB); the rest of the log's TF is ignored.
MAX_TF_TRANSFORMS: Final = 200_000
#: How far outside its samples (ns) a dynamic edge is held at its nearest sample, by default.
DEFAULT_TOLERANCE_NS: Final = 500_000_000

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class StaticEdge:
    """A transform from ``/tf_static``: ``rotation`` shape (3, 3), ``translation`` (3,), metres."""

    parent: str
    child: str
    rotation: F64
    translation: F64


@dataclass(frozen=True)
class EdgeSeries:
    """A dynamic transform over time, sorted by stamp (one sample per stamp, the last one logged).

    ``stamps_ns`` shape (n,), int64; ``translation`` (n, 3), metres; ``quaternion`` (n, 4),
    unit, ``x y z w``.
    """

    parent: str
    child: str
    stamps_ns: NDArray[np.int64]
    translation: F64
    quaternion: F64

    def sample(self, t_ns: NDArray[np.int64], tolerance_ns: int) -> tuple[F64, F64, NDArray[np.bool_]]:
        """``(rotation (m, 3, 3), translation (m, 3), valid (m,))`` of the edge at times ``t_ns`` (m,).

        Between two samples the edge is interpolated; before the first or after the last it is
        held at that sample when no further than ``tolerance_ns`` from it, else not valid. A gap
        between samples longer than ``2 * tolerance_ns`` is a break, not interpolated: each of
        its ends is held up to ``tolerance_ns`` into it, and the middle is not valid.
        """
        stamps = self.stamps_ns
        n = stamps.shape[0]
        i1 = np.searchsorted(stamps, t_ns, side="left")  # first sample at or after t
        before = i1 == 0
        after = i1 == n
        i1 = np.clip(i1, 1, max(n - 1, 1)) if n > 1 else np.zeros_like(i1)
        i0 = np.maximum(i1 - 1, 0)
        span = (stamps[i1] - stamps[i0]).astype(np.float64)
        u = np.divide((t_ns - stamps[i0]).astype(np.float64), span, out=np.zeros(t_ns.shape), where=span > 0)
        u = np.clip(u, 0.0, 1.0)  # held at the end samples outside the series
        valid = np.ones(t_ns.shape, dtype=bool)
        valid[before] = (stamps[0] - t_ns[before]) <= tolerance_ns
        valid[after] = (t_ns[after] - stamps[-1]) <= tolerance_ns
        # a gap longer than twice the tolerance is a break: held at its nearer end, within tolerance
        gap = ~before & ~after & (span > 2 * tolerance_ns)
        d0, d1 = t_ns[gap] - stamps[i0[gap]], stamps[i1[gap]] - t_ns[gap]
        u[gap] = np.where(d0 <= d1, 0.0, 1.0)
        valid[gap] = np.minimum(d0, d1) <= tolerance_ns
        translation = self.translation[i0] + u[:, None] * (self.translation[i1] - self.translation[i0])
        rotation = quaternion_matrices(slerp(self.quaternion[i0], self.quaternion[i1], u))
        return rotation, translation, valid


class Pose3(NamedTuple):
    """Poses of a frame in another at a time or an array of times of shape ``S``.

    ``rotation`` shape ``S + (3, 3)``, ``translation`` ``S + (3,)`` (metres), ``valid`` ``S``
    (bool). Where ``valid`` is False the rotation and translation are NaN.
    """

    rotation: F64
    translation: F64
    valid: NDArray[np.bool_]


class PlanarPose(NamedTuple):
    """Where a planar sensor sits in a frame at a time or an array of times of shape ``S``.

    ``x``, ``y`` (metres), ``yaw`` (radians, of the sensor's x axis in the frame's xy plane) and
    ``flipped`` (its z axis points down: its scan is mirrored) all have shape ``S``. Where the
    pose is not valid (no transform, or the sensor does not face sideways) ``x``, ``y`` and
    ``yaw`` are NaN and ``flipped`` is False.
    """

    x: F64
    y: F64
    yaw: F64
    flipped: NDArray[np.bool_]

    @property
    def valid(self) -> NDArray[np.bool_]:
        return np.isfinite(self.yaw)


def quaternion_matrices(q: F64) -> F64:
    """Rotation matrices, shape (n, 3, 3), of unit quaternions ``x y z w``, shape (n, 4)."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    out = np.empty((q.shape[0], 3, 3))
    out[:, 0, 0] = 1 - 2 * (y * y + z * z)
    out[:, 0, 1] = 2 * (x * y - z * w)
    out[:, 0, 2] = 2 * (x * z + y * w)
    out[:, 1, 0] = 2 * (x * y + z * w)
    out[:, 1, 1] = 1 - 2 * (x * x + z * z)
    out[:, 1, 2] = 2 * (y * z - x * w)
    out[:, 2, 0] = 2 * (x * z - y * w)
    out[:, 2, 1] = 2 * (y * z + x * w)
    out[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def slerp(q0: F64, q1: F64, u: F64) -> F64:
    """Spherical interpolation of unit quaternions (n, 4) at fractions ``u`` (n,), along the
    shortest path (``q`` and ``-q`` are one rotation); unit quaternions (n, 4)."""
    dot = np.einsum("ij,ij->i", q0, q1)
    q1 = np.where((dot < 0)[:, None], -q1, q1)
    dot = np.minimum(np.abs(dot), 1.0)
    theta = np.arccos(dot)
    sin = np.sin(theta)
    near = sin < 1e-6  # (almost) the same rotation: linear, then normalised
    safe = np.where(near, 1.0, sin)
    w0 = np.where(near, 1.0 - u, np.sin((1.0 - u) * theta) / safe)
    w1 = np.where(near, u, np.sin(u * theta) / safe)
    q = w0[:, None] * q0 + w1[:, None] * q1
    return np.asarray(q / np.linalg.norm(q, axis=1, keepdims=True), dtype=np.float64)


@dataclass
class TfBuffer:
    """The log's TF tree over time: static edges held once, dynamic edges as time series.

    Both maps are keyed by child frame (each frame has one parent). Notes on readings that
    could not be placed go to ``problems`` (the reader's, from :func:`read_tf_buffer`).
    """

    static: Mapping[str, StaticEdge] = field(default_factory=dict)
    dynamic: Mapping[str, EdgeSeries] = field(default_factory=dict)
    problems: ReadProblems = field(default_factory=ReadProblems)

    @property
    def frames(self) -> frozenset[str]:
        """Every frame the buffer knows, parents included."""
        pairs = [(e.parent, e.child) for e in self.static.values()]
        pairs += [(e.parent, e.child) for e in self.dynamic.values()]
        return frozenset(f for pair in pairs for f in pair)

    def parent(self, frame: str) -> str | None:
        """The parent of ``frame``, ``None`` for a root or an unknown frame."""
        name = normalize_frame_id(frame)
        edge = self.static.get(name) or self.dynamic.get(name)
        return None if edge is None else edge.parent

    def chain(self, frame: str) -> list[str]:
        """``frame`` and its ancestors, up to the root of its tree (a loop ends the walk)."""
        node = normalize_frame_id(frame)
        out = [node]
        while (up := self.parent(node)) is not None and up not in out:
            out.append(up)
            node = up
        return out

    def lookup(
        self, target: str, source: str, t_ns: ArrayLike, *, tolerance_ns: int = DEFAULT_TOLERANCE_NS
    ) -> Pose3:
        """The pose of ``source`` in ``target`` (``p_target = R @ p_source + t``) at ``t_ns``.

        ``t_ns`` is a time or an array of times (int ns, any shape ``S``). The chain goes from
        ``source`` up to the nearest frame it shares with ``target``, and down to ``target``.
        Times at which it breaks are not valid (NaN poses), and counted in one note.
        """
        times = np.asarray(t_ns, dtype=np.int64)
        rotation, translation, valid = self._lookup(target, source, times.reshape(-1), tolerance_ns)
        return Pose3(
            rotation.reshape((*times.shape, 3, 3)),
            translation.reshape((*times.shape, 3)),
            valid.reshape(times.shape),
        )

    def planar(
        self, target: str, source: str, t_ns: ArrayLike, *, tolerance_ns: int = DEFAULT_TOLERANCE_NS
    ) -> PlanarPose:
        """Where the planar sensor ``source`` sits in ``target``'s xy plane at ``t_ns``.

        The yaw is that of the sensor's x axis; ``flipped`` when its z axis points down (as
        :func:`pcavoid.io.tf.planar_mount` reads a mount). A sensor whose x axis is within 30
        degrees of the vertical faces up or down, not sideways: those times are not valid and
        counted in a note of their own.
        """
        times = np.asarray(t_ns, dtype=np.int64)
        flat = times.reshape(-1)
        rotation, translation, valid = self._lookup(target, source, flat, tolerance_ns)
        with np.errstate(invalid="ignore"):
            sideways = np.hypot(rotation[:, 0, 0], rotation[:, 1, 0]) >= 0.5
        upright = int(np.count_nonzero(valid & ~sideways))
        if upright:
            name, base = normalize_frame_id(source), normalize_frame_id(target)
            self.problems.note(f"readings of {name} not facing sideways in {base} (no mount)", upright)
        valid &= sideways
        nan = np.full(flat.shape, np.nan)
        yaw = np.where(valid, np.arctan2(rotation[:, 1, 0], rotation[:, 0, 0]), nan)
        return PlanarPose(
            np.where(valid, translation[:, 0], nan).reshape(times.shape),
            np.where(valid, translation[:, 1], nan).reshape(times.shape),
            yaw.reshape(times.shape),
            (valid & (rotation[:, 2, 2] < 0)).reshape(times.shape),
        )

    def _lookup(
        self, target: str, source: str, t: NDArray[np.int64], tolerance_ns: int
    ) -> tuple[F64, F64, NDArray[np.bool_]]:
        """``(R (m, 3, 3), t (m, 3), valid (m,))`` for times ``t`` (m,); NaN where not valid, and
        the times not valid counted in a note."""
        rotation, translation, valid = self._compose_chain(target, source, t, tolerance_ns)
        missing = int(np.count_nonzero(~valid))
        if missing:
            name, base = normalize_frame_id(source), normalize_frame_id(target)
            self.problems.note(f"readings of {name} with no transform to {base}", missing)
        return rotation, translation, valid

    def _compose_chain(
        self, target: str, source: str, t: NDArray[np.int64], tolerance_ns: int
    ) -> tuple[F64, F64, NDArray[np.bool_]]:
        m = t.shape[0]
        up_source = self.chain(source)
        up_target = self.chain(target)
        common = next((f for f in up_source if f in up_target), None)
        if common is None:
            return np.full((m, 3, 3), np.nan), np.full((m, 3), np.nan), np.zeros(m, dtype=bool)
        valid = np.ones(m, dtype=bool)
        r_s, t_s = self._compose(up_source[: up_source.index(common)], t, tolerance_ns, valid)
        r_t, t_t = self._compose(up_target[: up_target.index(common)], t, tolerance_ns, valid)
        # p_common = r_s p_source + t_s = r_t p_target + t_t  =>  p_target = r_t^T (r_s p + t_s - t_t)
        r_tt = np.swapaxes(r_t, 1, 2)
        rotation = r_tt @ r_s
        translation = np.einsum("nij,nj->ni", r_tt, t_s - t_t)
        rotation[~valid] = np.nan
        translation[~valid] = np.nan
        return rotation, translation, valid

    def _compose(
        self, frames: list[str], t: NDArray[np.int64], tolerance_ns: int, valid: NDArray[np.bool_]
    ) -> tuple[F64, F64]:
        """The pose in the last frame's parent of ``frames[0]``, walking up ``frames``; clears
        ``valid`` where a dynamic edge has no sample near enough."""
        m = t.shape[0]
        rotation = np.broadcast_to(np.eye(3), (m, 3, 3)).copy()
        translation = np.zeros((m, 3))
        for frame in frames:
            edge = self.static.get(frame)
            if edge is not None:
                rotation = edge.rotation @ rotation
                translation = translation @ edge.rotation.T + edge.translation
                continue
            r_e, t_e, ok = self.dynamic[frame].sample(t, tolerance_ns)
            valid &= ok
            rotation = r_e @ rotation
            translation = np.einsum("nij,nj->ni", r_e, translation) + t_e
        return rotation, translation


def tf_topics_of(reader: LogReader, tf_topics: Sequence[str] | None) -> list[TopicInfo]:
    """The log's TF topics to read: ``/tf`` and ``/tf_static`` by default, else ``tf_topics``
    (each with its ``_static`` sibling when the log has one). Raises :class:`TopicError` for a
    given topic the log does not have, or that is not TF."""
    by_name = {t.name: t for t in reader.topics}
    if tf_topics is None:
        return [t for t in reader.topics if t.msgtype in TF_TYPES and t.name in DEFAULT_TF_TOPICS]
    out: dict[str, TopicInfo] = {}
    for given in tf_topics:
        bare = given.removeprefix("/")
        spellings = [given, "/" + bare, bare]
        topic = next((by_name[s] for s in spellings if s in by_name), None)
        if topic is None or topic.msgtype not in TF_TYPES:
            known = ", ".join(t.name for t in reader.topics if t.msgtype in TF_TYPES) or "none"
            if topic is None:
                raise TopicError(f"{reader.path}: no TF topic {given!r} (TF topics in the log: {known})")
            raise TopicError(
                f"{reader.path}: topic {topic.name!r} is {topic.msgtype}, not a TF topic"
                f" (TF topics in the log: {known})"
            )
        out[topic.name] = topic
        sibling = by_name.get(topic.name + "_static")
        if sibling is not None and sibling.msgtype in TF_TYPES:
            out[sibling.name] = sibling
    return list(out.values())


def read_tf_buffer(
    reader: LogReader, *, tf_topics: Sequence[str] | None = None, max_messages: int = MAX_TF_TRANSFORMS
) -> TfBuffer:
    """Read the log's TF into a :class:`TfBuffer` (empty when the log has no TF).

    ``tf_topics`` replace the default ``/tf`` and ``/tf_static`` (``tf``, ``tf_static``); a
    topic named ``*_static`` is static, and a given topic brings its ``_static`` sibling.
    ``max_messages`` bounds the dynamic transforms held; beyond it a note is counted and the
    rest of the dynamic TF ignored. Static topics are read first, then the dynamic ones.
    """
    topics = tf_topics_of(reader, tf_topics)
    problems = reader.problems
    static: dict[str, StaticEdge] = {}
    parents: dict[str, str] = {}
    edge_ids: dict[str, int] = {}
    stamps, edges, values = array("q"), array("q"), array("d")
    for group_static in (True, False):
        group = [t for t in topics if t.name.endswith("_static") == group_static]
        if not group:
            continue
        decoders = {
            c.key: make_message_decoder(c.msgtype, c.msgdef, c.encoding) for t in group for c in t.channels
        }
        read, full = 0, False
        for raw in reader.messages([t.name for t in group]):
            if full:
                total = [t.count for t in group]
                left = None if None in total else sum(c or 0 for c in total) - read + 1
                _note_limit(problems, max_messages, left)
                break
            read += 1
            try:
                msg = decoders[raw.channel.key](raw.data)
            except DecodeError:
                problems.note(f"messages on {raw.channel.topic} that do not decode (TF ignored)")
                continue
            for tr in getattr(msg, "transforms", []):
                parsed = _parse(tr, raw.time_ns)
                if isinstance(parsed, str):
                    problems.note(f"transforms on {raw.channel.topic} {parsed} (ignored)")
                    continue
                parent, child, stamp, vals = parsed
                known = parents.setdefault(child, parent)
                if known != parent:
                    problems.note(f"transforms giving {child} a second parent (ignored; its parent: {known})")
                elif group_static:
                    q = np.array(vals[3:])
                    static[child] = StaticEdge(
                        parent, child, quaternion_matrices(q[None, :])[0], np.array(vals[:3])
                    )
                elif child in static:
                    problems.note(f"dynamic transforms of the static frame {child} (ignored)")
                elif len(stamps) < max_messages:
                    stamps.append(stamp)
                    edges.append(edge_ids.setdefault(child, len(edge_ids)))
                    values.extend(vals)
                else:
                    full = True  # this message is the first (partly) left out
        else:
            if full:  # the last message was the one that did not fit
                _note_limit(problems, max_messages, 1)
    return TfBuffer(static, _series(stamps, edges, values, edge_ids, parents), problems)


def _note_limit(problems: ReadProblems, limit: int, left: int | None) -> None:
    kind = f"TF messages past the first {limit} dynamic transforms (ignored)"
    problems.note(kind, left if left else 1)


def _parse(tr: Any, log_time_ns: int) -> tuple[str, str, int, list[float]] | str:
    """``(parent, child, stamp_ns, [x, y, z, qx, qy, qz, qw])`` of a TransformStamped, the
    quaternion normalised; or why it is not usable."""
    parent = normalize_frame_id(str(tr.header.frame_id))
    child = normalize_frame_id(str(tr.child_frame_id))
    if not parent or not child or parent == child:
        return "with an empty frame id or a frame its own parent"
    t, r = tr.transform.translation, tr.transform.rotation
    q = [float(r.x), float(r.y), float(r.z), float(r.w)]
    xyz = [float(t.x), float(t.y), float(t.z)]
    norm = math.sqrt(sum(c * c for c in q))
    if not math.isfinite(norm) or norm == 0:
        return "with an invalid rotation"
    if not all(math.isfinite(c) for c in xyz):
        return "with a translation that is not finite"
    stamp = tr.header.stamp
    stamp_ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    return parent, child, stamp_ns or log_time_ns, xyz + [c / norm for c in q]


def _series(
    stamps: array[int],
    edges: array[int],
    values: array[float],
    edge_ids: dict[str, int],
    parents: dict[str, str],
) -> dict[str, EdgeSeries]:
    """The dynamic samples split by edge, each sorted by stamp (the last logged of equal stamps)."""
    t = np.frombuffer(stamps, dtype=np.int64) if stamps else np.zeros(0, np.int64)
    e = np.frombuffer(edges, dtype=np.int64) if edges else np.zeros(0, np.int64)
    v = (np.frombuffer(values, dtype=np.float64) if values else np.zeros(0)).reshape(-1, 7)
    order = np.lexsort((t, e))  # stable: equal stamps keep their log order
    t, e, v = t[order], e[order], v[order]
    out = {}
    for child, k in edge_ids.items():
        lo, hi = np.searchsorted(e, [k, k + 1])
        ts, vs = t[lo:hi], v[lo:hi]
        last = np.r_[ts[1:] != ts[:-1], True]
        ts, vs = ts[last].copy(), vs[last]
        for arr in (ts, vs):
            arr.flags.writeable = False
        out[child] = EdgeSeries(parents[child], child, ts, vs[:, :3], vs[:, 3:])
    return out
