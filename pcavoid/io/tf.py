"""Sensor mounts from the log's TF: ``/tf_static`` (and the first ``/tf`` transform per frame).

Each transform is a 3D rigid motion (translation, unit quaternion) from a parent frame to a
child frame. A sensor's mount is the chain from the base frame down to the sensor frame,
composed; for a planar sensor pcavoid needs its yaw in the base frame and whether it is rolled
by pi (its z axis pointing down mirrors its scan), which :func:`planar_mount` reads off the
composed rotation. Frame ids are compared without a leading ``/`` (tf1 wrote them with one).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.records import Mount
from pcavoid.errors import DecodeError
from pcavoid.io.laserscan import make_message_decoder
from pcavoid.io.names import normalize_frame_id
from pcavoid.io.reader import LogReader

TF_TYPES: Final = frozenset({"tf2_msgs/msg/TFMessage", "tf/msg/tfMessage"})
#: The TF topics read unless others are named (the static ones are those named ``*_static``).
DEFAULT_TF_TOPICS: Final = ("/tf_static", "/tf", "tf", "tf_static")
#: Dynamic /tf is read only this far (the first transform of each frame is taken as its mount).
MAX_TF_MESSAGES: Final = 5000


@dataclass(frozen=True)
class Transform:
    """``parent`` to ``child``: ``p_parent = R @ p_child + t``."""

    parent: str
    child: str
    rotation: NDArray[np.float64]  # (3, 3)
    translation: NDArray[np.float64]  # (3,)


def quaternion_matrix(x: float, y: float, z: float, w: float) -> NDArray[np.float64]:
    """Rotation matrix of a quaternion (normalised first; the identity for a zero quaternion)."""
    q = np.array([w, x, y, z], dtype=np.float64)
    norm = float(np.linalg.norm(q))
    if not math.isfinite(norm) or norm == 0:
        return np.eye(3)
    w, x, y, z = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def compose(
    transforms: Mapping[str, Transform], child: str, base: str
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """``(R, t)`` of ``child`` in ``base`` by walking parents up from ``child``; ``None`` if not linked."""
    rotation, translation = np.eye(3), np.zeros(3)
    node = normalize_frame_id(child)
    seen = set()
    while node != normalize_frame_id(base):
        if node in seen or node not in transforms:
            return None  # a loop, or the chain stops before the base frame
        seen.add(node)
        tr = transforms[node]
        # p_parent = R_tr p_node + t_tr, and p_node = rotation p_child + translation
        rotation, translation = tr.rotation @ rotation, tr.rotation @ translation + tr.translation
        node = normalize_frame_id(tr.parent)
    return rotation, translation


Pose = tuple[NDArray[np.float64], NDArray[np.float64]]


def compose_all(transforms: Mapping[str, Transform], base: str) -> dict[str, Pose]:
    """``(R, t)`` in ``base`` of every frame of ``transforms`` linked to it, in one pass.

    Each frame's pose is its parent's composed with its own transform, computed once and
    remembered, so a chain of ``n`` frames costs ``n`` steps, not ``n^2`` (a log's
    ``/tf_static`` may hold thousands of frames). Frames in a loop, or whose chain stops before
    ``base``, are left out (as :func:`compose` returns ``None`` for them).
    """
    root = normalize_frame_id(base)
    known: dict[str, Pose | None] = {root: (np.eye(3), np.zeros(3))}
    for child in transforms:
        path: list[str] = []
        on_path: set[str] = set()
        node = normalize_frame_id(child)
        while node not in known:
            if node in on_path or node not in transforms:
                pose = None  # a loop, or the chain stops before the base frame
                break
            on_path.add(node)
            path.append(node)
            node = normalize_frame_id(transforms[node].parent)
        else:
            pose = known[node]
        for name in reversed(path):  # from the frame nearest the base down to ``child``
            if pose is not None:
                tr = transforms[name]
                # p_base = R p_parent + t, and p_parent = R_tr p_name + t_tr
                pose = (pose[0] @ tr.rotation, pose[0] @ tr.translation + pose[1])
            known[name] = pose
    return {name: pose for name, pose in known.items() if pose is not None and name != root}


def planar_mount(rotation: NDArray[np.float64], translation: NDArray[np.float64] | None = None) -> Mount:
    """The yaw of the sensor's x axis in the base xy plane, whether its z axis points down, and
    where it sits in the base xy plane."""
    x_axis = rotation[:, 0]
    x, y = (0.0, 0.0) if translation is None else (float(translation[0]), float(translation[1]))
    yaw = math.atan2(float(x_axis[1]), float(x_axis[0]))
    return Mount(yaw=yaw, flipped=bool(rotation[2, 2] < 0), x=x, y=y)


def read_transforms(reader: LogReader) -> dict[str, Transform]:
    """Every static transform, and the first dynamic one of each child frame, by child frame."""
    topics = [t for t in reader.topics if t.msgtype in TF_TYPES and t.name in DEFAULT_TF_TOPICS]
    static = [t for t in topics if "static" in t.name]
    dynamic = [t for t in topics if "static" not in t.name]
    out: dict[str, Transform] = {}
    for group, limit in ((static, None), (dynamic, MAX_TF_MESSAGES)):
        if not group:
            continue
        decoders = {
            c.key: make_message_decoder(c.msgtype, c.msgdef, c.encoding) for t in group for c in t.channels
        }
        n = 0
        for raw in reader.messages([t.name for t in group]):
            n += 1
            if limit is not None and n > limit:
                break
            try:
                msg = decoders[raw.channel.key](raw.data)
            except DecodeError:
                reader.problems.note(f"messages on {raw.channel.topic} that do not decode (TF ignored)")
                continue
            for tr in _transforms(msg):
                if tr is None:
                    reader.problems.note(
                        f"transforms on {raw.channel.topic} with an invalid rotation (ignored)"
                    )
                elif limit is None or tr.child not in out:  # static: the latest; dynamic: the first
                    out[tr.child] = tr
    return out


def _transforms(msg: Any) -> Iterable[Transform | None]:
    """The transforms of a TF message; ``None`` for one whose quaternion is NaN or zero."""
    for tr in getattr(msg, "transforms", []):
        t = tr.transform.translation
        r = tr.transform.rotation
        q = np.array([float(r.x), float(r.y), float(r.z), float(r.w)])
        if not np.isfinite(q).all() or not np.isfinite(float(np.linalg.norm(q))) or not q.any():
            yield None
            continue
        yield Transform(
            parent=normalize_frame_id(str(tr.header.frame_id)),
            child=normalize_frame_id(str(tr.child_frame_id)),
            rotation=quaternion_matrix(float(r.x), float(r.y), float(r.z), float(r.w)),
            translation=np.array([float(t.x), float(t.y), float(t.z)]),
        )


def tf_mounts(reader: LogReader, base_frame: str) -> dict[str, Mount]:
    """Mounts of every frame linked to ``base_frame`` in the log's TF (empty without TF)."""
    transforms = read_transforms(reader)
    mounts = {}
    upright: list[str] = []
    for child, (rotation, translation) in compose_all(transforms, base_frame).items():
        if math.hypot(float(rotation[0, 0]), float(rotation[1, 0])) < 0.5:
            # the sensor looks up or down: it has no planar mount (a scan from it is not planar)
            upright.append(child)
            continue
        mounts[child] = planar_mount(rotation, translation)
    if len(upright) == 1:
        name = upright[0]
        reader.problems.note(f"sensor frame {name!r} does not face sideways in {base_frame!r} (no mount)")
    elif upright:  # one line for all of them, however many a log's TF holds
        more = f" and {len(upright) - 3} more" if len(upright) > 3 else ""
        names = ", ".join(repr(n) for n in upright[:3]) + more
        reader.problems.note(f"sensor frames {names} do not face sideways in {base_frame!r} (no mount)")
    if transforms:
        mounts.setdefault(normalize_frame_id(base_frame), Mount())
    return mounts
