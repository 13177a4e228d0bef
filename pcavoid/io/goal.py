"""A goal and the robot's pose over time, from a log: the goal's bearing at each frame.

A closed-loop run (``pcavoid simulate``) logs its goal (``geometry_msgs/PoseStamped``, in the
odometry frame) and the robot's pose (``/tf``: odom -> base_link). Replaying such a log with
``--goal-topic`` measures eq. 1's alignment from the goal's bearing in the robot frame, as the
run decided (ALGORITHM.md section 7). Poses and goals are held as arrays (three numbers per
``/tf`` message of the base frame): a long log costs megabytes, not the log's size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pcavoid.errors import DecodeError, LogError
from pcavoid.io.laserscan import make_message_decoder
from pcavoid.io.names import normalize_frame_id
from pcavoid.io.reader import LogReader
from pcavoid.io.tf import TF_TYPES

GOAL_TYPES = frozenset({"geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/Pose2D"})


def _yaw(q: object) -> float:
    x, y, z, w = (float(getattr(q, a)) for a in ("x", "y", "z", "w"))
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@dataclass(frozen=True)
class GoalTrack:
    """The robot's planar pose (``pose_ns``, ``pose`` (P, 3): x, y, yaw in the goal's frame)
    and the goals (``goal_ns``, ``goal`` (G, 2)), by log time."""

    topic: str
    pose_ns: NDArray[np.int64]
    pose: NDArray[np.float64]
    goal_ns: NDArray[np.int64]
    goal: NDArray[np.float64]

    def bearings(self, time_ns: NDArray[np.int64]) -> NDArray[np.float64]:
        """The goal's bearing in the robot frame at each time (radians in [-pi, pi)): the
        latest pose and goal logged at or before it (the first ones before the first)."""
        t = np.asarray(time_ns, dtype=np.int64)
        pi = np.clip(np.searchsorted(self.pose_ns, t, side="right") - 1, 0, None)
        gi = np.clip(np.searchsorted(self.goal_ns, t, side="right") - 1, 0, None)
        pose, goal = self.pose[pi], self.goal[gi]
        g = np.arctan2(goal[:, 1] - pose[:, 1], goal[:, 0] - pose[:, 0]) - pose[:, 2]
        out: NDArray[np.float64] = np.mod(g + math.pi, 2 * math.pi) - math.pi
        return out


def read_goal_track(reader: LogReader, goal_topic: str, base_frame: str = "base_link") -> GoalTrack:
    """The goal on ``goal_topic`` and the pose of ``base_frame`` from ``/tf`` (its parent is
    the frame the goal is given in, e.g. odom).

    Raises:
        LogError: the topic is missing or of another type, it has no message, or ``/tf``
            has no transform of ``base_frame``.
    """
    path = reader.path
    base = normalize_frame_id(base_frame)
    topics = {t.name: t for t in reader.topics}
    info = topics.get(goal_topic)
    if info is None:
        raise LogError(f"{path}: no goal topic {goal_topic!r} (--goal-topic)")
    if info.msgtype not in GOAL_TYPES:
        raise LogError(f"{path}: {goal_topic} is {info.msgtype}, not a geometry_msgs/msg/PoseStamped goal")
    tf = [t for t in reader.topics if t.msgtype in TF_TYPES and "static" not in t.name]
    channels = [*info.channels, *(c for t in tf for c in t.channels)]
    decoders = {c.key: make_message_decoder(c.msgtype, c.msgdef, c.encoding) for c in channels}
    pose_ns: list[int] = []
    pose: list[tuple[float, float, float]] = []
    goal_ns: list[int] = []
    goal: list[tuple[float, float]] = []
    goal_frames: set[str] = set()
    parents: set[str] = set()
    for raw in reader.messages([goal_topic, *(t.name for t in tf)]):
        try:
            msg = decoders[raw.channel.key](raw.data)
        except DecodeError:
            reader.problems.note(f"messages on {raw.channel.topic} that do not decode (ignored)")
            continue
        if raw.channel.topic == goal_topic:
            p = getattr(msg, "pose", msg)
            position = getattr(p, "position", p)
            goal_ns.append(raw.time_ns)
            goal.append((float(position.x), float(position.y)))
            header = getattr(msg, "header", None)
            if header is not None and str(header.frame_id):
                goal_frames.add(normalize_frame_id(str(header.frame_id)))
            continue
        for tr in getattr(msg, "transforms", []):
            if normalize_frame_id(str(tr.child_frame_id)) != base:
                continue
            parents.add(normalize_frame_id(str(tr.header.frame_id)))
            t = tr.transform
            pose_ns.append(raw.time_ns)
            pose.append((float(t.translation.x), float(t.translation.y), _yaw(t.rotation)))
    if not goal:
        raise LogError(f"{path}: the goal topic {goal_topic} has no message")
    if not pose:
        raise LogError(
            f"{path}: /tf has no transform of {base!r}: the robot's pose is needed for the goal's bearing"
        )
    if goal_frames and parents and goal_frames != parents:
        raise LogError(
            f"{path}: the goal is in frame {sorted(goal_frames)[0]!r} but /tf gives {base!r} in"
            f" {sorted(parents)[0]!r}: the goal's bearing needs both in one frame"
        )
    p_ns, g_ns = np.asarray(pose_ns, dtype=np.int64), np.asarray(goal_ns, dtype=np.int64)
    po, go = np.argsort(p_ns, kind="stable"), np.argsort(g_ns, kind="stable")
    return GoalTrack(goal_topic, p_ns[po], np.asarray(pose)[po], g_ns[go], np.asarray(goal)[go])
